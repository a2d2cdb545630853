//! The `omnipilot` command line: parse flags, resolve them into typed options, call the
//! library, print the error chain and return an exit code. All logic lives in the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use omnipilot::config::{Config, DEFAULT_CONFIG_TOML};

#[derive(Parser)]
#[command(name = "omnipilot", version, about = "Learn vision-based mobile-robot behaviors from demonstration and drive a Pioneer 3-DX with them.", long_about = None)]
struct Cli {
    /// Log filter (tracing env-filter syntax), e.g. `info`, `omnipilot=debug`. Also RUST_LOG.
    #[arg(long, global = true, default_value = "warn")]
    log: String,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Drive the robot with a behavior set: the real robot over serial, MobileSim/AMRISim over
    /// TCP, or (default) the built-in simulator over a pseudo-terminal, through the real
    /// ARCOS path. Writes OUT/trajectory.svg, OUT/summary.json and OUT/run.mcap (robot
    /// state, odometry, commands with their safety verdicts; open it in Foxglove).
    Run {
        /// The behavior-set config (TOML).
        #[arg(long, default_value = "models/wander.toml")]
        config: PathBuf,
        /// Output folder for the report.
        #[arg(long, default_value = "out/run")]
        out: PathBuf,
        /// Robot to drive, overriding robot.connection: `sim`, `serial:/dev/ttyUSB0[@9600]`,
        /// `tcp:HOST:PORT` (MobileSim/AMRISim: tcp:127.0.0.1:8101).
        #[arg(long)]
        robot: Option<String>,
        /// World file (TOML or ARIA .map) overriding sim.world; with a TCP/serial robot it is
        /// only drawn in the trajectory plot.
        #[arg(long)]
        world: Option<PathBuf>,
        /// Stop after this many seconds (default: run until Ctrl-C).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Print a complete, commented example config and exit.
        #[arg(long)]
        print_default_config: bool,
        /// No live status line.
        #[arg(long)]
        quiet: bool,
        /// Do not write OUT/run.mcap.
        #[arg(long)]
        no_record: bool,
        /// Camera, overriding camera.source: `none`; `sim` (the in-process simulator's view
        /// at its true pose); `sim:WORLD` (render WORLD, TOML or ARIA .map, at its start pose
        /// plus the SIP odometry: for MobileSim/AMRISim over tcp:); a V4L2 camera
        /// `v4l:DEVICE[,WxH][,yuyv|mjpeg][,FPSfps]`, e.g. `v4l:/dev/video0,640x480,mjpeg,30fps`
        /// (size defaults to the calibration's, format and rate to camera.format/camera.fps);
        /// `replay:FILE.mcap` (the /camera/image frames of a recording, at their recorded
        /// pace). Default (camera.source = "auto"): `sim` with the in-process simulator
        /// when a behavior reads visual features, else none. Each new frame is perceived
        /// before the control step; OUT/run.mcap then also holds /camera/image (JPEG,
        /// camera.record_image_hz), /perception/floor_mask (PNG), /perception/features and
        /// the calibration as attachments.
        #[arg(long)]
        camera: Option<String>,
        /// Teleoperate with a joystick instead of the behavior set, to record
        /// demonstrations: `joystick:DEVICE[,turn-only][,v=M_S][,w=DEG_S][,range=MIN:MAX][,dead=FRACTION]`,
        /// e.g. `joystick:/dev/input/event0`. The robot moves only while the trigger (or the
        /// gamepad's south button) is held; stick forward drives (up to v, default 0.3 m/s),
        /// sideways turns (up to w, default 30 °/s); turn-only cruises at v and the sonar
        /// stop of the safety layer slows it. Add --camera to record the features.
        ///
        /// Or `remote:ADDR:PORT[,timeout=MS]`, e.g. `remote:0.0.0.0:8200`: listen for a
        /// steering-wheel station (`omnipilot wheel` on another PC) and drive with the
        /// commands it sends; no command for timeout (default 300 ms) or a lost connection
        /// stops the robot until commands arrive again. `,view=PORT` also serves the
        /// teacher's view on that port: the camera image with the sonar echoes drawn, as
        /// MJPEG over HTTP for a browser (needs --camera and the recording).
        #[arg(long)]
        teleop: Option<String>,
    },
    /// The remote teleoperation station: a steering wheel and accelerator pedal (thesis
    /// §4.2.1) on this PC drive a robot running `omnipilot run --teleop remote:…`.
    ///
    /// Reads the wheel set's evdev device, maps a 60° steering angle to the maximum turn
    /// rate (the first 5° a dead zone; wheel left turns left) and the pedal's travel to v,
    /// and sends the command over TCP every 50 ms, reconnecting every second while the
    /// robot is unreachable (the robot stops itself when the commands stop). Prints the
    /// command and the link once a second. Defaults fit the common Logitech wheels under
    /// Linux; see `evtest DEVICE` for another set's codes and ranges. The view: open
    /// `http://ROBOT:PORT/` in a browser when the robot runs `--teleop remote:…,view=PORT`.
    Wheel {
        /// The wheel set's evdev device, e.g. /dev/input/by-id/usb-…-event-joystick.
        #[arg(long)]
        device: PathBuf,
        /// The robot's `--teleop remote:` address, HOST:PORT.
        #[arg(long)]
        connect: String,
        /// evdev ABS code of the wheel axis.
        #[arg(long, default_value_t = 0)]
        wheel_axis: u16,
        /// Raw wheel values at full left and full right, LEFT:RIGHT.
        #[arg(long, default_value = "0:16383")]
        wheel_range: String,
        /// Degrees of wheel rotation from full left to full right.
        #[arg(long, default_value_t = 900.0)]
        lock_deg: f64,
        /// evdev ABS code of the accelerator pedal.
        #[arg(long, default_value_t = 2)]
        pedal_axis: u16,
        /// Raw pedal values released and fully pressed, RELEASED:PRESSED.
        #[arg(long, default_value = "255:0")]
        pedal_range: String,
        /// Speed at full pedal, m/s.
        #[arg(long, default_value_t = 0.3)]
        v: f64,
        /// Turn rate at 60° of steering, °/s.
        #[arg(long, default_value_t = 30.0)]
        w: f64,
    },
    /// Render the committed bench recording (benches/data/frames.mcap): 10 simulated frames
    /// in each of three worlds at seeded random poses, with sonar and true floor masks.
    #[command(hide = true)]
    BenchData {
        /// Output MCAP file.
        #[arg(long, default_value = "benches/data/frames.mcap")]
        out: PathBuf,
        /// Camera rig (calibration) file.
        #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
        calib: PathBuf,
        /// Seed of the poses and the sensor noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Serve a simulated Pioneer over ARCOS/TCP, as MobileSim does on port 8101, so that
    /// ARIA-style clients (and `omnipilot run --robot tcp:...`) can drive it.
    Sim {
        /// World file (TOML or ARIA .map).
        #[arg(long, default_value = "worlds/office.toml")]
        world: PathBuf,
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:8101")]
        listen: String,
        /// Named start pose of the world (default: the first).
        #[arg(long)]
        start: Option<String>,
        /// Seed of the sonar noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Learn from demonstrations (`train ds`: a stable dynamical system from a CSV; `train
    /// ann`: a feedforward network from a CSV).
    Train {
        #[command(subcommand)]
        what: TrainCmd,
    },
    /// Integrate a learned dynamical system from a start state; CSV to stdout.
    ///
    /// RK4 steps of --dt seconds. The header is the model's state column names; then the
    /// start and one row per step (steps + 1 rows). A damaged model file (unparsable,
    /// unknown version, non-finite values, covariances not positive definite, an A_k with
    /// A_k + A_kᵀ not negative definite) is refused with its reason.
    Rollout {
        /// Model file written by `omnipilot train ds`.
        #[arg(long)]
        model: PathBuf,
        /// Start state, comma-separated in the model's state column order, e.g. `-0.5,1.2`.
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            required = true
        )]
        start: Vec<f64>,
        /// Integration step (seconds).
        #[arg(long, default_value_t = 0.05)]
        dt: f64,
        /// Number of steps.
        #[arg(long, default_value_t = 200)]
        steps: usize,
    },
    /// Turn a recorded run (run.mcap, e.g. of `run --teleop`) into a demonstration CSV.
    ///
    /// One row per perceived frame (/perception/features): the pose (/sim/truth if
    /// recorded, else /odom), the command the safety layer let through next (/command) and
    /// every feature, in the format of `omnipilot record`, so `train behavior` reads it.
    /// Frames under a stop command (trigger released) are left out; a stop of 1 s or more
    /// starts a new demonstration id. With --world the truth columns are filled.
    DemoExport {
        /// The recording.
        #[arg(long)]
        mcap: PathBuf,
        /// What was demonstrated: corridor | avoid | homing | wander.
        #[arg(long)]
        task: String,
        /// The world of a simulated run, for the truth columns.
        #[arg(long)]
        world: Option<PathBuf>,
        /// CSV to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// The quality of each demonstration of a data set (thesis §4.3.2).
    ///
    /// Per demonstration: duration from the first to the last non-zero command (s), the
    /// number of commands (changes of the commanded turn rate in whole °/s), the mean
    /// translational velocity (m/s), the mean and variance of the curvature κ = ω/v over
    /// the ticks moving faster than 0.05 m/s, and the smoothness SNR = mean(κ)/std(κ).
    DemoQuality {
        /// Demonstration CSVs of `omnipilot record` (comma-separated or repeated).
        #[arg(long, value_delimiter = ',', required = true)]
        csv: Vec<PathBuf>,
        /// Print JSON (an array of objects, one per demonstration) instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// The visual feature catalog (index, name, unit, definition) that models name their
    /// inputs from.
    Features {
        /// Print the catalog, one feature a line.
        #[arg(long)]
        list: bool,
    },
    /// Perceive one frame: segment the floor and compute the feature catalog, from a
    /// simulated view of a world at a pose, from a recorded 640×480 PNG or from a frame of
    /// an MCAP recording.
    ///
    /// Writes an overlay PNG (floor tinted green, the 16 visual-sonar sector ranges as yellow
    /// rays, homing-marker pixels magenta/cyan with a ring at each cluster). A single frame is
    /// segmented --passes times so the adaptive floor model settles on it. With --json,
    /// prints {"features": {name: value}, "marker_pixels": ..., "truth": ...}; the truth (for
    /// --world/--pose only) holds the nearest obstacle per front sector and over the front
    /// half plane from the world's geometry, the nearest obstacle in any direction, the
    /// markers in the robot frame and the IoU of the floor mask against the rendered truth.
    Perceive {
        /// World file (TOML or ARIA .map) to render; needs --pose.
        #[arg(long, requires = "pose", conflicts_with = "image")]
        world: Option<PathBuf>,
        /// Simulated robot pose in the world: x_m,y_m,heading_deg, e.g. `2.0,0.5,30`.
        #[arg(long, allow_hyphen_values = true, requires = "world")]
        pose: Option<String>,
        /// A recorded RGB frame (PNG) of the calibration's size instead of a simulated one.
        #[arg(long, required_unless_present_any = ["world", "recording"], conflicts_with = "recording")]
        image: Option<PathBuf>,
        /// An MCAP recording (e.g. run.mcap) whose image frame --frame is perceived.
        #[arg(long, conflicts_with = "world")]
        recording: Option<PathBuf>,
        /// With --recording: the frame index, from 0.
        #[arg(long, default_value_t = 0, requires = "recording")]
        frame: usize,
        /// Camera rig (calibration) file.
        #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
        calib: PathBuf,
        /// Overlay PNG to write.
        #[arg(long, default_value = "overlay.png")]
        out: PathBuf,
        /// Print the features (and the truth for a simulated pose) as a JSON object.
        #[arg(long)]
        json: bool,
        /// Segmentation passes over the frame (the segmenter adapts between passes).
        #[arg(long, default_value_t = 8)]
        passes: usize,
        /// With --image (no sonar): free floor assumed ahead of the robot, seeding the floor
        /// model (m).
        #[arg(long, default_value_t = 0.8)]
        free_ahead_m: f32,
    },
    /// Check behavior-set configs and report the first error in each.
    CheckConfig {
        /// Config files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Evaluate a behavior set in lockstep episodes from random starts, scored against the
    /// simulator's truth. Writes OUT/summary.json (episodes, success_rate, collisions,
    /// stuck_episodes, the final errors per task as mean and max, and every episode) and
    /// OUT/trajectories.svg.
    ///
    /// Success: corridor — |offset| < 0.10 m and |heading| < 5° reached without contact;
    /// avoid/wander — no contact and never < 0.05 m progress for > 20 s; homing/course —
    /// within 0.15 m and 5° of the goal at the end, no contact. Starts: corridor —
    /// offset within ±80 % of the free half width, heading ±60°; homing — 2–4 m in front of
    /// a marker pair, markers in line of sight; course — the world's start ± 0.2 m, ± 15°.
    Eval {
        /// The behavior set (TOML).
        #[arg(long)]
        config: PathBuf,
        /// World (TOML or ARIA .map); use worlds not used for recording or tuning.
        #[arg(long)]
        world: PathBuf,
        /// corridor | avoid | wander | homing | course
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Seconds per episode (default: corridor 60, avoid 120, homing 60, wander 300,
        /// course 180).
        #[arg(long)]
        duration: Option<f64>,
        /// Bypass the safety layer (behavior metrics only; never on a robot).
        #[arg(long)]
        no_safety: bool,
        /// Camera rig (calibration) file.
        #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
        calib: PathBuf,
        /// Worker threads (default: the available cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Also write each episode's ticks to OUT/trace_EEE.csv (the `record` CSV format:
        /// pose, command, truth, every feature), to see why an episode failed.
        #[arg(long)]
        trace: bool,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Record demonstrations of a scripted teacher in the simulator, with the simulated omni
    /// camera and the run-time perception, as a CSV data set.
    ///
    /// Teachers (they read the simulator's ground truth): corridor centering from misaligned
    /// starts; obstacle evasion alternating left/right preference with the stop behavior;
    /// homing to the nearest marker pair from 2–4 m in front of it; the sonar wander with
    /// random heading perturbations. One row per control tick: demo id, task, time, true
    /// pose, the command after the safety layer, the truth variables and every catalog
    /// feature by name. Deterministic by --seed.
    Record {
        /// corridor | avoid | homing | wander
        #[arg(long)]
        task: String,
        /// World file (TOML or ARIA .map).
        #[arg(long)]
        world: PathBuf,
        /// Number of episodes (demonstrations).
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Seed of the starts, lighting, noise and teacher choices.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Seconds per episode (default per task: corridor 30, avoid 90, homing 40, wander 120).
        #[arg(long)]
        duration: Option<f64>,
        /// Behavior set whose limits, safety and control rate apply.
        #[arg(long, default_value = "models/wander.toml")]
        config: PathBuf,
        /// Camera rig (calibration) file.
        #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
        calib: PathBuf,
        /// CSV to write.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum TrainCmd {
    /// Learn a globally stable dynamical system ẋ = f(x) from a CSV (EM + BIC, then SEDS).
    ///
    /// EM on (x, ẋ) with the number of Gaussians K chosen by BIC over 1..=K_MAX, then SEDS
    /// (every A_k + A_kᵀ negative definite, the attractor is the mean of the trajectories'
    /// last states). Writes a versioned JSON model naming its state and velocity columns,
    /// prints the chosen K, the BIC per K and the training MSE, and for a 2-D state writes
    /// an SVG beside the model (OUT with extension .svg): the BIC curve and stream lines of
    /// the learned field over the demonstrations.
    Ds {
        /// Demonstrations: CSV with a header line naming the columns.
        #[arg(long)]
        csv: PathBuf,
        /// State columns, comma-separated, e.g. `x,y`.
        #[arg(long, value_delimiter = ',', required = true)]
        state: Vec<String>,
        /// Velocity columns (time derivatives of the states, same order), e.g. `vx,vy`.
        #[arg(long, value_delimiter = ',', required = true)]
        velocity: Vec<String>,
        /// Column holding the trajectory id; without it, blank lines separate trajectories.
        #[arg(long)]
        group: Option<String>,
        /// Largest number of Gaussians tried by BIC.
        #[arg(long, default_value_t = 10)]
        k_max: usize,
        /// Seed of EM's k-means++ starts (training is deterministic for a seed).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Model file to write (JSON).
        #[arg(long)]
        out: PathBuf,
    },
    /// Learn one visual behavior from recorded demonstrations (`omnipilot record` CSVs).
    ///
    /// The behavior triplet x = (u, f1, f2) — u the rotational command ω (or curvature κ
    /// with --command kappa), f1, f2 the behavior's two catalog features (defaults:
    /// corridor alpha_rad, beta_rad, mirrored; avoid sin_theta_safe,
    /// cos_theta_min_over_dmin_per_m; homing alpha_g_scaled_rad, beta_g_scaled_rad while the
    /// markers are seen) — with ẋ by central differences, learned as a stable dynamical
    /// system with its attractor at the origin (EM + BIC, then SEDS), or with
    /// --representation ann as a network (f1, f2) → u. Writes OUT and, for
    /// avoid and homing, OUT_speed.json: the speed law v/v_max = clamp(a·s + b, 0, 1) fitted
    /// on the demonstrated speeds (s = dc_m, rho_g_m), and OUT with .svg: the learned
    /// command over the plane of the two inputs and reproductions of three demonstrations.
    Behavior {
        /// corridor | avoid | homing
        #[arg(long)]
        task: String,
        /// Demonstration CSVs (comma-separated or repeated).
        #[arg(long, value_delimiter = ',', required = true)]
        csv: Vec<PathBuf>,
        /// omega | kappa
        #[arg(long, default_value = "omega")]
        command: String,
        /// ds (stable dynamical system over (u, f1, f2), EM + BIC then SEDS) | ann
        /// (feedforward network (f1, f2) → u, Levenberg–Marquardt, hidden size 1..=9 by
        /// test NMSE).
        #[arg(long, default_value = "ds")]
        representation: String,
        /// Override the two input features (catalog names), e.g. `alpha_g_rad,beta_g_rad`.
        #[arg(long, value_delimiter = ',')]
        inputs: Option<Vec<String>>,
        /// Largest number of Gaussians tried by BIC.
        #[arg(long, default_value_t = 6)]
        k_max: usize,
        /// With --representation ann: fix the hidden size instead of choosing it over 1..=9.
        #[arg(long)]
        hidden: Option<usize>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Model file to write (JSON).
        #[arg(long)]
        out: PathBuf,
    },
    /// Learn a feedforward network (one tanh hidden layer, linear outputs) from a CSV.
    ///
    /// Levenberg–Marquardt as MATLAB's trainlm (μ from 1e-3, ×10 / ×0.1, early stop after
    /// 6 validation failures, best-validation weights kept) on standardised inputs and
    /// outputs. The trajectories are split 60/20/20 into train, validation and test; the
    /// hidden size is chosen over 1..=9 by test NMSE unless --hidden fixes it. Prints the
    /// NMSE per hidden size (progress lines on stderr) and writes a versioned JSON model
    /// naming its input and output columns.
    Ann {
        /// Samples: CSV with a header line naming the columns.
        #[arg(long)]
        csv: PathBuf,
        /// Input columns, comma-separated, e.g. `alpha,beta`.
        #[arg(long, value_delimiter = ',', required = true)]
        inputs: Vec<String>,
        /// Output columns, comma-separated, e.g. `omega`.
        #[arg(long, value_delimiter = ',', required = true)]
        outputs: Vec<String>,
        /// Column holding the trajectory id; without it, blank lines separate trajectories.
        #[arg(long)]
        group: Option<String>,
        /// Hidden neurons (1..=9 tried when absent).
        #[arg(long)]
        hidden: Option<usize>,
        /// Seed of the split and of the Nguyen–Widrow starts (deterministic for a seed).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Epoch cap per network.
        #[arg(long, default_value_t = 1000)]
        max_epochs: usize,
        /// Model file to write (JSON).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Epochs between two progress lines of `train ann`.
const ANN_PROGRESS_EPOCHS: usize = 50;

fn init_logging(filter: &str) {
    let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| filter.to_string());
    let env = tracing_subscriber::EnvFilter::try_new(&filter)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(env)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

fn real_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    init_logging(&cli.log);
    match cli.command {
        Cmd::Run {
            config,
            out,
            robot,
            world,
            duration_s,
            print_default_config,
            quiet,
            no_record,
            camera,
            teleop,
        } => {
            if print_default_config {
                print!("{DEFAULT_CONFIG_TOML}");
                return Ok(());
            }
            let config = Config::load(&config)?;
            if let Some(d) = duration_s {
                anyhow::ensure!(
                    d.is_finite() && d > 0.0,
                    "--duration-s {d}: must be a positive number of seconds"
                );
            }
            let opts = omnipilot::runtime::run::RunOptions {
                out_dir: out.clone(),
                duration_s,
                robot,
                world,
                status_line: !quiet,
                record: !no_record,
                camera,
                teleop,
            };
            let s = omnipilot::runtime::run::run(&config, &opts)?;
            println!(
                "{}: {:.1} s, {:.2} m driven, min clearance {:.3} m ({}), {} collisions, {} packets dropped, max command gap {:.0} ms",
                s.behavior, s.duration_s, s.distance_m, s.min_clearance_m, s.clearance_source, s.collisions, s.packets_dropped, s.max_command_gap_ms
            );
            let recording = s
                .recording
                .as_deref()
                .map(|r| format!(", {r} ({} messages)", s.recorded_messages))
                .unwrap_or_default();
            println!(
                "report: {}/trajectory.svg, {}/summary.json{recording}",
                out.display(),
                out.display()
            );
            Ok(())
        }
        Cmd::BenchData { out, calib, seed } => {
            let n = omnipilot::cli::bench_data::write_bench_recording(
                std::path::Path::new("."),
                &calib,
                &out,
                seed,
            )?;
            let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            println!("{}: {n} frames, {bytes} bytes", out.display());
            Ok(())
        }
        Cmd::Sim {
            world,
            listen,
            start,
            seed,
        } => omnipilot::sim::serve::serve_tcp(&world, &listen, start.as_deref(), seed),
        Cmd::Train {
            what:
                TrainCmd::Ds {
                    csv,
                    state,
                    velocity,
                    group,
                    k_max,
                    seed,
                    out,
                },
        } => {
            anyhow::ensure!(k_max >= 1, "--k-max {k_max}: must be at least 1");
            let r = omnipilot::train::train_ds_from_csv(
                &csv,
                &state,
                &velocity,
                group.as_deref(),
                k_max,
                seed,
                &out,
            )?;
            println!(
                "{} points in {} trajectories; attractor ({})",
                r.points,
                r.trajectories,
                r.attractor
                    .iter()
                    .map(|v| format!("{v:.4}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            println!("K  BIC");
            for p in &r.bic_curve {
                let mark = if p.components == r.components {
                    "  <- chosen"
                } else {
                    ""
                };
                println!("{:<2} {:.2}{mark}", p.components, p.bic);
            }
            println!("chosen K = {}", r.components);
            println!(
                "training MSE {:.6e} (NMSE {:.3e}; EM start {:.6e}), L-BFGS {} iterations ({}), {:.2} s",
                r.training_mse,
                r.training_nmse,
                r.initial_mse,
                r.lbfgs_iterations,
                r.lbfgs_status,
                r.total_seconds
            );
            println!("model: {}", out.display());
            if let Some(svg) = &r.plot {
                println!("plot: {svg}");
            }
            Ok(())
        }
        Cmd::Train {
            what:
                TrainCmd::Behavior {
                    task,
                    csv,
                    command,
                    representation,
                    inputs,
                    k_max,
                    hidden,
                    seed,
                    out,
                },
        } => {
            use omnipilot::learn::behavior::{
                BehaviorReport, BehaviorSpec, BehaviorTraining, CommandVariable, Representation,
            };
            use omnipilot::train::train_behavior_files;
            let representation: Representation =
                representation.parse().map_err(anyhow::Error::msg)?;
            let task: omnipilot::task::Task = task.parse().map_err(anyhow::Error::msg)?;
            let command = match command.as_str() {
                "omega" => CommandVariable::Omega,
                "kappa" => CommandVariable::Curvature,
                c => anyhow::bail!("--command {c:?}: one of omega, kappa"),
            };
            let mut spec = BehaviorSpec::default_for(task, command)?;
            if let Some(i) = inputs {
                anyhow::ensure!(
                    i.len() == 2,
                    "--inputs: give exactly two feature names, not {}",
                    i.len()
                );
                spec.inputs = i;
            }
            anyhow::ensure!(k_max >= 1, "--k-max {k_max}: must be at least 1");
            if let Some(h) = hidden {
                anyhow::ensure!(
                    representation == Representation::Ann,
                    "--hidden {h}: only with --representation ann"
                );
            }
            let training = BehaviorTraining {
                representation,
                k_max,
                hidden: hidden_sizes(hidden)?,
                seed,
            };
            let mut last_hidden = 0;
            let (report, law) = train_behavior_files(&csv, &spec, &training, &out, &mut |p| {
                if p.hidden != last_hidden {
                    last_hidden = p.hidden;
                    eprintln!("hidden {}: training", p.hidden);
                }
            })?;
            match report {
                BehaviorReport::Ds(r) => {
                    println!(
                        "{} behavior: {} points in {} stretches, state ({}, {}, {}), K = {} by BIC",
                        task,
                        r.points,
                        r.trajectories,
                        spec.command.state_name(),
                        spec.inputs[0],
                        spec.inputs[1],
                        r.components
                    );
                    println!(
                        "training MSE {:.4e} (NMSE {:.3}), L-BFGS {} iterations ({}), {:.1} s",
                        r.training_mse,
                        r.training_nmse,
                        r.lbfgs_iterations,
                        r.lbfgs_status,
                        r.total_seconds
                    );
                }
                BehaviorReport::Ann(r) => {
                    println!(
                        "{} behavior: network ({}, {}) -> {} on {} ticks in {} stretches",
                        task,
                        spec.inputs[0],
                        spec.inputs[1],
                        spec.command.state_name(),
                        r.points,
                        r.trajectories
                    );
                    for p in &r.curve {
                        println!(
                            "  hidden {}: train NMSE {:.4}, validation {:.4}, test {:.4}{}",
                            p.hidden,
                            p.training_nmse,
                            p.validation_nmse,
                            p.test_nmse,
                            if p.hidden == r.hidden {
                                "  <- chosen"
                            } else {
                                ""
                            }
                        );
                    }
                    println!(
                        "chosen hidden = {} (test NMSE {:.4}), {:.1} s",
                        r.hidden, r.test_nmse, r.seconds
                    );
                }
            }
            println!("model: {}", out.display());
            println!(
                "plot: {} (the learned command over the inputs, reproductions)",
                out.with_extension("svg").display()
            );
            if let Some(l) = law {
                println!(
                    "speed law: v/v_max = clamp({:.3}·{} + {:.3}, 0, 1) (v_max {:.2} m/s, {} points): {}",
                    l.slope,
                    l.input,
                    l.intercept,
                    l.v_max_m_s,
                    l.points,
                    omnipilot::train::speed_law_path(&out).display()
                );
            }
            Ok(())
        }
        Cmd::Train {
            what:
                TrainCmd::Ann {
                    csv,
                    inputs,
                    outputs,
                    group,
                    hidden,
                    seed,
                    max_epochs,
                    out,
                },
        } => {
            let range = hidden_sizes(hidden)?;
            anyhow::ensure!(
                max_epochs >= 1,
                "--max-epochs {max_epochs}: must be at least 1"
            );
            let config = omnipilot::learn::ann::LmConfig {
                seed,
                max_epochs,
                ..Default::default()
            };
            let job = omnipilot::train::AnnTrainJob {
                csv: &csv,
                inputs: &inputs,
                outputs: &outputs,
                group: group.as_deref(),
                hidden: range,
                out: &out,
            };
            let mut last_hidden = 0;
            let r = omnipilot::train::train_ann_from_csv(&job, &config, &mut |p| {
                if p.hidden != last_hidden {
                    last_hidden = p.hidden;
                    eprintln!("hidden {}: training", p.hidden);
                }
                if p.epoch % ANN_PROGRESS_EPOCHS == 0 {
                    eprintln!(
                        "hidden {}: epoch {}, training MSE {:.3e}, validation MSE {:.3e}, mu {:.1e}",
                        p.hidden, p.epoch, p.training_mse, p.validation_mse, p.mu
                    );
                }
            })?;
            println!(
                "{} rows in {} trajectories; train/validation/test rows {}/{}/{}",
                r.points, r.trajectories, r.split_rows[0], r.split_rows[1], r.split_rows[2]
            );
            println!(
                "{:<6}  {:>10}  {:>10}  {:>10}  {:>6}  stop",
                "hidden", "train_NMSE", "valid_NMSE", "test_NMSE", "epochs"
            );
            for p in &r.curve {
                let mark = if p.hidden == r.hidden {
                    "  <- chosen"
                } else {
                    ""
                };
                println!(
                    "{:<6}  {:>10.4e}  {:>10.4e}  {:>10.4e}  {:>6}  {:?}{mark}",
                    p.hidden, p.training_nmse, p.validation_nmse, p.test_nmse, p.epochs, p.stop
                );
            }
            println!(
                "chosen hidden = {} (test NMSE {:.4e}), {:.2} s",
                r.hidden, r.test_nmse, r.seconds
            );
            println!("model: {}", out.display());
            Ok(())
        }
        Cmd::Rollout {
            model,
            start,
            dt,
            steps,
        } => {
            anyhow::ensure!(
                dt.is_finite() && dt > 0.0,
                "--dt {dt}: must be a positive number of seconds"
            );
            let stdout = std::io::stdout();
            let mut out = std::io::BufWriter::new(stdout.lock());
            omnipilot::train::rollout(&model, &start, dt, steps, &mut out)?;
            std::io::Write::flush(&mut out)?;
            Ok(())
        }
        Cmd::DemoExport {
            mcap,
            task,
            world,
            out,
        } => {
            let task: omnipilot::task::Task = task.parse().map_err(anyhow::Error::msg)?;
            let world = world
                .map(|w| omnipilot::sim::world::World::load(&w))
                .transpose()?;
            let s = omnipilot::demo::export::export(&mcap, task, world.as_ref(), &out)?;
            println!("{}", serde_json::to_string_pretty(&s)?);
            Ok(())
        }
        Cmd::Wheel {
            device,
            connect,
            wheel_axis,
            wheel_range,
            lock_deg,
            pedal_axis,
            pedal_range,
            v,
            w,
        } => {
            let pair = |name: &str, text: &str| -> anyhow::Result<(i32, i32)> {
                omnipilot::teleop::joystick::parse_raw_pair(text)
                    .ok_or_else(|| anyhow::anyhow!("--{name} {text:?}: expected two integers A:B"))
            };
            let (pedal_released, pedal_pressed) = pair("pedal-range", &pedal_range)?;
            let spec = omnipilot::teleop::remote::WheelSpec {
                device,
                wheel_axis,
                wheel_range: pair("wheel-range", &wheel_range)?,
                lock_deg,
                pedal_axis,
                pedal_released,
                pedal_pressed,
                v_max_m_s: v,
                w_max_rad_s: w.to_radians(),
            };
            spec.validate().map_err(anyhow::Error::msg)?;
            let file = std::fs::File::open(&spec.device)
                .map_err(|e| anyhow::anyhow!("opening the wheel {}: {e}", spec.device.display()))?;
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
                signal_hook::flag::register(sig, stop.clone())?;
            }
            omnipilot::teleop::remote::run_station(&spec, file, &connect, &stop)
        }
        Cmd::DemoQuality { csv, json } => {
            use omnipilot::demo::quality::{demo_quality, format_table};
            let mut all = Vec::new();
            for path in &csv {
                let table = omnipilot::learn::behavior::DemoTable::read(path)?;
                let q = demo_quality(&table).map_err(|e| e.context(path.display().to_string()))?;
                all.extend(q);
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&all)?);
            } else {
                print!("{}", format_table(&all));
            }
            Ok(())
        }
        Cmd::Features { list } => {
            anyhow::ensure!(
                list,
                "nothing to do: `omnipilot features --list` prints the catalog"
            );
            print!("{}", omnipilot::perception::features::catalog_table());
            Ok(())
        }
        Cmd::Perceive {
            world,
            pose,
            image,
            recording,
            frame,
            calib,
            out,
            json,
            passes,
            free_ahead_m,
        } => {
            use omnipilot::cli::perceive::{self, PerceiveOptions, PerceiveSource};
            let source = match (world, pose, image) {
                (Some(world), Some(pose), None) => PerceiveSource::Sim {
                    world,
                    pose: perceive::parse_pose(&pose).map_err(anyhow::Error::msg)?,
                },
                (None, None, Some(image)) if recording.is_none() => PerceiveSource::Image(image),
                (None, None, None) if recording.is_some() => PerceiveSource::Recording {
                    path: recording.expect("checked"),
                    frame,
                },
                _ => anyhow::bail!(
                    "give one of --world W --pose POSE, --image F.png, --recording F.mcap [--frame N]"
                ),
            };
            anyhow::ensure!(
                free_ahead_m.is_finite() && free_ahead_m >= 0.0,
                "--free-ahead-m {free_ahead_m}: must be a non-negative number of metres"
            );
            let p = perceive::perceive(&PerceiveOptions {
                source,
                calib,
                out: Some(out.clone()),
                passes,
                free_ahead_m,
            })?;
            if json {
                println!("{}", serde_json::to_string_pretty(&p.to_json())?);
            } else {
                use omnipilot::perception::features::Feature;
                println!(
                    "dmin_front {:.3} m, dc {:.3} m, theta_safe {:.1} deg",
                    p.features.get(Feature::DminFront),
                    p.features.get(Feature::Dc),
                    p.features.get(Feature::ThetaSafe).to_degrees()
                );
                if let Some(t) = &p.truth {
                    println!(
                        "truth: dmin_front {:.3} m, nearest obstacle {:.3} m, segmentation IoU {:.3}",
                        t.dmin_front_m, t.nearest_obstacle_m, t.iou
                    );
                }
                println!("overlay: {}", out.display());
            }
            Ok(())
        }
        Cmd::Eval {
            config,
            world,
            task,
            episodes,
            seed,
            duration,
            no_safety,
            calib,
            threads,
            trace,
            out,
        } => {
            use omnipilot::eval::{eval, EvalOptions};
            let task: omnipilot::task::Task = task.parse().map_err(anyhow::Error::msg)?;
            let config = Config::load(&config)?;
            let threads = threads
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let s = eval(
                &EvalOptions {
                    config,
                    world,
                    rig: calib,
                    task,
                    episodes,
                    seed,
                    duration_s: duration,
                    safety: !no_safety,
                    out: out.clone(),
                    threads,
                    trace,
                },
                |i, n| eprint!("\repisode {i}/{n}"),
            )?;
            eprintln!();
            let mm = |name: &str, m: Option<omnipilot::eval::MeanMax>| {
                m.map(|m| format!(", {name} mean {:.3} max {:.3}", m.mean, m.max))
                    .unwrap_or_default()
            };
            println!(
                "{} in {}: {} episodes, success {:.1} %, {} collisions, {} stuck{}{}{}{}{}{}",
                s.task,
                s.world,
                s.episodes,
                100.0 * s.success_rate,
                s.collisions,
                s.stuck_episodes,
                mm("final_offset_m", s.final_offset_m),
                mm("final_heading_deg", s.final_heading_deg),
                mm("final_pos_err_m", s.final_pos_err_m),
                mm("final_goal_heading_err_deg", s.final_goal_heading_err_deg),
                mm("final_alpha_g_deg", s.final_alpha_g_deg),
                mm("final_beta_g_deg", s.final_beta_g_deg),
            );
            println!(
                "written: {}/summary.json, {}/trajectories.svg",
                out.display(),
                out.display()
            );
            Ok(())
        }
        Cmd::Record {
            task,
            world,
            episodes,
            seed,
            duration,
            config,
            calib,
            out,
        } => {
            use omnipilot::demo::record::{record, RecordOptions};
            let task: omnipilot::task::Task = task.parse().map_err(anyhow::Error::msg)?;
            let config = Config::load(&config)?;
            let summary = record(
                &RecordOptions {
                    task,
                    world,
                    rig: calib,
                    episodes,
                    seed,
                    duration_s: duration,
                    out_csv: out,
                    config,
                },
                |i, n| eprint!("\rrecording episode {}/{n}", i + 1),
            )?;
            eprintln!();
            println!("{}", serde_json::to_string_pretty(&summary)?);
            Ok(())
        }
        Cmd::CheckConfig { files } => {
            let mut bad = 0;
            for f in &files {
                match Config::load(f) {
                    Ok(c) => println!("{}: ok ({})", f.display(), c.name),
                    Err(e) => {
                        println!("{e}");
                        bad += 1;
                    }
                }
            }
            anyhow::ensure!(bad == 0, "{bad} of {} configs have errors", files.len());
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}

/// The hidden sizes a network training tries: `--hidden` alone, else the thesis' 1..=9.
fn hidden_sizes(hidden: Option<usize>) -> anyhow::Result<std::ops::RangeInclusive<usize>> {
    let max = omnipilot::learn::ann::MAX_HIDDEN;
    match hidden {
        Some(h) => {
            anyhow::ensure!((1..=max).contains(&h), "--hidden {h}: must be 1..={max}");
            Ok(h..=h)
        }
        None => Ok(1..=9),
    }
}
