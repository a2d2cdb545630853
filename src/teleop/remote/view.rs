//! The teacher's view (`--teleop remote:…,view=PORT`): the robot serves its camera image with
//! every sonar echo drawn in ([`draw_sonar`]: a ray from the transducer to the echo, red
//! within 0.5 m) as an MJPEG stream over HTTP, `http://ROBOT:PORT/`, which any browser at the
//! station shows ([`serve_view`]). The frames are the run's recorded image tap
//! (`camera.record_image_hz`, 5 Hz by default), so the view needs `--camera` and the
//! recording (on unless `--no-record`). The URL must carry the station's secret,
//! `http://ROBOT:PORT/?token=SECRET` (the token of the command port); any other request is
//! answered 401. The browser teaching station (`--teleop web`, [`crate::teleop::web`]) also
//! shows the bird's-eye view.
//!
//! The port is open to the station's network, so a client's request header is read into a
//! fixed buffer of [`MAX_REQUEST_HEADER_BYTES`] (8 KiB; a browser sends well under 2 KiB)
//! and must arrive within [`REQUEST_HEADER_DEADLINE`] (2 s) in all: a longer one is
//! answered 431, a slower one 408, anything but a GET 400, and the connection is closed.

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The longest request header (request line and fields) a view client may send.
pub const MAX_REQUEST_HEADER_BYTES: usize = 8 * 1024;
/// How long the whole request header may take to arrive.
pub const REQUEST_HEADER_DEADLINE: Duration = Duration::from_secs(2);
/// How long a refused client's further bytes are read and dropped after the answer, so
/// that closing with unread bytes (a TCP reset) does not destroy the answer in flight.
const DRAIN_AFTER_REFUSAL: Duration = Duration::from_millis(500);

/// What the teacher sees, shared by the run loop that fills it and the servers that show
/// it (the MJPEG view, the browser station): the latest omnidirectional frame with the
/// sonar drawn in and the latest bird's-eye view (JPEGs, each with a sequence number), and
/// the robot's latest sonar ranges, safety-limited command and verdict.
#[derive(Debug, Default)]
pub struct ViewFeed {
    latest: std::sync::Mutex<(u64, std::sync::Arc<Vec<u8>>)>,
    birds_eye: std::sync::Mutex<(u64, std::sync::Arc<Vec<u8>>)>,
    telemetry: std::sync::Mutex<Telemetry>,
}

/// The robot as the teacher's station shows it.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Telemetry {
    /// Seconds since the run started.
    pub t_s: f64,
    /// Each transducer's echo (m), `None` without one.
    pub sonar_m: Vec<Option<f64>>,
    /// The command the safety layer let through.
    pub safe: crate::motion::Command,
    /// The safety layer's verdict on it.
    pub verdict: &'static str,
}

fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl ViewFeed {
    /// A new omnidirectional frame.
    pub fn publish(&self, jpeg: Vec<u8>) {
        let mut l = lock(&self.latest);
        *l = (l.0 + 1, std::sync::Arc::new(jpeg));
    }

    /// The newest omnidirectional frame if it is newer than `seen`.
    pub fn newer_than(&self, seen: u64) -> Option<(u64, std::sync::Arc<Vec<u8>>)> {
        let l = lock(&self.latest);
        (l.0 > seen).then(|| (l.0, l.1.clone()))
    }

    /// A new bird's-eye view.
    pub fn publish_birds_eye(&self, jpeg: Vec<u8>) {
        let mut l = lock(&self.birds_eye);
        *l = (l.0 + 1, std::sync::Arc::new(jpeg));
    }

    /// The newest bird's-eye view if it is newer than `seen`.
    pub fn birds_eye_newer_than(&self, seen: u64) -> Option<(u64, std::sync::Arc<Vec<u8>>)> {
        let l = lock(&self.birds_eye);
        (l.0 > seen).then(|| (l.0, l.1.clone()))
    }

    pub fn set_telemetry(&self, t: Telemetry) {
        *lock(&self.telemetry) = t;
    }

    pub fn telemetry(&self) -> Telemetry {
        lock(&self.telemetry).clone()
    }
}

/// Draws each sonar echo into an omnidirectional frame: a ray on the floor from the
/// transducer along its axis to the echo (capped at `max_range_m`, not drawn without an
/// echo), red within 0.5 m, yellow beyond. `ranges_m[k]` is transducer k's echo or `None`.
pub fn draw_sonar(
    img: &mut crate::codec::RgbImage,
    rig: &crate::omni::OmniRig,
    ranges_m: &[Option<f64>],
    max_range_m: f64,
) {
    draw_sonar_rays(img, ranges_m, max_range_m, 0.01, |p| {
        rig.pixel_of_floor_point(p)
    });
}

/// Draws each sonar echo into a bird's-eye view made with `p` (robot at the centre,
/// forward up, its left on the left; [`crate::omni::Remap::birds_eye`]): a ray from the
/// transducer along its axis to the echo, red within 0.5 m, yellow beyond.
pub fn draw_sonar_birds_eye(
    img: &mut crate::codec::RgbImage,
    p: &crate::omni::BirdsEyeParams,
    ranges_m: &[Option<f64>],
) {
    let max_range_m = p.half_extent_m * std::f64::consts::SQRT_2;
    draw_sonar_rays(
        img,
        ranges_m,
        max_range_m,
        0.5 * p.resolution_m_per_px,
        |q| {
            (
                (p.half_extent_m - q.x) / p.resolution_m_per_px - 0.5,
                (p.half_extent_m - q.y) / p.resolution_m_per_px - 0.5,
            )
        },
    );
}

/// The rays of both views: from each transducer along its axis to its echo (at most
/// `max_range_m`), a dot every `step_m`, placed by `pixel_of` (robot-frame floor point →
/// (row, col), fractional); red within 0.5 m, yellow beyond.
fn draw_sonar_rays(
    img: &mut crate::codec::RgbImage,
    ranges_m: &[Option<f64>],
    max_range_m: f64,
    step_m: f64,
    pixel_of: impl Fn(crate::geom::Vec2) -> (f64, f64),
) {
    use crate::robot::params::SONAR_MOUNTS;
    for (m, r) in SONAR_MOUNTS.iter().zip(ranges_m) {
        let Some(r) = r.filter(|r| r.is_finite() && *r >= 0.0) else {
            continue;
        };
        let colour = if r < 0.5 {
            [255, 40, 40]
        } else {
            [255, 230, 0]
        };
        let (sin, cos) = m.heading_rad().sin_cos();
        let end_m = r.min(max_range_m);
        let steps = (end_m / step_m).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let d = end_m * k as f64 / steps as f64;
            let p = crate::geom::Vec2::new(m.x_m + d * cos, m.y_m + d * sin);
            let (row, col) = pixel_of(p);
            img.put_nearest(row, col, colour);
        }
    }
}

/// Serves the teacher's view on `listener` until `stop`: every HTTP client (one thread
/// each) gets the feed as `multipart/x-mixed-replace` JPEG parts, a new part whenever the
/// feed has a new frame.
pub fn serve_view(
    listener: TcpListener,
    feed: std::sync::Arc<ViewFeed>,
    token: String,
    stop: std::sync::Arc<AtomicBool>,
) {
    let token: std::sync::Arc<str> = token.into();
    if listener.set_nonblocking(true).is_err() {
        return;
    }
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                let (feed, stop, token) = (feed.clone(), stop.clone(), token.clone());
                let spawned = crate::threads::spawn_named("teleop-view", move || {
                    let _ = stream_view(stream, &feed, &token, &stop);
                });
                if let Err(e) = spawned {
                    tracing::warn!("teleop view client: {e}");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// What became of a client's request header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Request {
    /// A complete `GET` header.
    Get,
    /// Gone before the header was complete.
    Gone,
    /// Refused with this status line.
    Refused(&'static str),
}

/// Reads a request header of at most [`MAX_REQUEST_HEADER_BYTES`] within
/// [`REQUEST_HEADER_DEADLINE`], into a fixed buffer; a GET whose URL does not carry
/// `token=` with `token` is refused 401.
fn read_request(stream: &mut TcpStream, token: &str) -> std::io::Result<Request> {
    let mut buf = [0u8; MAX_REQUEST_HEADER_BYTES];
    let mut len = 0;
    let deadline = Instant::now() + REQUEST_HEADER_DEADLINE;
    let too_slow = Request::Refused("408 Request Timeout");
    loop {
        if len == buf.len() {
            return Ok(Request::Refused("431 Request Header Fields Too Large"));
        }
        let Some(left) = deadline
            .checked_duration_since(Instant::now())
            .filter(|d| !d.is_zero())
        else {
            return Ok(too_slow);
        };
        stream.set_read_timeout(Some(left))?;
        let n = match stream.read(&mut buf[len..]) {
            Ok(0) => return Ok(Request::Gone),
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(too_slow)
            }
            Err(e) => return Err(e),
        };
        // The header ends at the first empty line; look only where it can newly end.
        let from = len.saturating_sub(3);
        len += n;
        let head = &buf[..len];
        let ends = |pat: &[u8]| head[from..].windows(pat.len()).any(|w| w == pat);
        if ends(b"\r\n\r\n") || ends(b"\n\n") {
            return Ok(if head.starts_with(b"GET ") {
                let target = head[4..]
                    .split(|&b| b == b' ')
                    .next()
                    .and_then(|t| std::str::from_utf8(t).ok())
                    .unwrap_or("");
                let given = target
                    .split_once('?')
                    .and_then(|(_, q)| crate::secret::query_value(q, "token"));
                if given.is_some_and(|t| crate::secret::same_secret(t, token)) {
                    Request::Get
                } else {
                    Request::Refused("401 Unauthorized")
                }
            } else {
                Request::Refused("400 Bad Request")
            });
        }
    }
}

/// Answers a refused request and closes the connection: the answer, then the client's
/// further bytes read and dropped (bounded in time, into a fixed buffer) until it closes.
fn refuse(mut stream: TcpStream, status: &str) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.0 {status}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    )?;
    stream.shutdown(Shutdown::Write)?;
    let until = Instant::now() + DRAIN_AFTER_REFUSAL;
    let mut sink = [0u8; 4096];
    stream.set_read_timeout(Some(Duration::from_millis(50)))?;
    while Instant::now() < until {
        match stream.read(&mut sink) {
            Ok(0) => break,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => break,
        }
    }
    Ok(())
}

/// One view client: reads its request header, then streams parts until it goes away.
fn stream_view(
    mut stream: TcpStream,
    feed: &ViewFeed,
    token: &str,
    stop: &AtomicBool,
) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    match read_request(&mut stream, token)? {
        Request::Get => {}
        Request::Gone => return Ok(()),
        Request::Refused(status) => {
            tracing::debug!(status, "teleop view: request refused");
            return refuse(stream, status);
        }
    }
    let mut out = stream;
    out.write_all(
        b"HTTP/1.0 200 OK\r\nCache-Control: no-cache\r\n\
          Content-Type: multipart/x-mixed-replace; boundary=omnipilot\r\n\r\n",
    )?;
    let mut seen = 0;
    while !stop.load(Ordering::Relaxed) {
        match feed.newer_than(seen) {
            Some((seq, jpeg)) => {
                seen = seq;
                write!(
                    out,
                    "--omnipilot\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
                    jpeg.len()
                )?;
                out.write_all(&jpeg)?;
                out.write_all(b"\r\n")?;
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "0123456789abcdef0123";
    use std::io::{BufRead, BufReader, Read, Write};

    /// The view over loopback as a browser sees it: the HTTP response is a multipart
    /// stream whose parts are the published JPEGs, byte for byte, newest first after a
    /// client connects.
    #[test]
    fn the_view_streams_the_published_frames_as_mjpeg() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let feed = std::sync::Arc::new(ViewFeed::default());
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        feed.publish(b"first".to_vec());
        let server = {
            let (feed, stop) = (feed.clone(), stop.clone());
            std::thread::spawn(move || serve_view(listener, feed, TOKEN.into(), stop))
        };
        let mut client = TcpStream::connect(addr).unwrap();
        client
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        client
            .write_all(format!("GET /?token={TOKEN} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
            .unwrap();
        let mut reader = BufReader::new(client);
        let read_line = |reader: &mut BufReader<TcpStream>| {
            let mut l = String::new();
            reader.read_line(&mut l).unwrap();
            l
        };
        assert_eq!(read_line(&mut reader), "HTTP/1.0 200 OK\r\n");
        let mut content_type = String::new();
        loop {
            let l = read_line(&mut reader);
            if l == "\r\n" {
                break;
            }
            if l.to_ascii_lowercase().starts_with("content-type:") {
                content_type = l;
            }
        }
        assert!(content_type.contains("multipart/x-mixed-replace; boundary=omnipilot"));
        let part = |reader: &mut BufReader<TcpStream>| -> Vec<u8> {
            let mut l = String::new();
            let mut len = None;
            loop {
                l.clear();
                reader.read_line(&mut l).unwrap();
                if l == "\r\n" && len.is_some() {
                    break;
                }
                if let Some(v) = l.strip_prefix("Content-Length: ") {
                    len = Some(v.trim().parse::<usize>().unwrap());
                }
            }
            let mut body = vec![0u8; len.unwrap()];
            reader.read_exact(&mut body).unwrap();
            body
        };
        assert_eq!(part(&mut reader), b"first");
        feed.publish(b"second frame".to_vec());
        assert_eq!(part(&mut reader), b"second frame");
        stop.store(true, Ordering::Relaxed);
        server.join().unwrap();
    }

    /// The status line of the view's answer to `request` (sent by a writer thread that
    /// then stops sending, or keeps dribbling `dribble` every 300 ms), and whether the
    /// connection was closed after it; with how long the answer took.
    fn answer(request: Vec<u8>, dribble: bool) -> (String, bool, Duration) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let feed = std::sync::Arc::new(ViewFeed::default());
        feed.publish(b"frame".to_vec());
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let server = {
            let (feed, stop) = (feed.clone(), stop.clone());
            std::thread::spawn(move || serve_view(listener, feed, TOKEN.into(), stop))
        };
        let client = TcpStream::connect(addr).unwrap();
        client
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        let mut writer = client.try_clone().unwrap();
        let t0 = Instant::now();
        let sender = std::thread::spawn(move || {
            // Errors are expected once the server has closed.
            let _ = writer.write_all(&request);
            while dribble && t0.elapsed() < Duration::from_secs(4) {
                if writer.write_all(b"X-Slow: 1\r\n").is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(300));
            }
            let _ = writer.shutdown(std::net::Shutdown::Write);
        });
        let mut reader = BufReader::new(client);
        let mut status = String::new();
        let _ = reader.read_line(&mut status);
        let took = t0.elapsed();
        // A served client gets the stream until the server stops: nothing to read to its end.
        let closed = !status.contains(" 200 ") && {
            let mut rest = Vec::new();
            match reader.read_to_end(&mut rest) {
                Ok(_) => !String::from_utf8_lossy(&rest).contains("image/jpeg"),
                Err(e) => e.kind() == std::io::ErrorKind::ConnectionReset,
            }
        };
        sender.join().unwrap();
        stop.store(true, Ordering::Relaxed);
        server.join().unwrap();
        (status, closed, took)
    }

    /// The probe, scaled down: a megabyte without a newline is answered 431 after
    /// at most 8 KiB were read, a header dribbled in for longer than 2 s is answered 408,
    /// a request that is not a GET 400; each connection is closed without a frame.
    #[test]
    fn oversized_slow_or_foreign_requests_are_refused_and_closed() {
        let (status, closed, _) = answer(vec![b'A'; 1 << 20], false);
        assert_eq!(status, "HTTP/1.0 431 Request Header Fields Too Large\r\n");
        assert!(closed);
        let (status, closed, took) = answer(b"GET / HTTP/1.1\r\n".to_vec(), true);
        assert_eq!(status, "HTTP/1.0 408 Request Timeout\r\n");
        assert!(closed);
        assert!(
            took >= Duration::from_millis(1900) && took < Duration::from_millis(3500),
            "{took:?}"
        );
        let (status, closed, _) = answer(b"POST / HTTP/1.1\r\n\r\n".to_vec(), false);
        assert_eq!(status, "HTTP/1.0 400 Bad Request\r\n");
        assert!(closed);
        // Without the token, or with another, nothing but a 401.
        for target in [
            "/",
            "/?token=0123456789abcdef0124",
            "/?tok=0123456789abcdef0123",
        ] {
            let req = format!("GET {target} HTTP/1.1\r\n\r\n").into_bytes();
            let (status, closed, _) = answer(req, false);
            assert_eq!(status, "HTTP/1.0 401 Unauthorized\r\n", "{target}");
            assert!(closed);
        }
        // A browser's header, 7 KiB of cookies included, still gets the stream.
        let mut big = format!("GET /?token={TOKEN} HTTP/1.1\r\nCookie: ").into_bytes();
        big.extend(vec![b'c'; 7 * 1024]);
        big.extend(b"\r\n\r\n");
        let (status, _, _) = answer(big, false);
        assert_eq!(status, "HTTP/1.0 200 OK\r\n");
    }

    /// Sonar rays land where the calibration puts the floor points: on the shipped rig,
    /// transducer 3's echo at 1 m colours the pixel of the floor point 0.5 m along its axis
    /// yellow and a red ray marks an echo at 0.3 m; no echo draws nothing.
    #[test]
    fn sonar_rays_follow_the_calibration() {
        use crate::robot::params::SONAR_MOUNTS;
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calib/sim_omni_640x480");
        let rig = crate::omni::OmniRig::load(&dir.join("rig.toml")).unwrap();
        let blank = crate::codec::RgbImage::new(640, 480);
        let mut img = blank.clone();
        let mut ranges = [None; 16];
        draw_sonar(&mut img, &rig, &ranges, 3.0);
        assert_eq!(img, blank, "no echo, no ray");
        ranges[3] = Some(1.0);
        ranges[12] = Some(0.3);
        draw_sonar(&mut img, &rig, &ranges, 3.0);
        let at = |k: usize, d: f64| {
            let m = SONAR_MOUNTS[k];
            let (s, c) = m.heading_rad().sin_cos();
            let (row, col) =
                rig.pixel_of_floor_point(crate::geom::Vec2::new(m.x_m + d * c, m.y_m + d * s));
            img.get(row.round() as usize, col.round() as usize).unwrap()
        };
        assert_eq!(at(3, 0.5), [255, 230, 0]);
        assert_eq!(at(12, 0.2), [255, 40, 40]);
        assert_eq!(at(3, 1.5), [0, 0, 0], "nothing beyond the echo");
    }
}
