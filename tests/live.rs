//! The live view end to end (cargo feature `live`): while `run` drives the in-process
//! simulator with the camera, a WebSocket client speaking the Foxglove protocol subscribes
//! and receives camera, sonar and pose messages — the same bytes `run.mcap` holds, decoded
//! here by the wire format (protobuf fields, the JPEG decoded to a 640×480 frame) — while a
//! second client that subscribes to everything and then stops reading loses messages
//! (counted) without slowing the control loop (no tick overrun, the robot drives). A
//! client without the token, or with a wrong one, gets no connection.

use std::collections::{BTreeMap, BTreeSet};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};

use omnipilot::camera::decode::JpegToRgb;
use omnipilot::config::Config;
use omnipilot::runtime::run::{run_with, LiveSpec, RunHooks, RunOptions};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

const TOKEN: &str = "live-test-token-0123456789";

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Fields of a protobuf message by number (the last value of each), read by the wire
/// format: varints as their value's 8 little-endian bytes, the rest as they are.
fn pb_fields(mut b: &[u8]) -> BTreeMap<u32, Vec<u8>> {
    fn varint(b: &mut &[u8]) -> u64 {
        let mut v = 0;
        let mut shift = 0;
        loop {
            let byte = b[0];
            *b = &b[1..];
            v |= u64::from(byte & 0x7F) << shift;
            if byte & 0x80 == 0 {
                return v;
            }
            shift += 7;
        }
    }
    let mut out = BTreeMap::new();
    while !b.is_empty() {
        let key = varint(&mut b);
        let n = match key & 7 {
            0 => {
                out.insert((key >> 3) as u32, varint(&mut b).to_le_bytes().to_vec());
                continue;
            }
            1 => 8,
            5 => 4,
            2 => varint(&mut b) as usize,
            w => panic!("wire type {w}"),
        };
        out.insert((key >> 3) as u32, b[..n].to_vec());
        b = &b[n..];
    }
    out
}

/// Opens a Foxglove WebSocket connection to `addr` with `query` (`token=…`).
fn connect(addr: SocketAddr, query: &str) -> Result<WebSocket<TcpStream>, tungstenite::Error> {
    let mut req = format!("ws://{addr}/?{query}")
        .into_client_request()
        .unwrap();
    req.headers_mut().insert(
        "sec-websocket-protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    tungstenite::client(req, stream)
        .map(|(ws, _)| ws)
        .map_err(|e| match e {
            tungstenite::HandshakeError::Failure(e) => e,
            tungstenite::HandshakeError::Interrupted(_) => panic!("blocking handshake"),
        })
}

/// Shrinks the socket's kernel receive buffer so that a client that stops reading stops
/// the server's writes within a few frames (loopback buffers otherwise hold megabytes).
fn set_receive_buffer(stream: &TcpStream, bytes: i32) {
    use std::os::fd::AsRawFd;
    // SAFETY: the fd is an open socket owned by `stream`, the value a live c_int.
    let rc = unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        )
    };
    assert_eq!(rc, 0);
}

/// Reads JSON messages until the channels named `topics` are all advertised; their ids.
fn advertised(ws: &mut WebSocket<TcpStream>, topics: &[&str]) -> BTreeMap<String, u64> {
    let mut ids = BTreeMap::new();
    let mut info = false;
    while topics.iter().any(|t| !ids.contains_key(*t)) {
        let Message::Text(text) = ws.read().unwrap() else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
        match v["op"].as_str() {
            Some("serverInfo") => info = true,
            Some("advertise") => {
                for c in v["channels"].as_array().unwrap() {
                    let topic = c["topic"].as_str().unwrap().to_string();
                    // Schemas as Foxglove wants them: protobuf as a base64 descriptor set.
                    let enc = c["encoding"].as_str().unwrap();
                    assert_eq!(
                        c["schemaEncoding"].as_str().unwrap(),
                        if enc == "protobuf" {
                            "protobuf"
                        } else {
                            "jsonschema"
                        },
                        "{c}"
                    );
                    ids.insert(topic, c["id"].as_u64().unwrap());
                }
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(info, "serverInfo comes first");
    ids
}

fn subscribe(ws: &mut WebSocket<TcpStream>, channels: &[u64]) {
    let subs: Vec<serde_json::Value> = channels
        .iter()
        .enumerate()
        .map(|(k, c)| serde_json::json!({"id": 100 + k, "channelId": c}))
        .collect();
    let op = serde_json::json!({"op": "subscribe", "subscriptions": subs});
    ws.send(Message::text(op.to_string())).unwrap();
}

#[test]
fn a_viewer_sees_camera_sonar_and_pose_live_and_a_stalled_viewer_slows_nothing() {
    let _timing = crate::timing();
    let out = tempfile::tempdir().unwrap();
    let token_file = out.path().join("token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let opts = RunOptions {
        record: true,
        camera: Some("sim".into()),
        live: Some(LiveSpec {
            addr: "127.0.0.1:0".parse().unwrap(),
            allow_remote: false,
            token_file: Some(token_file),
        }),
        ..crate::fixtures::run_options(out.path(), 8.0)
    };
    let config = Config::load(&root().join("models/wander.toml")).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let hooks = RunHooks {
        live_address: Some(tx),
        ..RunHooks::default()
    };
    let run = std::thread::spawn(move || run_with(&config, &opts, hooks));
    let addr = rx.recv_timeout(Duration::from_secs(60)).unwrap();
    assert!(addr.ip().is_loopback());

    // No token, a wrong token: refused at the handshake (HTTP 401), no data.
    for query in ["", "token=live-test-token-WRONG-6789"] {
        match connect(addr, query) {
            Err(tungstenite::Error::Http(resp)) => assert_eq!(resp.status(), 401),
            Err(e) => panic!("{query:?}: {e}"),
            Ok(_) => panic!("{query:?}: connected without the token"),
        }
    }

    // The stalled viewer: subscribes to every channel, then never reads again.
    let mut stalled = connect(addr, &format!("token={TOKEN}")).unwrap();
    set_receive_buffer(stalled.get_ref(), 4096);
    let all = advertised(&mut stalled, &["/camera/image", "/sonar", "/odom"]);
    subscribe(&mut stalled, &all.values().copied().collect::<Vec<_>>());

    // The reading viewer.
    let mut ws = connect(addr, &format!("token={TOKEN}")).unwrap();
    let ids = advertised(
        &mut ws,
        &["/camera/image", "/sonar", "/odom", "/perception/floor_mask"],
    );
    let wanted = ["/camera/image", "/sonar", "/odom"];
    subscribe(&mut ws, &wanted.map(|t| ids[t]));
    // subscription id → topic, as subscribed above.
    let topic_of = |sub: u32| wanted[(sub - 100) as usize];
    let mut got: BTreeMap<&str, Vec<(u64, Vec<u8>)>> = BTreeMap::new();
    let started = Instant::now();
    while wanted.iter().any(|t| got.get(t).map_or(0, Vec::len) < 5) {
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "{:?}",
            got.iter().map(|(t, v)| (t, v.len())).collect::<Vec<_>>()
        );
        match ws.read().unwrap() {
            Message::Binary(b) => {
                assert_eq!(b[0], 1, "message data opcode");
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                let log_time = u64::from_le_bytes(b[5..13].try_into().unwrap());
                got.entry(topic_of(sub))
                    .or_default()
                    .push((log_time, b[13..].to_vec()));
            }
            Message::Text(_) => {}
            other => panic!("{other:?}"),
        }
    }
    drop(ws);
    let summary = run.join().unwrap().unwrap();
    drop(stalled);

    // The camera: protobuf foxglove.CompressedImage, a JPEG that decodes to 640×480.
    let (_, image) = &got["/camera/image"][0];
    let f = pb_fields(image);
    assert_eq!(f[&3], b"jpeg");
    let mut rgb = vec![0u8; 640 * 480 * 3];
    JpegToRgb::new()
        .decode_into(&f[&2], 640, 480, &mut rgb)
        .unwrap();
    assert!(rgb.iter().any(|&v| v > 0));
    // The sonar: a point cloud of float32 (x, y, z, range) points, each within 5 m of
    // the odometry pose; the pose: JSON in frame odom.
    let (sonar_t, sonar) = got["/sonar"].last().unwrap();
    let f = pb_fields(sonar);
    assert_eq!(f[&2], b"odom");
    let points: Vec<[f32; 4]> = f[&6]
        .chunks_exact(16)
        .map(|p| {
            std::array::from_fn(|k| f32::from_le_bytes(p[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect();
    assert!(!points.is_empty() && points.len() <= 16);
    let (_, pose) = got["/odom"]
        .iter()
        .min_by_key(|(t, _)| t.abs_diff(*sonar_t))
        .unwrap();
    let pose: serde_json::Value = serde_json::from_slice(pose).unwrap();
    assert_eq!(pose["frame_id"], "odom");
    let (px, py) = (
        pose["pose"]["position"]["x"].as_f64().unwrap(),
        pose["pose"]["position"]["y"].as_f64().unwrap(),
    );
    for p in &points {
        let d = (f64::from(p[0]) - px).hypot(f64::from(p[1]) - py);
        assert!(
            d < 5.5 && p[3] > 0.0 && p[3] < 5.0,
            "{p:?} from ({px}, {py})"
        );
    }
    // What came live is what run.mcap holds: the same bytes at the same log times.
    let bytes = std::fs::read(out.path().join("run.mcap")).unwrap();
    let recorded: BTreeSet<(String, u64, Vec<u8>)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| wanted.contains(&m.channel.topic.as_str()))
        .map(|m| (m.channel.topic.clone(), m.log_time, m.data.to_vec()))
        .collect();
    for (topic, msgs) in &got {
        for (t, data) in msgs {
            assert!(
                recorded.contains(&(topic.to_string(), *t, data.clone())),
                "{topic} at {t} is not in run.mcap as sent"
            );
        }
    }

    // The stalled viewer lost messages, counted; the control loop never overran and the
    // robot drove.
    let live = summary.live.as_ref().expect("live stats");
    eprintln!("live view: {live:?}; overruns {}", summary.control.overruns);
    assert!(live.messages_dropped > 0, "{live:?}");
    assert_eq!(
        (live.clients_connected, live.clients_refused),
        (2, 2),
        "{live:?}"
    );
    assert_eq!(summary.control.overruns, 0, "{:?}", summary.control);
    assert!(summary.distance_m > 0.3, "drove {} m", summary.distance_m);
    assert!(
        summary.max_command_gap_ms < 250.0,
        "{}",
        summary.max_command_gap_ms
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(json["live"]["messages_dropped"], live.messages_dropped);
}

#[test]
fn live_needs_the_recording_and_a_proper_token() {
    let out = tempfile::tempdir().unwrap();
    let config = Config::load(&root().join("models/wander.toml")).unwrap();
    let mut opts = RunOptions {
        live: Some(LiveSpec {
            addr: "127.0.0.1:0".parse().unwrap(),
            allow_remote: false,
            token_file: None,
        }),
        ..crate::fixtures::run_options(out.path(), 1.0)
    };
    let e = run_with(&config, &opts, RunHooks::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("--no-record"), "{e}");
    let short = out.path().join("short");
    std::fs::write(&short, "abc\n").unwrap();
    opts.record = true;
    opts.live.as_mut().unwrap().token_file = Some(short.clone());
    let e = format!(
        "{:#}",
        run_with(&config, &opts, RunHooks::default()).unwrap_err()
    );
    assert!(e.contains("short") && e.contains("at least 16"), "{e}");
    opts.live.as_mut().unwrap().addr = "0.0.0.0:0".parse().unwrap();
    std::fs::write(&short, format!("{TOKEN}\n")).unwrap();
    let e = format!(
        "{:#}",
        run_with(&config, &opts, RunHooks::default()).unwrap_err()
    );
    assert!(e.contains("--live-allow-remote"), "{e}");
}
