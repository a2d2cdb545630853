//! The run recorder: an MCAP file that Foxglove opens as it is. The small messages are
//! JSON with a JSON Schema; the robot pose uses Foxglove's own `foxglove.PoseInFrame` and
//! `foxglove.FrameTransform` schemas (so the 3D and Map panels draw it), the rest are
//! omnipilot schemas any Plot or Raw Messages panel reads. What carries bytes (images, the
//! sonar points) is protobuf with Foxglove's schemas ([`foxglove_pb`]):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/odom` | `foxglove.PoseInFrame` | the odometry pose, frame `odom` |
//! | `/tf` | `foxglove.FrameTransform` | `odom` → `base_link` |
//! | `/robot/state` | `omnipilot.RobotState` | velocities, sonar ranges, stall, bumpers, battery |
//! | `/sonar` | `foxglove.PointCloud` (protobuf) | the sonar ring's echoes as points (x, y, z, range_m) in frame `odom`, each placed with the pose it was taken at; no echo, no point |
//! | `/command` | `omnipilot.SafeCommand` | the command the safety layer let through, its verdict |
//! | `/sim/truth` | `foxglove.PoseInFrame` | the simulator's true pose, frame `world` (sim only) |
//! | `/camera/image` | `foxglove.CompressedImage` (protobuf) | camera frames as JPEG, at the image record rate (default 5 Hz) |
//! | `/perception/floor_mask` | `foxglove.CompressedImage` (protobuf) | the binary floor image (PNG, grey 0/255), same frames |
//! | `/perception/features` | `omnipilot.Features` | the feature vector of every perceived frame, one key per catalog name (non-finite values as `null`) |
//!
//! The camera channels exist once [`Recorder::add_camera`] was called (a run with a camera);
//! it also attaches the calibration (`rig.toml` and `calib_results.txt`). Image messages
//! carry the JPEG or PNG bytes as they are (protobuf `bytes`), ≈ 30 bytes over the image;
//! as JSON they were base64 text, 4/3 of it (a 60 s `omnipilot run` of
//! `models/learned.toml`: 49.9 → 37.4 kB a camera message, 16.6 → 13.5 MB the file). The
//! sonar is a point cloud and not a `foxglove.LaserScan` because a scan has one origin and
//! evenly spaced angles, and the ring has neither (two transducers point at ±90° from
//! different mounts). A [`MessageTee`] (the live view) can be handed every message as it
//! is written. The behavior-set config is stored as an attachment and the robot identity
//! (and `epoch_ns`, the wall-clock time of run time 0, which replay uses as its origin) as
//! metadata.
//! Chunks are closed and written out every [`FLUSH_PERIOD_S`], so a run that is killed or
//! loses power leaves a file readable up to the last flush; a normal end writes the summary
//! and index. Between flushes the file on disk is always a complete MCAP file: the MCAP
//! writer builds each chunk in memory (`disable_seeking`) instead of writing a chunk header
//! with a placeholder length (2⁶⁴ − 1) and seeking back at the chunk's end, and
//! [`WholeRecords`] writes each flush in one call followed by a provisional DataEnd and
//! Footer (no summary), which the next flush overwrites. A `kill -9` therefore leaves a file
//! the official readers' default paths (Python `make_reader(f).iter_messages()`, which
//! needs a footer at the end and sorts all messages; Foxglove) read up to the last flush.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use serde::Serialize;
use serde_json::json;

use crate::act::Verdict;
use crate::geom::Pose2;
use crate::motion::Command;
use crate::perception::features::{catalog, FeatureVector};
use crate::robot::params::SONAR_COUNT;
use crate::robot::state::RobotState;

use super::foxglove_pb;

/// Longest time between two flushes of the recording (s).
pub const FLUSH_PERIOD_S: f64 = 1.0;

/// The topics, for readers and tests.
pub mod topics {
    pub const ODOM: &str = "/odom";
    pub const TF: &str = "/tf";
    pub const ROBOT_STATE: &str = "/robot/state";
    pub const SONAR: &str = "/sonar";
    pub const COMMAND: &str = "/command";
    pub const SIM_TRUTH: &str = "/sim/truth";
    pub const CAMERA_IMAGE: &str = "/camera/image";
    pub const FLOOR_MASK: &str = "/perception/floor_mask";
    pub const FEATURES: &str = "/perception/features";
    pub const SCENARIO: &str = "/perception/scenario";
    pub const CONTEXT: &str = "/decide/context";
    pub const DEMO_EPISODE: &str = "/demo/episode";
}

/// The camera channels and the encoder's reused buffer.
struct CameraChannels {
    image: u16,
    mask: u16,
    features: u16,
    scenario: u16,
    encoded: Vec<u8>,
}

/// What a channel of the recording is, as a [`MessageTee`] is told it (and as the Foxglove
/// WebSocket protocol advertises it).
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    /// `json` or `protobuf`.
    pub message_encoding: &'static str,
    pub schema_name: String,
    /// `jsonschema` or `protobuf`.
    pub schema_encoding: &'static str,
    /// The JSON Schema text, or a serialized `google.protobuf.FileDescriptorSet`.
    pub schema_data: Arc<[u8]>,
}

/// A second consumer of every message the recorder writes (the live view): told each
/// channel once, before its first message, then handed each message as it is written.
/// It runs on the recording thread, so it must never block: a consumer that cannot keep
/// up drops and counts.
pub trait MessageTee: Send {
    fn channel(&mut self, channel: &ChannelInfo);
    fn message(&mut self, channel_id: u16, log_time_ns: u64, data: &[u8]);
}

/// Where a recording's bytes go: a file, or any seekable writer (a test's failing disk).
pub trait RecordSink: Write + Seek + Send {}
impl<T: Write + Seek + Send> RecordSink for T {}

/// The recorder's sink. What the MCAP writer writes is held in memory until it flushes (a
/// chunk closed at [`Recorder::maybe_flush`], or the summary at the end) and then written in
/// one `write_all`, followed, until the writer's own footer comes, by [`PROVISIONAL_END`]:
/// a DataEnd and a Footer without summary, and the closing magic. The next flush writes over
/// that provisional end, so between flushes the file on disk is always a complete MCAP file
/// (no placeholder length, no missing footer). The writer only asks for its position
/// (`SeekFrom::Current(0)`); with `disable_seeking` it never seeks back itself.
struct WholeRecords {
    sink: Box<dyn RecordSink>,
    pending: Vec<u8>,
    /// Bytes of the writer's own output on disk (the provisional end lies beyond).
    written: u64,
}

/// DataEnd (opcode 0x0F, length 4, data CRC 0 = not computed), Footer (opcode 0x02, length
/// 20, summary start 0 = no summary, summary offsets 0, CRC 0) and the magic, as the MCAP
/// spec lays them out.
const PROVISIONAL_END: [u8; 13 + 29 + 8] = provisional_end();

const fn provisional_end() -> [u8; 50] {
    let mut out = [0u8; 50];
    out[0] = 0x0F;
    out[1] = 4;
    out[13] = 0x02;
    out[14] = 20;
    let mut i = 0;
    while i < 8 {
        out[42 + i] = MAGIC[i];
        i += 1;
    }
    out
}

const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];

/// Whether `bytes` end with a Footer record and the magic: the writer has finished.
fn ends_with_footer(bytes: &[u8]) -> bool {
    let n = bytes.len();
    n >= 37
        && bytes.ends_with(&MAGIC)
        && bytes[n - 37] == 0x02
        && bytes[n - 36..n - 28] == 20u64.to_le_bytes()
}

impl WholeRecords {
    fn new(sink: Box<dyn RecordSink>) -> Self {
        Self {
            sink,
            // One second of a run with the camera is about 0.6 MiB (5 Hz JPEG, masks).
            pending: Vec::with_capacity(1 << 20),
            written: 0,
        }
    }
}

impl Write for WholeRecords {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.pending.extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.pending.is_empty() {
            return self.sink.flush();
        }
        let own = self.pending.len() as u64;
        let finished = ends_with_footer(&self.pending);
        if !finished {
            self.pending.extend_from_slice(&PROVISIONAL_END);
        }
        self.sink.write_all(&self.pending)?;
        self.pending.clear();
        self.written += own;
        if !finished {
            self.sink.seek(SeekFrom::Start(self.written))?;
        }
        self.sink.flush()
    }
}

impl Seek for WholeRecords {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        match pos {
            SeekFrom::Current(0) => Ok(self.written + self.pending.len() as u64),
            other => Err(std::io::Error::new(
                std::io::ErrorKind::Unsupported,
                format!("the recording is written front to back; cannot seek to {other:?}"),
            )),
        }
    }
}

impl Drop for WholeRecords {
    /// A recorder dropped without `finish` (an error ended the run) still writes what it
    /// holds, as a `BufWriter` would.
    fn drop(&mut self) {
        let _ = self.flush();
    }
}

type McapWriter = mcap::Writer<WholeRecords>;

/// Writes one run's MCAP file.
pub struct Recorder {
    writer: McapWriter,
    /// Wall-clock time of run time 0 (ns since the Unix epoch).
    epoch_ns: u64,
    odom: u16,
    tf: u16,
    state: u16,
    command: u16,
    truth: u16,
    sonar: u16,
    sequence: u32,
    last_flush_s: f64,
    scratch: Vec<u8>,
    messages: u64,
    camera: Option<CameraChannels>,
    /// The `/demo/episode` channel, registered by the first demonstration marker.
    demo: Option<u16>,
    /// The `/decide/context` channel, registered by the first matched context.
    context: Option<u16>,
    /// Every channel so far, for a tee attached later.
    channels: Vec<ChannelInfo>,
    tee: Option<Box<dyn MessageTee>>,
}

#[derive(Serialize)]
struct Time {
    sec: u64,
    nsec: u32,
}

#[derive(Serialize)]
struct StateMessage {
    timestamp: Time,
    v_m_s: f64,
    w_rad_s: f64,
    /// Range of each transducer's newest echo (m); 5 m means no echo.
    sonar_range_m: [f64; SONAR_COUNT],
    stall_left: bool,
    stall_right: bool,
    bumpers_front: u8,
    bumpers_rear: u8,
    motors_enabled: bool,
    battery_v: f64,
}

#[derive(Serialize)]
struct CommandMessage {
    timestamp: Time,
    v_m_s: f64,
    w_rad_s: f64,
    verdict: &'static str,
}

impl Recorder {
    /// Creates `path`, registers the channels and stores `config_toml` (named
    /// `config_name`) as an attachment and `metadata` as the `run` metadata record.
    pub fn create(
        path: &Path,
        config_name: &str,
        config_toml: &str,
        metadata: &BTreeMap<String, String>,
    ) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        Self::with_sink(Box::new(file), config_name, config_toml, metadata)
            .with_context(|| format!("starting the MCAP file {}", path.display()))
    }

    /// [`Recorder::create`] into any sink.
    pub fn with_sink(
        sink: Box<dyn RecordSink>,
        config_name: &str,
        config_toml: &str,
        metadata: &BTreeMap<String, String>,
    ) -> anyhow::Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .disable_seeking(true)
            .profile("")
            .library(concat!("omnipilot ", env!("CARGO_PKG_VERSION")))
            .create(WholeRecords::new(sink))?;
        let epoch_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let pose_schema = schema(&mut writer, "foxglove.PoseInFrame", pose_in_frame_schema())?;
        let tf_schema = schema(
            &mut writer,
            "foxglove.FrameTransform",
            frame_transform_schema(),
        )?;
        let state_schema = schema(&mut writer, "omnipilot.RobotState", robot_state_schema())?;
        let command_schema = schema(&mut writer, "omnipilot.SafeCommand", command_schema())?;
        let cloud_schema = protobuf_schema(&mut writer, foxglove_pb::point_cloud_schema())?;
        let mut channels = Vec::new();
        let mut add = |schema: &SchemaDef, topic: &str| {
            add_channel(&mut writer, &mut channels, schema, topic)
        };
        let odom = add(&pose_schema, topics::ODOM)?;
        let tf = add(&tf_schema, topics::TF)?;
        let state = add(&state_schema, topics::ROBOT_STATE)?;
        let sonar = add(&cloud_schema, topics::SONAR)?;
        let command = add(&command_schema, topics::COMMAND)?;
        let truth = add(&pose_schema, topics::SIM_TRUTH)?;
        writer.attach(&mcap::Attachment {
            log_time: epoch_ns,
            create_time: epoch_ns,
            name: config_name.to_string(),
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Borrowed(config_toml.as_bytes()),
        })?;
        let mut metadata = metadata.clone();
        metadata.insert("epoch_ns".into(), epoch_ns.to_string());
        writer.write_metadata(&mcap::records::Metadata {
            name: "run".into(),
            metadata,
        })?;
        // The header, schemas, config and metadata reach the disk before the first message.
        writer.flush()?;
        Ok(Self {
            writer,
            epoch_ns,
            odom,
            tf,
            state,
            command,
            truth,
            sonar,
            sequence: 0,
            last_flush_s: 0.0,
            scratch: Vec::with_capacity(1024),
            messages: 0,
            camera: None,
            demo: None,
            context: None,
            channels,
            tee: None,
        })
    }

    /// Hands every message from now on to `tee` too, after telling it the channels so far.
    pub fn set_tee(&mut self, mut tee: Box<dyn MessageTee>) {
        for c in &self.channels {
            tee.channel(c);
        }
        self.tee = Some(tee);
    }

    /// The channels so far.
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// Adds a channel to the file and tells the tee.
    fn add_channel(&mut self, schema: &SchemaDef, topic: &str) -> anyhow::Result<u16> {
        let id = add_channel(&mut self.writer, &mut self.channels, schema, topic)?;
        if let (Some(tee), Some(c)) = (self.tee.as_mut(), self.channels.last()) {
            tee.channel(c);
        }
        Ok(id)
    }

    /// Registers the camera channels and stores `attachments` (name, media type, bytes: the
    /// calibration files) in the file. Call once, before the first camera message.
    pub fn add_camera(&mut self, attachments: &[(String, String, Vec<u8>)]) -> anyhow::Result<()> {
        anyhow::ensure!(self.camera.is_none(), "the camera channels exist already");
        let image_schema =
            protobuf_schema(&mut self.writer, foxglove_pb::compressed_image_schema())?;
        let features_schema = schema(&mut self.writer, "omnipilot.Features", features_schema())?;
        let image = self.add_channel(&image_schema, topics::CAMERA_IMAGE)?;
        let mask = self.add_channel(&image_schema, topics::FLOOR_MASK)?;
        let features = self.add_channel(&features_schema, topics::FEATURES)?;
        let scenario_schema = schema(&mut self.writer, "omnipilot.Scenario", scenario_schema())?;
        let scenario = self.add_channel(&scenario_schema, topics::SCENARIO)?;
        for (name, media_type, data) in attachments {
            self.writer.attach(&mcap::Attachment {
                log_time: self.epoch_ns,
                create_time: self.epoch_ns,
                name: name.clone(),
                media_type: media_type.clone(),
                data: std::borrow::Cow::Borrowed(data),
            })?;
        }
        self.camera = Some(CameraChannels {
            image,
            mask,
            features,
            scenario,
            encoded: Vec::with_capacity(256 * 1024),
        });
        Ok(())
    }

    /// Records one camera frame (RGB8) as a JPEG of `quality` (1..=100) on `/camera/image`.
    pub fn record_image(
        &mut self,
        rgb: &[u8],
        width_px: usize,
        height_px: usize,
        quality: u8,
        t_s: f64,
    ) -> anyhow::Result<()> {
        let cam = self.camera_mut()?;
        cam.encoded.clear();
        crate::codec::encode_jpeg_rgb(rgb, width_px, height_px, quality, &mut cam.encoded)
            .context("encoding a camera frame as JPEG")?;
        let channel = cam.image;
        self.write_compressed(channel, "jpeg", t_s)
    }

    /// Records a binary floor image (one byte a pixel, 0 or 255) as a grey PNG on
    /// `/perception/floor_mask`.
    pub fn record_floor_mask(
        &mut self,
        mask: &[u8],
        width_px: usize,
        height_px: usize,
        t_s: f64,
    ) -> anyhow::Result<()> {
        use crate::codec::{encode_png, PngEffort, PngPixels};
        let cam = self.camera_mut()?;
        cam.encoded.clear();
        encode_png(
            mask,
            width_px,
            height_px,
            PngPixels::Grey,
            PngEffort::Fast,
            &mut cam.encoded,
        )
        .context("encoding the floor mask as PNG")?;
        let channel = cam.mask;
        self.write_compressed(channel, "png", t_s)
    }

    /// Records one frame's feature vector by catalog name on `/perception/features`.
    pub fn record_features(&mut self, features: &FeatureVector, t_s: f64) -> anyhow::Result<()> {
        use std::io::Write;
        let channel = self.camera_mut()?.features;
        let (ns, timestamp) = self.time(t_s);
        self.scratch.clear();
        write!(
            self.scratch,
            "{{\"timestamp\":{{\"sec\":{},\"nsec\":{}}}",
            timestamp.sec, timestamp.nsec
        )?;
        for info in catalog() {
            write!(self.scratch, ",\"{}\":", info.name)?;
            serde_json::to_writer(&mut self.scratch, &features.as_slice()[info.index()])?;
        }
        self.scratch.push(b'}');
        self.write_scratch(channel, ns)
    }

    /// Records a frame's scenario on `/perception/scenario`: the label (after hysteresis),
    /// the frame's own most probable class and the class probabilities.
    pub fn record_scenario(
        &mut self,
        e: &crate::decide::scenario::ScenarioEstimate,
        t_s: f64,
    ) -> anyhow::Result<()> {
        use std::io::Write;
        let channel = self.camera_mut()?.scenario;
        let (ns, timestamp) = self.time(t_s);
        self.scratch.clear();
        write!(
            self.scratch,
            "{{\"timestamp\":{{\"sec\":{},\"nsec\":{}}},\"label\":\"{}\",\"frame_label\":\"{}\",\"p\":{{",
            timestamp.sec, timestamp.nsec, e.label, e.frame_label
        )?;
        for (i, s) in crate::scenario::Scenario::ALL.iter().enumerate() {
            if i > 0 {
                self.scratch.push(b',');
            }
            write!(self.scratch, "\"{s}\":")?;
            serde_json::to_writer(&mut self.scratch, &e.p[i])?;
        }
        self.scratch.extend_from_slice(b"}}");
        self.write_scratch(channel, ns)
    }

    fn camera_mut(&mut self) -> anyhow::Result<&mut CameraChannels> {
        self.camera
            .as_mut()
            .context("the recording has no camera channels (add_camera was not called)")
    }

    /// Writes the camera scratch's encoded image as a protobuf CompressedImage message.
    fn write_compressed(&mut self, channel: u16, format: &str, t_s: f64) -> anyhow::Result<()> {
        let (ns, _) = self.time(t_s);
        let cam = self.camera.as_ref().context("no camera channels")?;
        self.scratch.clear();
        foxglove_pb::compressed_image(&mut self.scratch, ns, "camera", format, &cam.encoded);
        self.write_scratch(channel, ns)
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    fn time(&self, t_s: f64) -> (u64, Time) {
        let ns = self.epoch_ns + (t_s.max(0.0) * 1e9) as u64;
        (
            ns,
            Time {
                sec: ns / 1_000_000_000,
                nsec: (ns % 1_000_000_000) as u32,
            },
        )
    }

    fn write(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
        message: &impl Serialize,
    ) -> anyhow::Result<()> {
        self.scratch.clear();
        serde_json::to_writer(&mut self.scratch, message)?;
        self.write_scratch(channel_id, log_time_ns)
    }

    /// Writes the JSON in `scratch` as one message.
    fn write_scratch(&mut self, channel_id: u16, log_time_ns: u64) -> anyhow::Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            &self.scratch,
        )?;
        self.messages += 1;
        if let Some(tee) = self.tee.as_mut() {
            tee.message(channel_id, log_time_ns, &self.scratch);
        }
        Ok(())
    }

    /// Records one robot state (time `t_s` on the run clock): `/odom`, `/tf` and
    /// `/robot/state`.
    pub fn record_state(&mut self, state: &RobotState, t_s: f64) -> anyhow::Result<()> {
        let (ns, timestamp) = self.time(t_s);
        let p = &state.odom_from_robot;
        self.write(self.odom, ns, &pose_in_frame(&timestamp, "odom", p))?;
        let (qz, qw) = yaw_quaternion(p.heading_rad);
        let tf = json!({
            "timestamp": timestamp,
            "parent_frame_id": "odom",
            "child_frame_id": "base_link",
            "translation": {"x": p.x_m, "y": p.y_m, "z": 0.0},
            "rotation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw},
        });
        self.write(self.tf, ns, &tf)?;
        let msg = StateMessage {
            timestamp,
            v_m_s: state.v_m_s,
            w_rad_s: state.w_rad_s,
            sonar_range_m: std::array::from_fn(|i| state.sonar[i].range_m),
            stall_left: state.stall_left,
            stall_right: state.stall_right,
            bumpers_front: state.bumpers_front,
            bumpers_rear: state.bumpers_rear,
            motors_enabled: state.motors_enabled,
            battery_v: state.battery_v,
        };
        self.write(self.state, ns, &msg)?;
        self.scratch.clear();
        let (points, n) = sonar_echo_points(state);
        foxglove_pb::point_cloud_xyz_range(
            &mut self.scratch,
            ns,
            "odom",
            points[..n].iter().copied(),
        );
        self.write_scratch(self.sonar, ns)
    }

    /// Records the command the safety layer let through and its verdict.
    pub fn record_command(
        &mut self,
        sent: Command,
        verdict: Verdict,
        t_s: f64,
    ) -> anyhow::Result<()> {
        let (ns, timestamp) = self.time(t_s);
        let msg = CommandMessage {
            timestamp,
            v_m_s: sent.v_m_s,
            w_rad_s: sent.w_rad_s,
            verdict: verdict.name(),
        };
        self.write(self.command, ns, &msg)
    }

    /// Records the context the driving behavior matched (`/decide/context`, JSON
    /// `{"timestamp", "context"}`; the channel is added with the first message, so only a
    /// set driving by context matching has it).
    pub fn record_context(
        &mut self,
        context: crate::learn::context::Context,
        t_s: f64,
    ) -> anyhow::Result<()> {
        let channel = match self.context {
            Some(c) => c,
            None => {
                let names: Vec<&str> = crate::learn::context::Context::ALL
                    .iter()
                    .map(|c| c.name())
                    .collect();
                let s = schema(
                    &mut self.writer,
                    "omnipilot.MatchedContext",
                    json!({"type": "object", "properties": {
                        "timestamp": time_schema(),
                        "context": {"type": "string", "enum": names},
                    }}),
                )?;
                let c = self.add_channel(&s, topics::CONTEXT)?;
                self.context = Some(c);
                c
            }
        };
        let (ns, timestamp) = self.time(t_s);
        self.write(
            channel,
            ns,
            &json!({"timestamp": timestamp, "context": context.name()}),
        )
    }

    /// Marks the start of demonstration `demo` at `t_s` (`/demo/episode`, JSON
    /// `{"timestamp", "demo"}`): `demo::export` numbers the rows after it with this id
    /// and times them from here.
    pub fn record_demo_start(&mut self, demo: usize, t_s: f64) -> anyhow::Result<()> {
        let channel = match self.demo {
            Some(c) => c,
            None => {
                let s = schema(
                    &mut self.writer,
                    "omnipilot.DemoEpisode",
                    json!({"type": "object", "properties": {
                        "timestamp": time_schema(),
                        "demo": {"type": "integer", "minimum": 0},
                    }}),
                )?;
                let c = self.add_channel(&s, topics::DEMO_EPISODE)?;
                self.demo = Some(c);
                c
            }
        };
        let (ns, timestamp) = self.time(t_s);
        self.write(channel, ns, &json!({"timestamp": timestamp, "demo": demo}))
    }

    /// Records the simulator's true pose (world frame).
    pub fn record_truth(&mut self, pose: &Pose2, t_s: f64) -> anyhow::Result<()> {
        let (ns, timestamp) = self.time(t_s);
        self.write(self.truth, ns, &pose_in_frame(&timestamp, "world", pose))
    }

    /// Adds a metadata record `name` (e.g. the robot's identity, known after the handshake).
    pub fn add_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> anyhow::Result<()> {
        self.writer.write_metadata(&mcap::records::Metadata {
            name: name.into(),
            metadata: metadata.clone(),
        })?;
        Ok(())
    }

    /// Closes the current chunk and writes it out when the last flush is older than
    /// [`FLUSH_PERIOD_S`] at run time `t_s`.
    pub fn maybe_flush(&mut self, t_s: f64) -> anyhow::Result<()> {
        if t_s - self.last_flush_s >= FLUSH_PERIOD_S {
            self.writer.flush()?;
            self.last_flush_s = t_s;
        }
        Ok(())
    }

    /// Writes the summary and index and closes the file.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        self.writer.finish()?;
        self.writer.into_inner().flush()?;
        Ok(self.messages)
    }
}

/// The calibration of a rig as recording attachments (name, media type, bytes): the
/// `rig.toml` itself and the OCamCalib `calib_results.txt` it names.
pub fn calibration_attachments(rig_path: &Path) -> anyhow::Result<Vec<(String, String, Vec<u8>)>> {
    let read = |p: &Path, kind| crate::files::read(p, kind).map_err(anyhow::Error::from);
    let name = |p: &Path| {
        p.file_name().map_or_else(
            || p.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    let rig_bytes = read(rig_path, crate::files::RIG)?;
    let rig: crate::omni::rig::RigFile = toml::from_str(std::str::from_utf8(&rig_bytes)?)
        .with_context(|| format!("parsing {}", rig_path.display()))?;
    let results = rig_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&rig.calib_results);
    Ok(vec![
        (name(rig_path), "application/toml".into(), rig_bytes),
        (
            name(&results),
            "text/plain".into(),
            read(&results, crate::files::CALIBRATION)?,
        ),
    ])
}

/// A schema in the file: its id and what a channel on it tells a [`MessageTee`].
#[derive(Clone)]
struct SchemaDef {
    id: u16,
    name: String,
    encoding: &'static str,
    message_encoding: &'static str,
    data: Arc<[u8]>,
}

/// A JSON Schema for `json` messages.
fn schema(
    writer: &mut McapWriter,
    name: &str,
    schema: serde_json::Value,
) -> anyhow::Result<SchemaDef> {
    let data: Arc<[u8]> = schema.to_string().into_bytes().into();
    Ok(SchemaDef {
        id: writer.add_schema(name, "jsonschema", &data)?,
        name: name.to_string(),
        encoding: "jsonschema",
        message_encoding: "json",
        data,
    })
}

/// A protobuf schema (`(name, FileDescriptorSet)`) for `protobuf` messages.
fn protobuf_schema(
    writer: &mut McapWriter,
    (name, descriptor_set): (&str, Vec<u8>),
) -> anyhow::Result<SchemaDef> {
    let data: Arc<[u8]> = descriptor_set.into();
    Ok(SchemaDef {
        id: writer.add_schema(name, "protobuf", &data)?,
        name: name.to_string(),
        encoding: "protobuf",
        message_encoding: "protobuf",
        data,
    })
}

/// Adds channel `topic` on `schema` to the file and to `channels`.
fn add_channel(
    writer: &mut McapWriter,
    channels: &mut Vec<ChannelInfo>,
    schema: &SchemaDef,
    topic: &str,
) -> anyhow::Result<u16> {
    let id = writer.add_channel(schema.id, topic, schema.message_encoding, &BTreeMap::new())?;
    channels.push(ChannelInfo {
        id,
        topic: topic.to_string(),
        message_encoding: schema.message_encoding,
        schema_name: schema.name.clone(),
        schema_encoding: schema.encoding,
        schema_data: schema.data.clone(),
    });
    Ok(id)
}

/// The echoes of `state`'s sonars as points (x, y, z, range) in the odometry frame: each at
/// its transducer's mount plus the range along the beam, placed with the pose the robot had
/// when that echo was taken (the 16 readings have different ages). Transducers without an
/// echo are left out; the first `n` points are filled.
pub fn sonar_echo_points(state: &RobotState) -> ([[f32; 4]; SONAR_COUNT], usize) {
    let mut points = [[0f32; 4]; SONAR_COUNT];
    let mut n = 0;
    for (i, r) in state.sonar.iter().enumerate() {
        if let Some(p) = state.sonar_point(i, state.stamp_s, f64::INFINITY) {
            let p = state.odom_from_robot.transform_point(p);
            points[n] = [p.x as f32, p.y as f32, 0.0, r.range_m as f32];
            n += 1;
        }
    }
    (points, n)
}

/// (z, w) of the quaternion of a rotation by `yaw_rad` about +z.
fn yaw_quaternion(yaw_rad: f64) -> (f64, f64) {
    let (s, c) = (0.5 * yaw_rad).sin_cos();
    (s, c)
}

fn pose_in_frame(timestamp: &Time, frame_id: &str, p: &Pose2) -> serde_json::Value {
    let (qz, qw) = yaw_quaternion(p.heading_rad);
    json!({
        "timestamp": timestamp,
        "frame_id": frame_id,
        "pose": {
            "position": {"x": p.x_m, "y": p.y_m, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw},
        },
    })
}

fn time_schema() -> serde_json::Value {
    json!({"type": "object", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    }})
}

fn vector3_schema() -> serde_json::Value {
    json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"},
    }})
}

fn quaternion_schema() -> serde_json::Value {
    json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"},
        "z": {"type": "number"}, "w": {"type": "number"},
    }})
}

fn pose_in_frame_schema() -> serde_json::Value {
    json!({
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {
                "position": vector3_schema(),
                "orientation": quaternion_schema(),
            }},
        },
    })
}

fn frame_transform_schema() -> serde_json::Value {
    json!({
        "title": "foxglove.FrameTransform",
        "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": vector3_schema(),
            "rotation": quaternion_schema(),
        },
    })
}

fn robot_state_schema() -> serde_json::Value {
    json!({
        "title": "omnipilot.RobotState",
        "description": "The robot state folded from ARCOS SIPs",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "v_m_s": {"type": "number", "description": "translational velocity (m/s)"},
            "w_rad_s": {"type": "number", "description": "rotational velocity (rad/s, CCW)"},
            "sonar_range_m": {"type": "array", "items": {"type": "number"}, "minItems": SONAR_COUNT, "maxItems": SONAR_COUNT,
                "description": "newest echo range of each transducer (m), 5 = no echo"},
            "stall_left": {"type": "boolean"},
            "stall_right": {"type": "boolean"},
            "bumpers_front": {"type": "integer", "description": "front bumper bits"},
            "bumpers_rear": {"type": "integer", "description": "rear bumper bits"},
            "motors_enabled": {"type": "boolean"},
            "battery_v": {"type": "number", "description": "battery voltage (V)"},
        },
    })
}

fn features_schema() -> serde_json::Value {
    let mut properties = serde_json::Map::new();
    properties.insert("timestamp".into(), time_schema());
    for f in catalog() {
        properties.insert(
            f.name.to_string(),
            json!({"type": ["number", "null"], "description": format!("{} ({})", f.definition, f.unit)}),
        );
    }
    json!({
        "title": "omnipilot.Features",
        "description": "The visual feature vector of one frame, by catalog name (`omnipilot features --list`)",
        "type": "object",
        "properties": properties,
    })
}

fn scenario_schema() -> serde_json::Value {
    json!({
        "title": "omnipilot.Scenario",
        "description": "The scenario classifier on one frame (thesis §5.1)",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "label": {"type": "string", "enum": ["corridor", "open", "cluttered"], "description": "label after hysteresis"},
            "frame_label": {"type": "string", "enum": ["corridor", "open", "cluttered"], "description": "this frame's most probable class"},
            "p": {"type": "object", "description": "class probabilities", "properties": {
                "corridor": {"type": "number"}, "open": {"type": "number"}, "cluttered": {"type": "number"}
            }},
        },
    })
}

fn command_schema() -> serde_json::Value {
    json!({
        "title": "omnipilot.SafeCommand",
        "description": "The motion command after the safety layer",
        "type": "object",
        "properties": {
            "timestamp": time_schema(),
            "v_m_s": {"type": "number"},
            "w_rad_s": {"type": "number"},
            "verdict": {"type": "string", "enum": Verdict::ALL.iter().map(|v| v.name()).collect::<Vec<_>>()},
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Pose2;

    fn state_at(t_s: f64) -> RobotState {
        let mut s = RobotState {
            stamp_s: t_s,
            odom_from_robot: Pose2::new(0.3 * t_s, 0.0, 0.1 * t_s),
            v_m_s: 0.3,
            w_rad_s: 0.1,
            battery_v: 12.5,
            ..RobotState::default()
        };
        for i in 0..SONAR_COUNT {
            s.record_sonar(i, 1.0 + i as f64 * 0.1, t_s);
        }
        s
    }

    fn messages(bytes: &[u8]) -> (Vec<mcap::Message<'static>>, Option<mcap::McapError>) {
        let mut out = Vec::new();
        for m in mcap::MessageStream::new(bytes).expect("header readable") {
            match m {
                Ok(m) => out.push(m),
                Err(e) => return (out, Some(e)),
            }
        }
        (out, None)
    }

    /// Fields (number → last length-delimited or fixed32 value) of a protobuf message, read
    /// by the wire format.
    fn pb_fields(mut b: &[u8]) -> BTreeMap<u32, Vec<u8>> {
        fn varint(b: &mut &[u8]) -> u64 {
            let mut v = 0;
            for shift in (0..64).step_by(7) {
                let byte = b[0];
                *b = &b[1..];
                v |= u64::from(byte & 0x7F) << shift;
                if byte & 0x80 == 0 {
                    break;
                }
            }
            v
        }
        let mut out = BTreeMap::new();
        while !b.is_empty() {
            let k = varint(&mut b);
            let n = match k & 7 {
                0 => {
                    out.insert((k >> 3) as u32, varint(&mut b).to_le_bytes().to_vec());
                    continue;
                }
                1 => 8,
                5 => 4,
                2 => varint(&mut b) as usize,
                w => panic!("wire type {w}"),
            };
            out.insert((k >> 3) as u32, b[..n].to_vec());
            b = &b[n..];
        }
        out
    }

    /// The (x, y, z, range) float32 points of a PointCloud laid out as the recorder lays
    /// them (stride 16, field 4 = stride, field 6 = data).
    fn point_cloud_points(msg: &[u8]) -> Vec<[f32; 4]> {
        let f = pb_fields(msg);
        assert_eq!(f[&4], 16u32.to_le_bytes());
        f[&6]
            .chunks_exact(16)
            .map(|p| {
                std::array::from_fn(|k| f32::from_le_bytes(p[4 * k..4 * k + 4].try_into().unwrap()))
            })
            .collect()
    }

    #[test]
    fn a_finished_recording_has_every_message_the_schemas_and_the_config() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let meta = BTreeMap::from([("robot".to_string(), "sim".to_string())]);
        let mut rec = Recorder::create(&path, "wander.toml", "name = \"w\"\n", &meta).unwrap();
        for k in 0..50 {
            let t = k as f64 * 0.1;
            rec.record_state(&state_at(t), t).unwrap();
            rec.record_command(
                Command {
                    v_m_s: 0.3,
                    w_rad_s: 0.1,
                },
                Verdict::SonarSlowed,
                t,
            )
            .unwrap();
            rec.maybe_flush(t).unwrap();
        }
        assert_eq!(rec.finish().unwrap(), 250);
        let bytes = std::fs::read(&path).unwrap();
        let (msgs, err) = messages(&bytes);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(msgs.len(), 250);
        let on = |topic: &str| msgs.iter().filter(|m| m.channel.topic == topic).count();
        assert_eq!(
            [
                on(topics::ODOM),
                on(topics::TF),
                on(topics::ROBOT_STATE),
                on(topics::SONAR),
                on(topics::COMMAND)
            ],
            [50; 5]
        );
        // Poses decode to what was recorded: heading from the quaternion, position as given.
        let last = msgs
            .iter()
            .rev()
            .find(|m| m.channel.topic == topics::ODOM)
            .unwrap();
        let schema = last.channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("foxglove.PoseInFrame", "jsonschema")
        );
        let v: serde_json::Value = serde_json::from_slice(&last.data).unwrap();
        let (z, w) = (
            v["pose"]["orientation"]["z"].as_f64().unwrap(),
            v["pose"]["orientation"]["w"].as_f64().unwrap(),
        );
        assert!((2.0 * z.atan2(w) - 0.49).abs() < 1e-12);
        assert!((v["pose"]["position"]["x"].as_f64().unwrap() - 0.3 * 4.9).abs() < 1e-12);
        assert_eq!(v["frame_id"], "odom");
        let t_ns = v["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000
            + v["timestamp"]["nsec"].as_u64().unwrap();
        assert_eq!(t_ns, last.log_time);
        let first = msgs
            .iter()
            .find(|m| m.channel.topic == topics::ODOM)
            .unwrap();
        assert!(((last.log_time - first.log_time) as f64 * 1e-9 - 4.9).abs() < 1e-6);
        let cmd = msgs
            .iter()
            .find(|m| m.channel.topic == topics::COMMAND)
            .unwrap();
        let c: serde_json::Value = serde_json::from_slice(&cmd.data).unwrap();
        assert_eq!(c["verdict"], "sonar_slowed");
        let st = msgs
            .iter()
            .find(|m| m.channel.topic == topics::ROBOT_STATE)
            .unwrap();
        let s: serde_json::Value = serde_json::from_slice(&st.data).unwrap();
        assert!((s["sonar_range_m"][15].as_f64().unwrap() - 2.5).abs() < 1e-12);
        // The sonar ring: a protobuf foxglove.PointCloud whose points are the echoes in the
        // odometry frame, computed here from the mounts by rotation and translation.
        let sonar = msgs
            .iter()
            .rev()
            .find(|m| m.channel.topic == topics::SONAR)
            .unwrap();
        let schema = sonar.channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("foxglove.PointCloud", "protobuf")
        );
        assert_eq!(sonar.channel.message_encoding, "protobuf");
        let points = point_cloud_points(&sonar.data);
        assert_eq!(points.len(), SONAR_COUNT);
        let (t, heading) = (4.9, 0.49f64);
        for (i, (m, p)) in crate::robot::params::SONAR_MOUNTS
            .iter()
            .zip(&points)
            .enumerate()
        {
            let r = 1.0 + i as f64 * 0.1;
            let (hx, hy) = (
                m.x_m + r * m.heading_rad().cos(),
                m.y_m + r * m.heading_rad().sin(),
            );
            let (c, s) = (heading.cos(), heading.sin());
            let want = [0.3 * t + c * hx - s * hy, s * hx + c * hy];
            assert!(
                (f64::from(p[0]) - want[0]).abs() < 1e-5,
                "sonar {i}: {p:?} vs {want:?}"
            );
            assert!(
                (f64::from(p[1]) - want[1]).abs() < 1e-5,
                "sonar {i}: {p:?} vs {want:?}"
            );
            assert!((f64::from(p[3]) - r).abs() < 1e-6);
        }
        // The config travels with the recording, and the metadata names the robot.
        let summary = mcap::read::Summary::read(&bytes).unwrap().expect("summary");
        assert_eq!(summary.attachment_indexes.len(), 1);
        let a = mcap::read::attachment(&bytes, &summary.attachment_indexes[0]).unwrap();
        assert_eq!(
            (a.name.as_str(), &a.data[..]),
            ("wander.toml", &b"name = \"w\"\n"[..])
        );
        let m = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(m.metadata["robot"], "sim");
    }

    /// PSNR (dB) of `a` against `b`.
    fn psnr_db(a: &[u8], b: &[u8]) -> f64 {
        let mse = a
            .iter()
            .zip(b)
            .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
            .sum::<f64>()
            / a.len() as f64;
        10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
    }

    #[test]
    fn camera_channels_hold_decodable_frames_masks_features_by_name_and_the_calibration() {
        use crate::camera::decode::{png_to_rgb, JpegToRgb};
        use crate::camera::{Frame, FrameSource};
        use crate::sim::camera::{fixed_pose, SimCamera};
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let rig_path = root.join("calib/sim_omni_640x480/rig.toml");
        let rig = crate::omni::OmniRig::load(&rig_path).unwrap();
        let world = crate::sim::world::World::load(root.join("worlds/office.toml")).unwrap();
        let pose = world.starts()[0].pose;
        let mut cam = SimCamera::new(&rig, &world, fixed_pose(pose), Default::default()).unwrap();
        let (w, h) = cam.size_px();
        let mut frame = Frame::new(w, h);
        cam.grab(&mut frame, 0.0).unwrap();

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut rec = Recorder::create(&path, "c.toml", "", &BTreeMap::new()).unwrap();
        rec.add_camera(&calibration_attachments(&rig_path).unwrap())
            .unwrap();
        rec.record_image(&frame.rgb, w, h, 85, 1.5).unwrap();
        rec.record_floor_mask(cam.truth_mask(), w, h, 1.5).unwrap();
        let mut features = FeatureVector::default();
        for (i, v) in features.0.iter_mut().enumerate() {
            *v = 0.25 + i as f64 * 0.5;
        }
        features.0[3] = f64::NAN;
        rec.record_features(&features, 1.5).unwrap();
        rec.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let (msgs, err) = messages(&bytes);
        assert!(err.is_none(), "{err:?}");
        let on = |topic: &str| msgs.iter().find(|m| m.channel.topic == topic).unwrap();
        // The frame: a protobuf foxglove.CompressedImage whose data is, bit for bit, the JPEG
        // of the frame at q85, which decodes to the rendered frame within JPEG loss
        // (PSNR > 30 dB).
        let img = on(topics::CAMERA_IMAGE);
        let schema = img.channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("foxglove.CompressedImage", "protobuf")
        );
        assert_eq!(
            schema.data.as_ref(),
            foxglove_pb::compressed_image_schema().1
        );
        let v = pb_fields(&img.data);
        assert_eq!(v[&3], b"jpeg");
        assert_eq!(v[&4], b"camera");
        let ts = pb_fields(&v[&1]);
        let t_ns = u64::from_le_bytes(ts[&1][..8].try_into().unwrap()) * 1_000_000_000
            + u64::from_le_bytes(ts[&2][..8].try_into().unwrap());
        assert_eq!(t_ns, img.log_time);
        let jpeg = v[&2].clone();
        let mut want_jpeg = Vec::new();
        crate::codec::encode_jpeg_rgb(&frame.rgb, w, h, 85, &mut want_jpeg).unwrap();
        assert!(jpeg == want_jpeg, "the JPEG bytes travel unchanged");
        let mut decoded = vec![0u8; w * h * 3];
        JpegToRgb::new()
            .decode_into(&jpeg, w, h, &mut decoded)
            .unwrap();
        let p = psnr_db(&decoded, &frame.rgb);
        assert!(p > 30.0, "PSNR {p:.1} dB");
        // The mask: a lossless PNG, equal to the truth mask.
        let m = pb_fields(&on(topics::FLOOR_MASK).data);
        assert_eq!(m[&3], b"png");
        let png = m[&2].clone();
        let (mut scratch, mut mask_rgb) = (Vec::new(), vec![0u8; w * h * 3]);
        png_to_rgb(&png, w, h, &mut scratch, &mut mask_rgb).unwrap();
        assert!(mask_rgb
            .chunks_exact(3)
            .zip(cam.truth_mask())
            .all(|(px, &t)| px == [t; 3]));
        // Features by catalog name; the NaN is recorded as null.
        let f: serde_json::Value = serde_json::from_slice(&on(topics::FEATURES).data).unwrap();
        for info in catalog() {
            let want = features.0[info.index()];
            if want.is_finite() {
                assert_eq!(f[info.name].as_f64(), Some(want), "{}", info.name);
            } else {
                assert!(f[info.name].is_null(), "{}", info.name);
            }
        }
        // The calibration files are attached, byte for byte.
        let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
        let attached: BTreeMap<String, Vec<u8>> = summary
            .attachment_indexes
            .iter()
            .map(|i| {
                let a = mcap::read::attachment(&bytes, i).unwrap();
                (a.name.clone(), a.data.into_owned())
            })
            .collect();
        assert_eq!(attached["rig.toml"], std::fs::read(&rig_path).unwrap());
        assert_eq!(
            attached["calib_results.txt"],
            std::fs::read(root.join("calib/sim_omni_640x480/calib_results.txt")).unwrap()
        );
        // And the run metadata carries the epoch replay uses as its origin.
        let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
        assert!(meta.metadata["epoch_ns"].parse::<u64>().is_ok());
    }

    #[test]
    fn a_killed_run_leaves_a_file_readable_up_to_the_last_flush() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut rec = Recorder::create(&path, "c.toml", "", &BTreeMap::new()).unwrap();
        rec.add_camera(&[("rig.toml".into(), "application/toml".into(), b"x".to_vec())])
            .unwrap();
        let (w, h) = (64, 48);
        let rgb = vec![90u8; w * h * 3];
        let mask = vec![255u8; w * h];
        let mut at_flush = 0;
        for k in 0..=35 {
            let t = k as f64 * 0.1;
            rec.record_state(&state_at(t), t).unwrap();
            rec.record_features(&FeatureVector::default(), t).unwrap();
            if k % 2 == 0 {
                rec.record_image(&rgb, w, h, 80, t).unwrap();
                rec.record_floor_mask(&mask, w, h, t).unwrap();
            }
            rec.maybe_flush(t).unwrap();
            if (t - 3.0).abs() < 1e-9 {
                at_flush = rec.messages();
            }
        }
        // What is on disk now is what a power cut would leave: no summary, no footer.
        let bytes = std::fs::read(&path).unwrap();
        let (msgs, _) = messages(&bytes);
        assert_eq!(
            msgs.len() as u64,
            at_flush,
            "everything up to the flush at 3.0 s, nothing torn"
        );
        // 31 states (4 messages each) and 31 feature vectors up to 3.0 s, 16 image pairs.
        assert_eq!(at_flush, 31 * 4 + 31 + 16 * 2);
        let images = msgs
            .iter()
            .filter(|m| m.channel.topic == topics::CAMERA_IMAGE)
            .count();
        assert_eq!(
            images, 16,
            "the camera channel is readable after the kill too"
        );
        assert!(
            mcap::read::Summary::read(&bytes).is_err()
                || mcap::read::Summary::read(&bytes).unwrap().is_none()
        );
        drop(rec);
    }
}
