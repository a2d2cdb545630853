//! Recordings under damage: a `kill -9` of a running `omnipilot run` leaves a complete MCAP
//! file up to its last flush, read by the `mcap` crate and by an independent record walker
//! written here from the MCAP spec (record framing, chunk CRCs, footer and magic at the
//! end); a changed byte in a chunk is caught by its CRC and that chunk alone is skipped and
//! reported by replay and `demo-export`; a message that does not decode (in a chunk without
//! a CRC) is skipped alone.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use omnipilot::act::Verdict;
use omnipilot::camera::replay::ImageRecording;
use omnipilot::demo::export::export;
use omnipilot::geom::Pose2;
use omnipilot::motion::Command;
use omnipilot::perception::features::FeatureVector;
use omnipilot::runtime::recorder::Recorder;
use omnipilot::task::Task;

/// The MCAP magic (spec: "Magic").
const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320), bit by bit: the checksum the MCAP
/// spec names, computed without the crate the writer and our reader use.
fn crc32_ieee(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// What the independent walker found.
#[derive(Debug, Default)]
struct Walk {
    messages: usize,
    /// (byte offset of the chunk record, whether its CRC matched).
    chunks: Vec<(usize, bool)>,
    footer: bool,
    /// Everything that breaks the spec's framing: a length past the end, no footer.
    problems: Vec<String>,
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

/// Walks `bytes` by the MCAP spec: magic, then records (opcode u8, length u64, body) until
/// the Footer, which must be followed by the magic and the end of the file; a Chunk's body
/// is message_start u64, message_end u64, uncompressed_size u64, uncompressed_crc u32,
/// compression (u32 length + bytes), records (u64 length + bytes), and its records are
/// framed the same way.
fn walk(bytes: &[u8]) -> Walk {
    let mut w = Walk::default();
    if !bytes.starts_with(&MAGIC) {
        w.problems.push("no leading magic".into());
        return w;
    }
    let mut pos = 8;
    while pos < bytes.len() {
        if bytes.len() - pos < 9 {
            w.problems.push(format!("record header cut at {pos}"));
            return w;
        }
        let (op, len) = (bytes[pos], u64_at(bytes, pos + 1));
        if len > (bytes.len() - pos - 9) as u64 {
            w.problems
                .push(format!("record {op:#x} at {pos} claims {len} bytes"));
            return w;
        }
        let body = &bytes[pos + 9..pos + 9 + len as usize];
        match op {
            0x02 => {
                w.footer = true;
                let end = pos + 9 + len as usize;
                if bytes[end..] != MAGIC {
                    w.problems
                        .push("the footer is not followed by the magic alone".into());
                }
                return w;
            }
            0x05 => w.messages += 1,
            0x06 => {
                let crc = u32_at(body, 24);
                let clen = u32_at(body, 28) as usize;
                let compression = &body[32..32 + clen];
                assert!(compression.is_empty(), "the recorder writes no compression");
                let rlen = u64_at(body, 32 + clen) as usize;
                let records = &body[40 + clen..40 + clen + rlen];
                let ok = crc == 0 || crc == crc32_ieee(records);
                w.chunks.push((pos, ok));
                let mut at = 0;
                while at < records.len() {
                    let (rop, rl) = (records[at], u64_at(records, at + 1) as usize);
                    if at + 9 + rl > records.len() {
                        w.problems
                            .push(format!("chunk at {pos}: record past its end"));
                        break;
                    }
                    w.messages += usize::from(rop == 0x05);
                    at += 9 + rl;
                }
            }
            _ => {}
        }
        pos += 9 + len as usize;
    }
    w.problems.push("no footer".into());
    w
}

/// Messages through the `mcap` crate's streaming reader; panics on any error.
fn mcap_crate_messages(bytes: &[u8]) -> usize {
    let mut n = 0;
    for m in mcap::MessageStream::new(bytes).expect("header") {
        m.expect("every message readable");
        n += 1;
    }
    n
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn a_run_killed_with_sigkill_leaves_a_complete_mcap_file_up_to_its_last_flush() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_omnipilot"))
        .current_dir(root())
        .args(["run", "--duration-s", "30", "--quiet", "--out"])
        .arg(out.path())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    child.kill().unwrap(); // SIGKILL: no handler, no summary
    child.wait().unwrap();
    let bytes = std::fs::read(out.path().join("run.mcap")).unwrap();

    let w = walk(&bytes);
    assert!(w.problems.is_empty(), "{:?}", w.problems);
    assert!(w.footer);
    assert!(w.chunks.iter().all(|(_, ok)| *ok), "{:?}", w.chunks);
    // 2.5 s at 10 Hz with four messages a tick, flushed every second: at least one flush.
    assert!(w.messages >= 30, "{w:?}");
    assert_eq!(mcap_crate_messages(&bytes), w.messages);
    // No summary (the run was killed), which readers take as an unindexed file.
    assert!(mcap::read::Summary::read(&bytes).unwrap().is_none());
    let mut n = 0;
    let read = omnipilot::mcap_read::for_each_message(&bytes, Path::new("run.mcap"), |_| {
        n += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(
        (n, read.damage.any()),
        (w.messages, false),
        "{:?}",
        read.damage
    );
}

/// A recording with features (feature 0 is `1.5 + k` in second k), commands and truth, one
/// chunk a second (flushed after every frame), finished.
fn feature_recording(path: &Path, seconds: usize) {
    let mut rec = Recorder::create(path, "c.toml", "", &BTreeMap::new()).unwrap();
    rec.add_camera(&[("rig.toml".into(), "application/toml".into(), b"x".to_vec())])
        .unwrap();
    let (w, h) = (64, 48);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect();
    for k in 0..seconds {
        let t = k as f64 + 0.1;
        let mut f = FeatureVector::default();
        f.0[0] = 1.5 + k as f64;
        rec.record_truth(&Pose2::new(k as f64, 0.0, 0.0), t)
            .unwrap();
        rec.record_image(&rgb, w, h, 80, t).unwrap();
        rec.record_features(&f, t).unwrap();
        let cmd = Command {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        };
        rec.record_command(cmd, Verdict::Clear, t + 0.05).unwrap();
        rec.maybe_flush(k as f64 + 1.0).unwrap();
    }
    rec.finish().unwrap();
}

/// The byte offset of `needle` in `bytes` (the only one).
fn find(bytes: &[u8], needle: &[u8]) -> usize {
    let hits: Vec<usize> = bytes
        .windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(hits.len(), 1, "{:?}", String::from_utf8_lossy(needle));
    hits[0]
}

/// Sets the CRC of the chunk holding byte `at` to 0 ("not computed", spec).
fn clear_chunk_crc(bytes: &mut [u8], at: usize) {
    let w = walk(bytes);
    let chunk = w.chunks.iter().rev().find(|(p, _)| *p < at).unwrap().0;
    bytes[chunk + 9 + 24..chunk + 9 + 28].fill(0);
}

#[test]
fn a_changed_digit_in_a_feature_message_fails_its_chunk_crc_and_only_that_chunk_is_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    feature_recording(&path, 6);
    let mut bytes = std::fs::read(&path).unwrap();
    // Second 3's feature 0 is 4.5: make it 9.5.
    let at = find(&bytes, b":4.5,");
    bytes[at + 1] = b'9';
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    assert_eq!(walk(&bytes).chunks.iter().filter(|(_, ok)| !ok).count(), 1);

    let csv = dir.path().join("bad.csv");
    let e = export(&bad, Task::Wander, None, &csv).unwrap();
    assert_eq!((e.rows, e.damage.skipped_chunks), (5, 1), "{e:?}");
    assert!(e.damage.reasons[0].contains("CRC"), "{e:?}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(!text.contains("9.5") && text.contains("5.5"), "{text}");
    // Replay reads the other five frames and names the skipped chunk.
    let r = ImageRecording::open(&bad, None, None).unwrap();
    assert_eq!((r.frames.len(), r.damage.skipped_chunks), (5, 1));
    assert!(r.damage.to_string().contains("CRC"), "{}", r.damage);
    // The untouched file exports every second with nothing skipped.
    let e = export(&path, Task::Wander, None, &dir.path().join("ok.csv")).unwrap();
    assert_eq!(e.rows, 6);
    assert!(!e.damage.any(), "{e:?}");
}

#[test]
fn one_undecodable_message_is_skipped_alone_by_replay_and_export() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    feature_recording(&path, 6);
    let mut bytes = std::fs::read(&path).unwrap();
    // Second 2's image (protobuf: field 3, 4 bytes, "jpeg") gets the format "jpex"; second
    // 4's features stop being JSON. Both chunks lose their CRC, so the chunks are read and
    // the messages themselves are refused.
    let formats: Vec<usize> = bytes
        .windows(6)
        .enumerate()
        .filter(|(_, w)| *w == b"\x1a\x04jpeg")
        .map(|(i, _)| i + 2)
        .collect();
    assert_eq!(formats.len(), 6);
    let img = formats[2] + 3;
    bytes[img] = b'x';
    clear_chunk_crc(&mut bytes, img);
    let feat = find(&bytes, b":5.5,");
    bytes[feat] = b'}';
    clear_chunk_crc(&mut bytes, feat);
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();

    let r = ImageRecording::open(&bad, None, None).unwrap();
    assert_eq!(r.frames.len(), 5);
    assert_eq!((r.damage.skipped_chunks, r.damage.skipped_messages), (0, 1));
    assert!(r.damage.reasons[0].contains("\"jpex\""), "{}", r.damage);
    let e = export(&bad, Task::Wander, None, &dir.path().join("bad.csv")).unwrap();
    assert_eq!((e.rows, e.damage.skipped_messages), (5, 1), "{e:?}");
    assert!(e.damage.reasons[0].contains("features"), "{e:?}");
}
