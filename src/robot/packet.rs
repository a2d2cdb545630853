//! ARCOS packet framing: `FA FB N ID args… CKhi CKlo`, the checksum, and a streaming reader.
//!
//! Pure protocol layer, no I/O. A [`Packet`] stores its ID and arguments in a fixed 255-byte
//! array so parsing never allocates. The [`PacketReader`] takes arbitrary byte chunks (as a
//! serial port or socket hands them over) and yields complete packets whose length and
//! checksum are valid; anything else is dropped and counted. A length byte is never trusted:
//! a failed frame only discards its first byte, so an intact packet that starts inside the
//! span a corrupted header claimed is still found.

use thiserror::Error;

/// The two sync bytes that start every packet.
pub const SYNC_BYTES: [u8; 2] = [0xFA, 0xFB];
/// Largest allowed count byte N (ID + args + 2 checksum bytes), per the ARCOS manual.
pub const MAX_COUNT: u8 = 200;
/// Smallest sensible count byte: an ID and the two checksum bytes.
pub const MIN_COUNT: u8 = 3;
/// Largest ID+args body: N minus the two checksum bytes.
pub const MAX_BODY_LEN: usize = MAX_COUNT as usize - 2;
/// Largest argument block (body without the ID byte).
pub const MAX_ARGS_LEN: usize = MAX_BODY_LEN - 1;
/// Largest whole frame on the wire: sync, count and N bytes.
pub const MAX_FRAME_LEN: usize = 3 + MAX_COUNT as usize;

/// Errors building a packet.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PacketError {
    #[error("packet arguments are {len} bytes, at most {MAX_ARGS_LEN} fit in one ARCOS packet")]
    TooLong { len: usize },
}

/// The ARCOS checksum over the ID..last argument bytes: the sum of big-endian 16-bit words,
/// wrapping at 16 bits, with an odd trailing byte XORed into the low byte.
pub fn checksum(body: &[u8]) -> u16 {
    let mut sum: u16 = 0;
    let mut pairs = body.chunks_exact(2);
    for pair in &mut pairs {
        sum = sum.wrapping_add(u16::from_be_bytes([pair[0], pair[1]]));
    }
    if let [last] = pairs.remainder() {
        sum ^= u16::from(*last);
    }
    sum
}

/// One ARCOS packet: its ID byte and argument bytes (checksum already verified or not yet
/// computed). Fixed storage so a packet is a plain value that never allocates.
#[derive(Clone)]
pub struct Packet {
    /// `body[0]` is the ID, `body[1..len]` the arguments.
    body: [u8; 255],
    len: u8,
}

impl Packet {
    /// Builds a packet from an ID and its argument bytes.
    pub fn new(id: u8, args: &[u8]) -> Result<Self, PacketError> {
        if args.len() > MAX_ARGS_LEN {
            return Err(PacketError::TooLong { len: args.len() });
        }
        let mut body = [0u8; 255];
        body[0] = id;
        body[1..1 + args.len()].copy_from_slice(args);
        Ok(Self {
            body,
            len: (1 + args.len()) as u8,
        })
    }

    /// A packet with no arguments; infallible.
    pub fn empty(id: u8) -> Self {
        let mut body = [0u8; 255];
        body[0] = id;
        Self { body, len: 1 }
    }

    /// Builds a packet from a body (ID followed by arguments); `None` if empty or too long.
    fn from_body(body_bytes: &[u8]) -> Option<Self> {
        let (&id, args) = body_bytes.split_first()?;
        Self::new(id, args).ok()
    }

    pub fn id(&self) -> u8 {
        self.body[0]
    }

    /// The argument bytes after the ID.
    pub fn args(&self) -> &[u8] {
        &self.body[1..self.len as usize]
    }

    /// ID and arguments, the bytes the checksum covers.
    pub fn body(&self) -> &[u8] {
        &self.body[..self.len as usize]
    }

    /// Length of the whole frame on the wire.
    pub fn frame_len(&self) -> usize {
        3 + self.len as usize + 2
    }

    /// Writes the framed packet into `out` (which must hold `frame_len()` bytes); returns the
    /// number of bytes written, or `None` if `out` is too short.
    pub fn write_frame(&self, out: &mut [u8]) -> Option<usize> {
        let n = self.frame_len();
        let dst = out.get_mut(..n)?;
        let body = self.body();
        dst[0] = SYNC_BYTES[0];
        dst[1] = SYNC_BYTES[1];
        dst[2] = (body.len() + 2) as u8;
        dst[3..3 + body.len()].copy_from_slice(body);
        let ck = checksum(body).to_be_bytes();
        dst[3 + body.len()] = ck[0];
        dst[4 + body.len()] = ck[1];
        Some(n)
    }

    /// Appends the framed packet to `out`.
    pub fn encode_into(&self, out: &mut Vec<u8>) {
        let mut frame = [0u8; MAX_FRAME_LEN];
        // A Packet's body is at most MAX_BODY_LEN, so the frame always fits.
        if let Some(n) = self.write_frame(&mut frame) {
            out.extend_from_slice(&frame[..n]);
        }
    }

    /// The framed packet as a new vector.
    pub fn to_frame(&self) -> Vec<u8> {
        let mut v = Vec::with_capacity(self.frame_len());
        self.encode_into(&mut v);
        v
    }
}

impl PartialEq for Packet {
    fn eq(&self, other: &Self) -> bool {
        self.body() == other.body()
    }
}
impl Eq for Packet {}

impl std::fmt::Debug for Packet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Packet(id=0x{:02X}, args={:02X?})",
            self.id(),
            self.args()
        )
    }
}

/// Counters of a [`PacketReader`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReaderStats {
    /// Packets with a valid length and checksum handed out.
    pub packets_ok: u64,
    /// Frames that started with `FA FB` but had an impossible length or a bad checksum.
    pub packets_dropped: u64,
    /// Bytes thrown away while hunting for the next `FA FB`.
    pub bytes_discarded: u64,
}

/// Capacity of the reader's pending-byte buffer: two maximal frames, so one frame can be
/// waiting for its tail while the next chunk is accepted.
const READER_CAPACITY: usize = 2 * MAX_FRAME_LEN + 64;

/// A streaming packet parser. Push bytes with [`push`](Self::push) (or [`feed`](Self::feed)),
/// take packets with [`pop`](Self::pop). Never panics and never allocates.
pub struct PacketReader {
    buf: [u8; READER_CAPACITY],
    len: usize,
    stats: ReaderStats,
}

impl Default for PacketReader {
    fn default() -> Self {
        Self::new()
    }
}

impl PacketReader {
    pub fn new() -> Self {
        Self {
            buf: [0; READER_CAPACITY],
            len: 0,
            stats: ReaderStats::default(),
        }
    }

    pub fn stats(&self) -> ReaderStats {
        self.stats
    }

    /// Bytes waiting for the rest of their frame.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Forgets pending bytes (e.g. after reopening a port); they count as discarded.
    pub fn clear(&mut self) {
        self.stats.bytes_discarded += self.len as u64;
        self.len = 0;
    }

    /// Copies as many bytes of `data` as fit into the buffer and returns how many were taken.
    /// Call [`pop`](Self::pop) until it returns `None` to make room again.
    pub fn push(&mut self, data: &[u8]) -> usize {
        let n = data.len().min(READER_CAPACITY - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&data[..n]);
        self.len += n;
        n
    }

    /// Pushes all of `data`, calling `on_packet` for every complete packet found.
    pub fn feed(&mut self, mut data: &[u8], mut on_packet: impl FnMut(Packet)) {
        loop {
            let taken = self.push(data);
            data = &data[taken..];
            while let Some(p) = self.pop() {
                on_packet(p);
            }
            if data.is_empty() {
                break;
            }
        }
    }

    /// Drops the first `n` pending bytes.
    fn consume(&mut self, n: usize) {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    fn discard(&mut self, n: usize) {
        let n = n.min(self.len);
        self.stats.bytes_discarded += n as u64;
        self.consume(n);
    }

    /// The next complete, valid packet, or `None` if more bytes are needed.
    pub fn pop(&mut self) -> Option<Packet> {
        loop {
            // Hunt for FA FB; a lone FA at the very end may be the start of the next frame.
            let pending = &self.buf[..self.len];
            let start = pending.windows(2).position(|w| w == SYNC_BYTES);
            match start {
                Some(i) => self.discard(i),
                None => {
                    let keep = usize::from(pending.last() == Some(&SYNC_BYTES[0]));
                    let drop = self.len - keep;
                    self.discard(drop);
                    return None;
                }
            }
            if self.len < 3 {
                return None;
            }
            let count = self.buf[2];
            if !(MIN_COUNT..=MAX_COUNT).contains(&count) {
                // Impossible length: not a frame start. Skip its FA and rescan.
                self.stats.packets_dropped += 1;
                self.discard(1);
                continue;
            }
            let frame_len = 3 + count as usize;
            if self.len < frame_len {
                return None;
            }
            let body = &self.buf[3..frame_len - 2];
            let sent = u16::from_be_bytes([self.buf[frame_len - 2], self.buf[frame_len - 1]]);
            if checksum(body) == sent {
                let packet = Packet::from_body(body);
                self.consume(frame_len);
                if let Some(p) = packet {
                    self.stats.packets_ok += 1;
                    return Some(p);
                }
            } else {
                // A corrupted frame claims bytes that may hold the next intact packet, so only
                // its first byte goes and the scan restarts right after it.
                self.stats.packets_dropped += 1;
                self.discard(1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn checksum_by_hand() {
        // 0x0B3B + 0x2C01 = 0x373C (VEL 300 body).
        assert_eq!(checksum(&[0x0B, 0x3B, 0x2C, 0x01]), 0x373C);
        // Odd length: 0x043B + (0x01 XOR) = 0x043A.
        assert_eq!(checksum(&[0x04, 0x3B, 0x01]), 0x043A);
        // Wrap: 0xFFFF + 0x0002 = 0x10001 -> 0x0001.
        assert_eq!(checksum(&[0xFF, 0xFF, 0x00, 0x02]), 0x0001);
        assert_eq!(checksum(&[0x00]), 0);
        assert_eq!(checksum(&[]), 0);
    }

    #[test]
    fn frame_layout() {
        let p = Packet::new(0x0B, &[0x3B, 0x2C, 0x01]).unwrap();
        assert_eq!(
            p.to_frame(),
            vec![0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x2C, 0x01, 0x37, 0x3C]
        );
        assert!(Packet::new(1, &[0; MAX_ARGS_LEN]).is_ok());
        assert_eq!(
            Packet::new(1, &[0; MAX_ARGS_LEN + 1]),
            Err(PacketError::TooLong {
                len: MAX_ARGS_LEN + 1
            })
        );
        let big = Packet::new(7, &[0xAA; MAX_ARGS_LEN]).unwrap().to_frame();
        assert_eq!(big.len(), MAX_FRAME_LEN);
        assert_eq!(big[2], MAX_COUNT);
    }

    #[test]
    fn reader_counts_bad_checksum_and_garbage() {
        let good = Packet::new(0x20, &[1, 2, 3]).unwrap().to_frame();
        let mut bad = good.clone();
        let last = bad.len() - 1;
        bad[last] ^= 0x01;
        let mut stream = vec![0x00, 0x11];
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&good);
        let mut r = PacketReader::new();
        let mut got = Vec::new();
        r.feed(&stream, |p| got.push(p));
        assert_eq!(got, vec![Packet::new(0x20, &[1, 2, 3]).unwrap()]);
        let s = r.stats();
        assert_eq!(s.packets_ok, 1);
        assert_eq!(s.packets_dropped, 1);
        // 2 leading garbage bytes + the whole bad frame (9 bytes), discarded byte by byte.
        assert_eq!(s.bytes_discarded, 2 + bad.len() as u64);
        assert_eq!(r.pending(), 0);
    }

    #[test]
    fn reader_rejects_impossible_lengths() {
        for n in [0u8, 1, 2, 201, 255] {
            let mut r = PacketReader::new();
            let mut got = 0;
            r.feed(&[0xFA, 0xFB, n, 0, 0, 0, 0], |_| got += 1);
            assert_eq!(got, 0);
            assert_eq!(r.stats().packets_dropped, 1, "N = {n}");
        }
    }

    #[test]
    fn lone_sync_byte_is_kept_across_chunks() {
        let frame = Packet::new(0x00, &[]).unwrap().to_frame();
        let mut r = PacketReader::new();
        let mut got = Vec::new();
        r.feed(&[0x55, frame[0]], |p| got.push(p));
        r.feed(&frame[1..], |p| got.push(p));
        assert_eq!(got.len(), 1);
        assert_eq!(r.stats().bytes_discarded, 1);
    }

    fn arb_packet() -> impl Strategy<Value = Packet> {
        (any::<u8>(), proptest::collection::vec(any::<u8>(), 0..40))
            .prop_map(|(id, args)| Packet::new(id, &args).unwrap())
    }

    #[derive(Debug, Clone)]
    enum Corruption {
        None,
        BitFlip { offset: usize, bit: u8 },
        Truncate { keep: usize },
        Garbage(Vec<u8>),
    }

    fn arb_corruption() -> impl Strategy<Value = Corruption> {
        prop_oneof![
            4 => Just(Corruption::None),
            1 => (any::<usize>(), 0u8..8).prop_map(|(offset, bit)| Corruption::BitFlip { offset, bit }),
            1 => any::<usize>().prop_map(|keep| Corruption::Truncate { keep }),
            1 => proptest::collection::vec(any::<u8>(), 1..30).prop_map(Corruption::Garbage),
        ]
    }

    /// Builds a stream from packets, each with a corruption applied; returns the stream and
    /// the packets that are still intact (not touched by any corruption), in order.
    fn corrupt(items: &[(Packet, Corruption)]) -> (Vec<u8>, Vec<Packet>, usize) {
        let mut stream = Vec::new();
        let mut intact = Vec::new();
        let mut broken_bodies = 0;
        for (p, c) in items {
            let mut f = p.to_frame();
            match c {
                Corruption::None => intact.push(p.clone()),
                Corruption::BitFlip { offset, bit } => {
                    let i = offset % f.len();
                    f[i] ^= 1 << bit;
                    if i >= 3 {
                        broken_bodies += 1;
                    }
                }
                Corruption::Truncate { keep } => f.truncate(keep % f.len()),
                Corruption::Garbage(g) => {
                    // Garbage goes in front of an otherwise intact packet.
                    let mut g = g.clone();
                    g.extend_from_slice(&f);
                    f = g;
                    intact.push(p.clone());
                }
            }
            stream.extend_from_slice(&f);
        }
        // Zero padding flushes a trailing false header that waits for bytes that never come
        // (a real link keeps delivering bytes, so this only models the stream continuing).
        stream.extend_from_slice(&[0u8; MAX_FRAME_LEN]);
        (stream, intact, broken_bodies)
    }

    /// True if `needle` is a subsequence of `hay`.
    fn is_subsequence(needle: &[Packet], hay: &[Packet]) -> bool {
        let mut it = hay.iter();
        needle.iter().all(|n| it.any(|h| h == n))
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(chunks in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..300), 0..20)) {
            let mut r = PacketReader::new();
            let mut n = 0u64;
            for c in &chunks {
                r.feed(c, |_| n += 1);
            }
            let s = r.stats();
            prop_assert_eq!(s.packets_ok, n);
            prop_assert!(r.pending() <= MAX_FRAME_LEN);
        }

        #[test]
        fn clean_stream_round_trips(packets in proptest::collection::vec(arb_packet(), 0..30), chunk in 1usize..64) {
            let mut stream = Vec::new();
            for p in &packets { p.encode_into(&mut stream); }
            let mut r = PacketReader::new();
            let mut got = Vec::new();
            for c in stream.chunks(chunk) { r.feed(c, |p| got.push(p)); }
            prop_assert_eq!(&got, &packets);
            prop_assert_eq!(r.stats(), ReaderStats { packets_ok: packets.len() as u64, packets_dropped: 0, bytes_discarded: 0 });
        }

        #[test]
        fn corrupted_stream_recovers_intact_packets(
            items in proptest::collection::vec((arb_packet(), arb_corruption()), 1..30),
            chunk in 1usize..80,
        ) {
            let (stream, intact, broken_bodies) = corrupt(&items);
            let mut r = PacketReader::new();
            let mut got = Vec::new();
            for c in stream.chunks(chunk) { r.feed(c, |p| got.push(p)); }
            prop_assert!(is_subsequence(&intact, &got), "intact {:?}\n got {:?}", intact, got);
            let s = r.stats();
            prop_assert_eq!(s.packets_ok, got.len() as u64);
            // Every packet with a flipped body byte fails its checksum and is counted.
            prop_assert!(s.packets_dropped >= broken_bodies as u64);
        }
    }
}
