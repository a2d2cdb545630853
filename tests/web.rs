//! The browser teaching station end to end: `run --teleop web` on the in-process simulator
//! with the simulated camera, headless Chromium through chromedriver (`support/webdriver.rs`)
//! with a fake steering wheel injected before the page loads, a second client that may only
//! watch, and requests without the token, with a wrong one, or from a foreign origin.
//! Distances and headings from the simulator's truth in the run's recording.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use omnipilot::config::Config;
use omnipilot::runtime::recorder::topics;
use omnipilot::runtime::run::{run, RunOptions};

#[path = "support/webdriver.rs"]
mod webdriver;

const TOKEN: &str = "0123456789abcdef0123456789abcdef";

/// The fake wheel: a non-standard gamepad (axis 0 the wheel, -1 full left; axis 1 the
/// accelerator and axis 2 the brake, 1 released and -1 pressed) whose calibration is put
/// in the page's storage as the calibration step would, before the page's own script runs.
/// It also notes when the tab was last hidden (`__hiddenAt`, wall ms), as the page saw it.
const FAKE_WHEEL: &str = r#"(() => {
  const pad = { id: "Fake Wheel (Vendor: 046d Product: c24f)", index: 0, connected: true,
                mapping: "", timestamp: 0, axes: [0, 1, 1, 0], buttons: [] };
  window.__pad = pad;
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "hidden") window.__hiddenAt = Date.now();
  });
  Object.defineProperty(Navigator.prototype, "getGamepads",
                        { value: () => [pad], configurable: true });
  try {
    localStorage.setItem("omnipilot.calib." + pad.id, JSON.stringify({ lock_deg: 900,
      wheel: { axis: 0, left: -1, right: 1 }, accel: { axis: 1, rest: 1, full: -1 },
      brake: { axis: 2, rest: 1, full: -1 } }));
  } catch (e) {}
})();"#;

fn wall_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// One raw HTTP GET with extra header lines; the status code and the whole answer.
fn get(port: u16, target: &str, headers: &str) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    write!(
        s,
        "GET {target} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{headers}\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).to_string();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, text)
}

/// The true poses (wall s, x m, y m, heading rad) and the safe commands (wall s, v m/s)
/// of a recording.
#[allow(clippy::type_complexity)]
fn recorded(out: &Path) -> (Vec<(f64, f64, f64, f64)>, Vec<(f64, f64)>) {
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let (mut poses, mut commands) = (Vec::new(), Vec::new());
    for m in mcap::MessageStream::new(&bytes)
        .unwrap()
        .filter_map(Result::ok)
    {
        let t = m.log_time as f64 * 1e-9;
        if m.channel.topic == topics::SIM_TRUTH {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let (p, q) = (&v["pose"]["position"], &v["pose"]["orientation"]);
            let heading = 2.0 * q["z"].as_f64().unwrap().atan2(q["w"].as_f64().unwrap());
            poses.push((
                t,
                p["x"].as_f64().unwrap(),
                p["y"].as_f64().unwrap(),
                heading,
            ));
        } else if m.channel.topic == topics::COMMAND {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            commands.push((t, v["v_m_s"].as_f64().unwrap()));
        }
    }
    poses.sort_by(|a, b| a.0.total_cmp(&b.0));
    commands.sort_by(|a, b| a.0.total_cmp(&b.0));
    (poses, commands)
}

/// Path length (m) and net heading change (rad, unwrapped) between two wall times.
fn travel(poses: &[(f64, f64, f64, f64)], from_s: f64, to_s: f64) -> (f64, f64) {
    let w: Vec<_> = poses
        .iter()
        .filter(|p| p.0 >= from_s && p.0 <= to_s)
        .collect();
    let dist = w
        .windows(2)
        .map(|p| (p[1].1 - p[0].1).hypot(p[1].2 - p[0].2))
        .sum();
    let turn = w
        .windows(2)
        .map(|p| omnipilot::geom::wrap_angle(p[1].3 - p[0].3))
        .sum();
    (dist, turn)
}

/// Polls `script` in the page until it returns true (≤ `secs`).
fn wait_for(session: &webdriver::Session, script: &str, secs: f64) -> bool {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        if session.execute(script) == serde_json::Value::Bool(true) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

/// What the issue asks the station to show, in one run (≈ 20 s):
/// - no token, a wrong token, a socket without the cookie: 401; a foreign origin: 403;
///   the token gives an HttpOnly, SameSite=Strict cookie;
/// - the page (in Chromium, with the token) shows camera frames, and bird's-eye frames
///   once its button is pressed;
/// - the fake wheel drives the simulated robot: full accelerator, wheel centred, 2 s →
///   ≥ 0.3 m straight ahead (0.3 m/s less the 0.3 m/s² ramp) turning < 5°, while a second
///   client, watching, sends full-right turns that are ignored; wheel full left, no
///   accelerator, 2 s → turns left 35–65° (30 °/s), moving < 0.05 m;
/// - hiding the tab (another tab in front) while it drives at 0.06 m/s: by the truth the
///   robot stands (< 5 mm/s) within 500 ms, until the tab is shown again;
/// - closing the page (navigating away) while it drives: the recorded safe command is 0
///   within 500 ms, and the robot stands once braked although the watcher keeps sending;
/// - the recording exports as a demonstration (`demo-export`).
#[test]
fn the_browser_station_drives_with_the_token_and_only_its_driver() {
    let _timing = crate::alone();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = Config::load(&root.join("models/wander.toml")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let token_file = out.path().join("web.token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let shot = root.join("target/test-output/web_station.png");
    let shot_path = shot.clone();
    // Chromium starts while the run builds.
    let driver = webdriver::Driver::start();
    let browser = std::thread::spawn(move || {
        let t0 = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the station never listened"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        // Refused: no token, a wrong one, the socket without the cookie.
        assert_eq!(get(port, "/", "").0, 401);
        assert_eq!(get(port, &format!("/?token={}", "f".repeat(32)), "").0, 401);
        let upgrade = "Connection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: 13\r\n\
                       Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n";
        let origin = format!("Origin: http://127.0.0.1:{port}\r\n");
        assert_eq!(get(port, "/ws", &format!("{upgrade}{origin}")).0, 401);
        let (status, answer) = get(port, &format!("/?token={TOKEN}"), "");
        assert_eq!(status, 303, "{answer}");
        let set_cookie = answer
            .lines()
            .find(|l| l.to_ascii_lowercase().starts_with("set-cookie:"))
            .expect("a cookie")
            .to_string();
        assert!(set_cookie.contains("HttpOnly") && set_cookie.contains("SameSite=Strict"));
        let cookie = set_cookie["set-cookie:".len()..]
            .split(';')
            .next()
            .unwrap()
            .trim()
            .to_string();
        let with_cookie = format!("Cookie: {cookie}\r\n");
        let evil = "Origin: http://evil.example\r\n";
        assert_eq!(
            get(port, "/ws", &format!("{upgrade}{with_cookie}{evil}")).0,
            403
        );
        assert_eq!(get(port, "/", &with_cookie).0, 200);

        let session = driver.session();
        session.add_script_before_load(FAKE_WHEEL);
        session.navigate(&format!(
            "http://127.0.0.1:{port}/?token=wrong-token-0123456789"
        ));
        let body = session.execute("return document.body.innerText;");
        assert!(body.as_str().unwrap_or("").contains("401"), "{body}");
        session.navigate(&format!("http://127.0.0.1:{port}/?token={TOKEN}"));
        assert!(
            wait_for(
                &session,
                "return window.omnipilot.framesShown >= 3 && window.omnipilot.role === 'driver';",
                15.0
            ),
            "the page shows no frames or does not drive: {}",
            session.execute("return JSON.stringify(window.omnipilot);")
        );

        // The watcher: the cookie and the right origin, turning right all along.
        let watcher = std::thread::spawn(move || {
            let stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
            let req = tungstenite::http::Request::builder()
                .uri(format!("ws://127.0.0.1:{port}/ws"))
                .header("Host", format!("127.0.0.1:{port}"))
                .header("Origin", format!("http://127.0.0.1:{port}"))
                .header("Cookie", cookie)
                .header("Connection", "Upgrade")
                .header("Upgrade", "websocket")
                .header("Sec-WebSocket-Version", "13")
                .header(
                    "Sec-WebSocket-Key",
                    tungstenite::handshake::client::generate_key(),
                )
                .body(())
                .unwrap();
            let (mut ws, _) = tungstenite::client(req, stream).expect("the watcher connects");
            ws.get_ref()
                .set_read_timeout(Some(Duration::from_millis(20)))
                .unwrap();
            let mut hello_driver = None;
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(12) {
                let turn = r#"{"wheel_deg": 90, "accel": 1, "brake": 0}"#;
                if ws.send(tungstenite::Message::text(turn)).is_err() {
                    break;
                }
                while let Ok(m) = ws.read() {
                    if let tungstenite::Message::Text(t) = m {
                        let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
                        if v["type"] == "hello" {
                            hello_driver = v["driver"].as_bool();
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            hello_driver
        });
        std::thread::sleep(Duration::from_millis(300));
        let straight_s = wall_s();
        session.execute("window.__pad.axes[1] = -1; return true;");
        std::thread::sleep(Duration::from_secs(2));
        session.execute("window.__pad.axes[1] = 1; window.__pad.axes[0] = -1; return true;");
        let turn_s = wall_s();
        std::thread::sleep(Duration::from_millis(1000));
        std::fs::create_dir_all(shot_path.parent().unwrap()).unwrap();
        std::fs::write(&shot_path, session.screenshot()).unwrap();
        while wall_s() < turn_s + 2.3 {
            std::thread::sleep(Duration::from_millis(20));
        }
        // A fifth of the accelerator: 0.06 m/s, which the 0.3 m/s² deceleration stops in
        // 0.2 s (at full speed it would take 1 s, past the 500 ms a hidden tab is allowed).
        session.execute("window.__pad.axes[0] = 0; window.__pad.axes[1] = 0.6; return true;");
        // The bird's-eye view on the button, then back.
        session.execute("document.getElementById('btn-bird').click(); return true;");
        assert!(
            wait_for(&session, "return window.omnipilot.lastKind === 1;", 3.0),
            "no bird's-eye frame"
        );
        std::fs::create_dir_all(shot_path.parent().unwrap()).unwrap();
        std::fs::write(
            shot_path.with_file_name("web_station_birds_eye.png"),
            session.screenshot(),
        )
        .unwrap();
        session.execute("document.getElementById('btn-omni').click(); return true;");
        std::thread::sleep(Duration::from_millis(500));
        // The tab hidden for 1 s while it drives, as a browser hides it: a second tab brought
        // to the front (headless Chromium then reports this one hidden and fires its
        // visibilitychange), then this one again. The moment is the page's own
        // (`__hiddenAt`), the end the time just before this tab returns to the front.
        let page = session.window();
        let other = session.new_tab();
        session.switch_to(&other);
        std::thread::sleep(Duration::from_millis(1000));
        let shown_s = wall_s();
        session.switch_to(&page);
        let hidden_ms = session.execute("return window.__hiddenAt || 0;");
        let hidden_s = hidden_ms.as_f64().unwrap_or(0.0) * 1e-3;
        assert!(
            hidden_s > 0.0 && hidden_s < shown_s,
            "the tab never reported itself hidden: {hidden_ms}"
        );
        session.execute("window.__pad.axes[1] = -1; return true;");
        std::thread::sleep(Duration::from_millis(1000));
        let close_s = wall_s();
        session.navigate("about:blank");
        let hello_driver = watcher.join().unwrap();
        (
            straight_s,
            turn_s,
            (hidden_s, shown_s),
            close_s,
            hello_driver,
        )
    });
    let opts = RunOptions {
        record: true,
        camera: Some("sim".into()),
        teleop: Some(format!(
            "web:127.0.0.1:{port},token-file={}",
            token_file.display()
        )),
        ..crate::fixtures::run_options(out.path(), 20.0)
    };
    let s = run(&config, &opts).unwrap();
    let (straight_s, turn_s, (hidden_s, shown_s), close_s, hello_driver) = browser.join().unwrap();
    println!("screenshot of the station: {}", shot.display());
    assert_eq!(
        hello_driver,
        Some(false),
        "the second client was offered the wheel"
    );
    let (poses, commands) = recorded(out.path());
    let (dist, turn) = travel(&poses, straight_s, turn_s);
    assert!(dist >= 0.3, "straight: {dist:.3} m");
    assert!(
        turn.abs() < 5f64.to_radians(),
        "straight: turned {:.1}°",
        turn.to_degrees()
    );
    let (dist, turn) = travel(&poses, turn_s + 1.0, turn_s + 2.0);
    // The first second still brakes from 0.3 m/s; the next turns in place.
    assert!(dist < 0.05, "turning in place: {dist:.3} m");
    let (_, whole_turn) = travel(&poses, turn_s, turn_s + 2.2);
    assert!(
        (35f64.to_radians()..65f64.to_radians()).contains(&whole_turn),
        "wheel left: turned {:.1}°",
        whole_turn.to_degrees()
    );
    assert!(turn > 0.0);
    // Hidden: moving at ≈ 0.06 m/s in the 0.5 s before; standing from at most 0.5 s after
    // until shown again, standing meaning < 5 mm/s between consecutive truth poses (10 Hz;
    // the truth has no noise, and 0.06 m/s is 12 times that). At this speed the 300 ms
    // staleness stop alone would also stand the robot within 500 ms (≈ 440 ms, measured
    // with the page's visibilitychange handler commented out), so the server's
    // `hidden_stops` below is what tells the hidden-tab stop from that fallback.
    let speed = |from_s: f64, to_s: f64| {
        let w: Vec<_> = poses
            .iter()
            .filter(|p| p.0 >= from_s && p.0 <= to_s)
            .collect();
        let (dist, _) = travel(&poses, from_s, to_s);
        dist / (w[w.len() - 1].0 - w[0].0)
    };
    let before = speed(hidden_s - 0.5, hidden_s);
    assert!(
        before > 0.04,
        "not moving before the tab was hidden: {before:.3} m/s"
    );
    let hidden: Vec<_> = poses
        .windows(2)
        .filter(|p| p[0].0 >= hidden_s && p[1].0 <= shown_s)
        .map(|p| {
            (
                p[1].0,
                (p[1].1 - p[0].1).hypot(p[1].2 - p[0].2) / (p[1].0 - p[0].0),
            )
        })
        .collect();
    assert!(
        hidden.len() >= 5,
        "{} truth poses while hidden",
        hidden.len()
    );
    let stopped_s = hidden
        .iter()
        .rev()
        .find(|&&(_, v)| v >= 0.005)
        .map_or(hidden_s, |&(t, _)| t);
    println!(
        "hidden tab: {before:.3} m/s before, standing {:.0} ms after it was hidden",
        (stopped_s - hidden_s) * 1e3
    );
    assert!(
        stopped_s - hidden_s <= 0.5 && stopped_s < shown_s - 0.2,
        "still moving {:.0} ms after the tab was hidden: {hidden:?}",
        (stopped_s - hidden_s) * 1e3
    );
    let driving = commands
        .iter()
        .any(|&(t, v)| t > close_s - 0.5 && t < close_s && v > 0.2);
    assert!(driving, "the page was not driving when it closed");
    let stopped = commands
        .iter()
        .find(|&&(t, v)| t >= close_s && v == 0.0)
        .map(|&(t, _)| t - close_s)
        .expect("a stop after the page closed");
    assert!(
        stopped <= 0.5,
        "stopped {stopped:.3} s after the page closed"
    );
    let (standing, _) = travel(&poses, close_s + 2.0, close_s + 5.0);
    assert!(
        standing < 0.02,
        "moved {standing:.3} m after the page closed"
    );
    let report = serde_json::to_value(s.teleop.unwrap()).unwrap();
    let w = &report["web"];
    assert!(w["wrong_tokens"].as_u64().unwrap() >= 2, "{report}");
    assert!(w["unauthorized"].as_u64().unwrap() >= 2, "{report}");
    assert_eq!(w["foreign_origin"], 1, "{report}");
    assert!(w["commands_ignored"].as_u64().unwrap() > 50, "{report}");
    assert!(w["close_stops"].as_u64().unwrap() >= 1, "{report}");
    assert!(w["hidden_stops"].as_u64().unwrap() >= 1, "{report}");
    assert!(w["frames_sent"].as_u64().unwrap() >= 3, "{report}");
    // The session is a demonstration: its recording exports (split at the stops) with a
    // row per perceived frame while the teacher drove (≈ 6 s at 15 frames a second).
    let e = omnipilot::demo::export::export(
        &out.path().join("run.mcap"),
        omnipilot::task::Task::Corridor,
        None,
        &out.path().join("demo.csv"),
    )
    .unwrap();
    assert!(
        e.demonstrations >= 1 && e.rows > 30,
        "{} demonstrations, {} rows",
        e.demonstrations,
        e.rows
    );
}
