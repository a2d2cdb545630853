//! The one reader of MCAP recordings (replay, `perceive --recording`, `demo-export`): walks
//! the file record by record as the MCAP spec lays it out, checks every chunk's CRC, and
//! skips what is damaged instead of refusing the file.
//!
//! - A chunk whose CRC does not match its records (one changed digit in a message), that
//!   is malformed inside, or that is compressed (this build reads uncompressed chunks only,
//!   as the recorder writes them) is left out, counted and reported in [`Damage`].
//! - A message on a channel never defined (its definition was in a skipped chunk), or one
//!   the caller refuses (JSON that does not parse, an image that does not decode), is left
//!   out, counted and reported.
//! - A record that claims more bytes than the file has ends the walk: the file was cut (a
//!   killed run); everything before it is read and [`Damage::truncated`] says where.
//!
//! Only a file that does not start with the MCAP magic and header is refused. A finished
//! file's summary is read first for its channel definitions, so a corrupt chunk holding them
//! does not take the later messages along.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use mcap::records::{op, Record};
use thiserror::Error;

/// Reasons kept in [`Damage::reasons`]; the counts go on past it.
const MAX_REASONS: usize = 8;

#[derive(Debug, Error)]
pub enum McapReadError {
    #[error(transparent)]
    File(#[from] crate::files::FileError),
    #[error("recording {path}: not a readable MCAP file: {reason}")]
    NotMcap { path: PathBuf, reason: String },
}

/// What was left out of a recording, and why.
#[derive(Debug, Default, Clone, PartialEq, serde::Serialize)]
pub struct Damage {
    /// Chunks left out: CRC mismatch, malformed inside, or compressed.
    pub skipped_chunks: usize,
    /// Messages left out: on an unknown channel, malformed, or refused by the reader.
    pub skipped_messages: usize,
    /// The first reasons, each with its byte offset.
    pub reasons: Vec<String>,
    /// Where the file ends early (a record cut short, or no footer), if it does.
    pub truncated: Option<String>,
}

impl Damage {
    /// Whether anything was left out or the file was cut.
    pub fn any(&self) -> bool {
        self.skipped_chunks > 0 || self.skipped_messages > 0 || self.truncated.is_some()
    }

    fn note(&mut self, reason: String) {
        if self.reasons.len() < MAX_REASONS {
            self.reasons.push(reason);
        }
    }

    /// Counts a message the reader refused (after [`for_each_message`] handed it over).
    pub fn skip_message(&mut self, reason: String) {
        self.skipped_messages += 1;
        self.note(reason);
    }

    fn skip_chunk(&mut self, reason: String) {
        self.skipped_chunks += 1;
        self.note(reason);
    }
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} chunks and {} messages skipped",
            self.skipped_chunks, self.skipped_messages
        )?;
        if !self.reasons.is_empty() {
            write!(f, " ({})", self.reasons.join("; "))?;
        }
        if let Some(t) = &self.truncated {
            write!(f, "; {t}")?;
        }
        Ok(())
    }
}

/// One message as the reader hands it over: its channel's names (valid during the call)
/// and its bytes, borrowed from the file's bytes (`'b`).
#[derive(Debug, Clone, Copy)]
pub struct Message<'c, 'b> {
    pub topic: &'c str,
    /// The channel's schema name (`foxglove.CompressedImage`), if it has a known schema.
    pub schema_name: Option<&'c str>,
    /// The channel's message encoding (`json`, `protobuf`, …).
    pub encoding: &'c str,
    pub log_time_ns: u64,
    pub data: &'b [u8],
}

/// What a walk over a recording found besides the messages.
#[derive(Debug, Default, Clone)]
pub struct ReadSummary {
    /// Messages handed to the callback and accepted by it.
    pub messages: usize,
    /// Metadata records (name, key → value), in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    pub damage: Damage,
}

impl ReadSummary {
    /// The value of `key` in the first metadata record called `name`.
    pub fn metadata_value(&self, name: &str, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, m)| m.get(key))
            .map(String::as_str)
    }
}

/// The bytes of the recording at `path` (a regular file of at most
/// [`crate::files::RECORDING`]'s size).
pub fn read_file(path: &Path) -> Result<Vec<u8>, McapReadError> {
    Ok(crate::files::read(path, crate::files::RECORDING)?)
}

struct ChannelInfo {
    topic: String,
    encoding: String,
    schema_id: u16,
}

#[derive(Default)]
struct Walker {
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, ChannelInfo>,
    summary: ReadSummary,
}

/// Calls `on_message` for every readable message of the MCAP file `bytes` (named `path` in
/// errors), in file order; a message it answers with `Err(reason)` is counted as skipped.
pub fn for_each_message<'b, F>(
    bytes: &'b [u8],
    path: &Path,
    mut on_message: F,
) -> Result<ReadSummary, McapReadError>
where
    F: FnMut(&Message<'_, 'b>) -> Result<(), String>,
{
    let not_mcap = |reason: String| McapReadError::NotMcap {
        path: path.to_owned(),
        reason,
    };
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(not_mcap("it does not start with the MCAP magic".into()));
    }
    match next_record(bytes, mcap::MAGIC.len()) {
        Ok(Some((op::HEADER, _, _))) => {}
        Ok(Some((other, _, _))) => {
            return Err(not_mcap(format!(
                "the first record has opcode {other:#04x}, not the header"
            )))
        }
        Ok(None) | Err(_) => return Err(not_mcap("the header record is cut short".into())),
    }
    let mut w = Walker::default();
    w.read_summary_channels(bytes);
    let mut pos = mcap::MAGIC.len();
    let mut footer = false;
    loop {
        let (opcode, body, next) = match next_record(bytes, pos) {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(why) => {
                w.summary.damage.truncated = Some(why);
                break;
            }
        };
        match opcode {
            op::FOOTER => {
                footer = true;
                break;
            }
            op::CHUNK => w.chunk(pos, body, &mut on_message),
            _ => w.record(pos, opcode, body, &mut on_message),
        }
        pos = next;
    }
    if !footer && w.summary.damage.truncated.is_none() {
        w.summary.damage.truncated = Some(format!(
            "the file ends at byte {} without a footer (the writer did not finish)",
            bytes.len()
        ));
    }
    Ok(w.summary)
}

/// One framed record: (opcode, body, offset of the next record).
type Framed<'b> = (u8, &'b [u8], usize);

/// The record at `pos`; `None` at the end of the bytes; `Err` when the record is cut short.
fn next_record(bytes: &[u8], pos: usize) -> Result<Option<Framed<'_>>, String> {
    if pos == bytes.len() {
        return Ok(None);
    }
    let Some(head) = bytes.get(pos..pos + 9) else {
        return Err(format!(
            "the file is cut at byte {}, inside a record header at byte {pos}",
            bytes.len()
        ));
    };
    let opcode = head[0];
    let len = u64::from_le_bytes(head[1..9].try_into().expect("8 bytes"));
    let left = (bytes.len() - pos - 9) as u64;
    if len > left {
        return Err(format!(
            "the record at byte {pos} (opcode {opcode:#04x}) claims {len} bytes where {left} \
             remain: the file is cut there (a killed run keeps what was flushed before)"
        ));
    }
    let end = pos + 9 + len as usize;
    Ok(Some((opcode, &bytes[pos + 9..end], end)))
}

impl Walker {
    /// Schema and channel definitions from a finished file's summary section; a file
    /// without a valid footer has none to offer, which is no error.
    fn read_summary_channels(&mut self, bytes: &[u8]) {
        let magic = mcap::MAGIC.len();
        // Footer record: opcode, length 20, summary_start, summary_offset_start, crc.
        let Some(footer_at) = bytes.len().checked_sub(magic + 9 + 20) else {
            return;
        };
        if !bytes.ends_with(mcap::MAGIC) || bytes[footer_at] != op::FOOTER {
            return;
        }
        let field = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8"));
        let summary_start = field(footer_at + 9);
        if summary_start == 0 || summary_start >= footer_at as u64 {
            return;
        }
        let mut pos = summary_start as usize;
        while let Ok(Some((opcode, body, next))) = next_record(bytes, pos) {
            if next > footer_at {
                break;
            }
            if matches!(opcode, op::SCHEMA | op::CHANNEL) {
                if let Ok(r) = mcap::parse_record(opcode, body) {
                    self.define(r);
                }
            }
            pos = next;
        }
    }

    fn define(&mut self, record: Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                self.channels.insert(
                    c.id,
                    ChannelInfo {
                        topic: c.topic,
                        encoding: c.message_encoding,
                        schema_id: c.schema_id,
                    },
                );
            }
            _ => {}
        }
    }

    /// One chunk: CRC checked, then its records in order.
    fn chunk<'b, F>(&mut self, pos: usize, body: &'b [u8], on_message: &mut F)
    where
        F: FnMut(&Message<'_, 'b>) -> Result<(), String>,
    {
        let (header, records) = match mcap::parse_record(op::CHUNK, body) {
            Ok(Record::Chunk { header, data }) => (header, data),
            Ok(_) => unreachable!("a chunk opcode parses to a chunk"),
            Err(e) => {
                self.summary
                    .damage
                    .skip_chunk(format!("chunk at byte {pos}: malformed header ({e})"));
                return;
            }
        };
        let records: &[u8] = match records {
            std::borrow::Cow::Borrowed(r) => r,
            std::borrow::Cow::Owned(_) => unreachable!("parse_record borrows chunk data"),
        };
        if !header.compression.is_empty() {
            self.summary.damage.skip_chunk(format!(
                "chunk at byte {pos}: compression {:?} is not supported (uncompressed only)",
                header.compression
            ));
            return;
        }
        // A CRC of 0 means the writer computed none (spec).
        let crc = crc32fast::hash(records);
        if header.uncompressed_crc != 0 && crc != header.uncompressed_crc {
            self.summary.damage.skip_chunk(format!(
                "chunk at byte {pos}: CRC {crc:#010x} of its records, {:#010x} stored: corrupt",
                header.uncompressed_crc
            ));
            return;
        }
        // Byte offset of the chunk's records in the file, for the reasons.
        let records_at = pos + 9 + (records.as_ptr() as usize - body.as_ptr() as usize);
        let mut at = 0;
        loop {
            match next_record(records, at) {
                Ok(Some((opcode, rbody, next))) => {
                    self.record(records_at + at, opcode, rbody, on_message);
                    at = next;
                }
                Ok(None) => break,
                Err(why) => {
                    self.summary.damage.skip_chunk(format!(
                        "chunk at byte {pos}: the rest is malformed ({why})"
                    ));
                    break;
                }
            }
        }
    }

    /// One record, outside a chunk or inside one, starting at byte `pos` of the file.
    fn record<'b, F>(&mut self, pos: usize, opcode: u8, body: &'b [u8], on_message: &mut F)
    where
        F: FnMut(&Message<'_, 'b>) -> Result<(), String>,
    {
        if !matches!(
            opcode,
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA
        ) {
            return;
        }
        let record = match mcap::parse_record(opcode, body) {
            Ok(r) => r,
            Err(e) => {
                let what = if opcode == op::MESSAGE {
                    self.summary.damage.skipped_messages += 1;
                    "message"
                } else {
                    "definition"
                };
                self.summary
                    .damage
                    .note(format!("{what} at byte {pos}: malformed ({e})"));
                return;
            }
        };
        match record {
            Record::Message { header, data } => {
                let data: &'b [u8] = match data {
                    std::borrow::Cow::Borrowed(d) => d,
                    std::borrow::Cow::Owned(_) => unreachable!("parse_record borrows messages"),
                };
                let Some(c) = self.channels.get(&header.channel_id) else {
                    self.summary.damage.skip_message(format!(
                        "message at byte {pos}: unknown channel {} (defined in a skipped chunk?)",
                        header.channel_id
                    ));
                    return;
                };
                let m = Message {
                    topic: &c.topic,
                    schema_name: self.schemas.get(&c.schema_id).map(String::as_str),
                    encoding: &c.encoding,
                    log_time_ns: header.log_time,
                    data,
                };
                match on_message(&m) {
                    Ok(()) => self.summary.messages += 1,
                    Err(reason) => self
                        .summary
                        .damage
                        .skip_message(format!("message at byte {pos} on {}: {reason}", c.topic)),
                }
            }
            Record::Metadata(m) => self.summary.metadata.push((m.name, m.metadata)),
            other => self.define(other),
        }
    }
}
