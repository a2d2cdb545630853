//! The command line's flags: every subcommand and option of `omnipilot`, with the help
//! texts users read (`omnipilot CMD --help`), as clap definitions. Values with a fixed set of
//! spellings are parsed into the library's enums here ([`Task`], [`Representation`],
//! [`CommandVariable`]), each `--task` restricted to the tasks its command can do, so a
//! wrong value is refused before anything runs, with the allowed values named. Checks that
//! need several flags or the library (a positive duration, two input names) happen when
//! [`super`] turns these into the library's options.

use std::path::PathBuf;

use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::learn::behavior::{CommandVariable, Representation};
use crate::task::Task;

/// The tasks a demonstration can show (`record`, `demo-export`): every one but the course,
/// which is coordinated from the three behaviors and has no teacher of its own.
pub const DEMONSTRATED: [Task; 6] = [
    Task::Corridor,
    Task::Avoid,
    Task::Homing,
    Task::Wander,
    Task::Scenario,
    Task::Escape,
];

/// A `--task` parser accepting only `allowed`: the help lists them (with each task's
/// description) and a refusal names them.
pub fn task_in(allowed: &'static [Task]) -> impl TypedValueParser<Value = Task> {
    PossibleValuesParser::new(allowed.iter().filter_map(|t| t.to_possible_value()))
        .try_map(|name| <Task as ValueEnum>::from_str(&name, false))
}

#[derive(Parser)]
#[command(name = "omnipilot", version, about = "Learn vision-based mobile-robot behaviors from demonstration and drive a Pioneer 3-DX with them.", long_about = None)]
pub struct Cli {
    /// Log filter: a level, or a level and per-target levels, e.g. `info`, `warn,omnipilot=debug`.
    /// RUST_LOG, when set, wins.
    #[arg(long, global = true, default_value = "warn")]
    pub log: String,
    /// No progress on stderr (`record`, `train`, `eval`: a bar on a terminal, else a plain
    /// line at every 10 % of the work or 10 s) and no live status line (`run`). Errors and
    /// warnings still print; the results are the same.
    #[arg(long, global = true)]
    pub quiet: bool,
    /// Progress as plain lines even on a terminal, e.g. for parallel jobs sharing one
    /// (`make -j2 models`), whose bars would overwrite each other.
    #[arg(long, global = true)]
    pub plain_progress: bool,
    #[command(subcommand)]
    pub command: Cmd,
}

#[derive(Subcommand)]
pub enum Cmd {
    /// Drive the robot with a behavior set: the real robot over serial, MobileSim/AMRISim over
    /// TCP, or (default) the built-in simulator over a pseudo-terminal, through the real
    /// ARCOS path. Writes OUT/trajectory.svg, OUT/summary.json and OUT/run.mcap (robot
    /// state, odometry, commands with their safety verdicts; open it in Foxglove).
    Run(RunArgs),
    /// The remote teleoperation station: a steering wheel and accelerator pedal (thesis
    /// §4.2.1) on this PC drive a robot running `omnipilot run --teleop remote:…`.
    ///
    /// Reads the wheel set's evdev device, maps a 60° steering angle to the maximum turn
    /// rate (the first 5° a dead zone; wheel left turns left) and the pedal's travel to v,
    /// and sends the command over TCP every 50 ms, reconnecting every second while the
    /// robot is unreachable (the robot stops itself when the commands stop). Prints the
    /// command and the link once a second. The axes' ranges are read from the device
    /// (EVIOCGABS); the axis codes and the lock default to the common Logitech wheels under
    /// Linux; see `evtest DEVICE` for another set's codes. The view: open
    /// `http://ROBOT:PORT/?token=SECRET` in a browser when the robot runs `--teleop
    /// remote:…,view=PORT`; or use the browser station, `run --teleop web`.
    Wheel(WheelArgs),
    /// Render the committed bench recording (benches/data/frames.mcap): 10 simulated frames
    /// in each of three worlds at seeded random poses, with sonar and true floor masks.
    #[command(hide = true)]
    BenchData(BenchDataArgs),
    /// Serve a simulated Pioneer over ARCOS/TCP, as MobileSim does on port 8101, so that
    /// ARIA-style clients (and `omnipilot run --robot tcp:...`) can drive it.
    Sim(SimArgs),
    /// Learn from demonstrations (`train ds`: a stable dynamical system from a CSV; `train
    /// ann`: a feedforward network from a CSV; `train context`: the context matcher of §5.2).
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
    Rollout(RolloutArgs),
    /// Turn a recorded run (run.mcap, e.g. of `run --teleop`) into a demonstration CSV.
    ///
    /// One row per perceived frame (/perception/features): the pose (/sim/truth if
    /// recorded, else /odom), the command the safety layer let through next (/command) and
    /// every feature, in the format of `omnipilot record`, so `train behavior` reads it.
    /// Frames under a stop command (trigger released) are left out; a stop of 1 s or more
    /// starts a new demonstration id. With --world the truth columns are filled.
    DemoExport(DemoExportArgs),
    /// The quality of each demonstration of a data set (thesis §4.3.2).
    ///
    /// Per demonstration: duration from the first to the last non-zero command (s), the
    /// number of commands (changes of the commanded turn rate in whole °/s), the mean
    /// translational velocity (m/s), the mean and variance of the curvature κ = ω/v over
    /// the ticks moving faster than 0.05 m/s, and the smoothness SNR = mean(κ)/std(κ).
    DemoQuality(DemoQualityArgs),
    /// The visual feature catalog (index, name, unit, definition) that models name their
    /// inputs from.
    Features(FeaturesArgs),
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
    Perceive(PerceiveArgs),
    /// Check behavior-set configs and report the first error in each: the file, and every
    /// check `run` makes before it contacts the robot (the models load, the world loads,
    /// the robot endpoint parses, the camera's calibration loads and its device or file is
    /// there).
    CheckConfig(CheckConfigArgs),
    /// Check this PC for a run, and say how to fix each thing that fails: the serial port
    /// (exists, read-write for you), the robot (ARCOS handshake and a SIP; the motors stay
    /// disabled), the camera (opens, offers a format omnipilot decodes at the
    /// calibration's size, delivers a frame), the calibration (loads, matches the camera's
    /// resolution), every model of the behavior set, the output folder (writable, room).
    ///
    /// Exits with 0 only when no check failed. `--robot sim` checks against the in-process
    /// simulator (its pseudo-terminal and handshake).
    Doctor(DoctorArgs),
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
    Eval(EvalArgs),
    /// Score the door detector (`train doors`) on rendered panoramas of worlds with doors.
    ///
    /// Renders --poses seeded random poses in each world (free, enclosed, any heading,
    /// random illumination and sensor noise), runs the sliding-window detector (cumulative
    /// probability > the model's threshold, 0.7) and matches its detections to the
    /// world's doors within 8° of azimuth: precision and recall per world and in total,
    /// printed as JSON and written to --out. A door counts when its opening's centre is
    /// 1–4 m away in line of sight and seen at most 60° off its axis; a detection at a
    /// seen door outside that rule counts neither way (README "Doors").
    EvalDoors(EvalDoorsArgs),
    /// Record demonstrations of a scripted teacher in the simulator, with the simulated omni
    /// camera and the run-time perception, as a CSV data set.
    ///
    /// Teachers (they read the simulator's ground truth): corridor centering from misaligned
    /// starts; obstacle evasion alternating left/right preference with the stop behavior;
    /// homing to the nearest marker pair from 2–4 m in front of it; the sonar wander with
    /// random heading perturbations. One row per control tick: demo id, task, time, true
    /// pose, the command after the safety layer, the truth variables and every catalog
    /// feature by name. Deterministic by --seed.
    Record(RecordArgs),
}

#[derive(Subcommand)]
pub enum TrainCmd {
    /// Learn a globally stable dynamical system ẋ = f(x) from a CSV (EM + BIC, then SEDS).
    ///
    /// EM on (x, ẋ) with the number of Gaussians K chosen by BIC over 1..=K_MAX, then SEDS
    /// (every A_k + A_kᵀ negative definite, the attractor is the mean of the trajectories'
    /// last states). Writes a versioned JSON model naming its state and velocity columns,
    /// prints the chosen K, the BIC per K and the training MSE, and for a 2-D state writes
    /// an SVG beside the model (OUT with extension .svg): the BIC curve and stream lines of
    /// the learned field over the demonstrations.
    Ds(DsArgs),
    /// Learn one visual behavior from recorded demonstrations (`omnipilot record` CSVs).
    ///
    /// The behavior triplet x = (u, f1, f2) — u the rotational command ω (or curvature κ
    /// with --command kappa), f1, f2 the behavior's two catalog features (defaults:
    /// corridor alpha_rad, beta_rad, mirrored; avoid sin_theta_safe,
    /// cos_theta_min_over_dmin_per_m; homing alpha_g_scaled_rad, beta_g_scaled_rad while the
    /// markers are seen) — with ẋ by central differences, learned as a stable dynamical
    /// system with its attractor at the origin (EM + BIC, then SEDS), with
    /// --representation ann as a network (f1, f2) → u, or with --representation rnn as an
    /// Elman recurrent network reading the last L ticks of (f1, f2) (thesis §6.3; L chosen
    /// over --sequence-lengths by 5-fold cross-validation with whole episodes held out,
    /// printed as a table and kept in the model file, then the hidden size at that L by
    /// test NMSE; at run time the behavior keeps the last L ticks in a ring). Writes OUT and, for
    /// avoid and homing, OUT_speed.json: the speed law v/v_max = clamp(a·s + b, 0, 1) fitted
    /// on the demonstrated speeds (s = dc_m, rho_g_m), and OUT with .svg: the learned
    /// command over the plane of the two inputs and reproductions of three demonstrations.
    Behavior(BehaviorArgs),
    /// Learn a feedforward network (one tanh hidden layer, linear outputs) from a CSV.
    ///
    /// Levenberg–Marquardt as MATLAB's trainlm (μ from 1e-3, ×10 / ×0.1, early stop after
    /// 6 validation failures, best-validation weights kept) on standardised inputs and
    /// outputs. The trajectories are split 60/20/20 into train, validation and test; the
    /// hidden size is chosen over 1..=9 by test NMSE unless --hidden fixes it. Prints the
    /// NMSE per hidden size (progress lines on stderr) and writes a versioned JSON model
    /// naming its input and output columns.
    Ann(AnnArgs),
    /// Learn a scenario classifier (corridor / open / cluttered, thesis §5.1) from a
    /// scenario recording (`omnipilot record --task scenario`).
    ///
    /// Rows are the CSV's labelled ticks (every --stride-th), trajectories its `demo`
    /// column. Inputs are the visual features or the principal components of the 20×20
    /// floor masks (X.masks.csv beside the CSV; the PCA written as OUT_pca.json); --select
    /// picks them by mRMR or by forward chaining over the mRMR top 20 with k-fold CV by
    /// trajectory. Prints and stores the k-fold CV error by trajectory, the confusion
    /// matrix, precision and recall; writes OUT (the model), OUT_confusion.svg,
    /// OUT_selection.svg, OUT_oob.svg and OUT_importance.svg (forest),
    /// OUT_pca_scatter.svg; --classifier som writes the map's class counts and
    /// OUT_som_N.png (each neuron's weights as an image).
    Scenario(ScenarioArgs),
    /// Learn a scenario model (thesis §5.3): a network predicting the curvature κ in one
    /// scenario, from features chosen by forward chaining.
    ///
    /// Reads demonstration CSVs (`omnipilot record`, any task) and keeps the ticks whose
    /// `scenario` column names --scenario (record with --label for a world of one
    /// scenario) and, for κ, whose v ≥ 0.05 m/s; each tick's features are paired with the κ = ω/v
    /// demonstrated 0.6 s later (ω with --command omega). The candidates are the catalog
    /// features (but the homing ones) finite on ≥ 99 %
    /// of those ticks; mRMR keeps the first --candidates; forward chaining adds the one
    /// whose network has the lowest 5-fold CV test NMSE by trajectory (hidden 2 or 5),
    /// up to --max-inputs, and keeps the shortest prefix within 0.01 of the lowest. The
    /// final network on the kept features chooses its hidden size over 1..=9 by test NMSE
    /// (60/20/20 by trajectory). Writes OUT (a network file with output kappa_per_m or
    /// omega_rad_s, for a `kind = "scenario"` behavior), OUT with .report.json (the report) and OUT with
    /// .svg (the CV NMSE over the chain).
    ScenarioModel(ScenarioModelArgs),
    /// The monolithic behavior fusion (thesis §7.2): one model — instance-based or a
    /// network — for corridor following and obstacle avoidance together, taught by the sonar
    /// wander.
    ///
    /// Reads recordings of `omnipilot record --task scenario` (the sonar wander with random
    /// heading changes, every tick labelled corridor, open or cluttered) and pairs every
    /// labelled tick after the first turn of its demonstration with the ω demonstrated
    /// 0.6 s later (κ = ω/v with --command kappa). The candidates are the catalog
    /// features (but the homing ones) finite on ≥ 99 % of the ticks. Forward chaining
    /// scores a feature subset by inter-scenario validation: for each scenario, the
    /// distance-weighted constant model over the --k-select nearest ticks of the other two
    /// (Manhattan distance, weights 1/range²) predicts its ticks; the mean of the three
    /// RMSEs counts. It adds up to --max-inputs and keeps the shortest prefix within
    /// 0.001 deg/cm (0.0005 rad/s for ω) of the lowest; k is then chosen over 1..=15 by
    /// the same mean. The model keeps (up to 6000 of) the ticks; at run time the k
    /// nearest answer, after their outputs are clustered (gap --cluster-gap) and only the
    /// largest cluster kept. Writes OUT (an `instance` model file, for a
    /// `kind = "monolithic"` behavior), OUT with .report.json (the chain, the k curve and
    /// the validation table in the shape of thesis Table 7.2) and OUT with .svg
    /// (the chain's RMSE). --learner network chains by locally weighted regression over the
    /// thesis's four and writes a network file instead (Table 7.5's variants in the report).
    Monolithic(MonolithicArgs),
    /// A behavior on principal components of the floor (thesis §6.5): corridor following or
    /// obstacle avoidance as a network on `pc_` components chosen by principal component
    /// regression.
    ///
    /// Reads demonstration CSVs recorded with --masks (`X.masks.csv` beside each: the
    /// 20 × 20 floor masks) and projects every mask onto --pca (a PCA model file, e.g. the
    /// one a --inputs pca scenario classifier was trained with, so that one projection
    /// serves the set) or onto a PCA fitted on 5 masks of every demonstration (written as
    /// OUT_pca.json with OUT_pca_scree.svg and OUT_eigen/). Each tick's components are
    /// paired with the command demonstrated 0.6 s later (κ = ω/v, ticks with v < 0.05 m/s
    /// left out; ω with --command omega). --select pcr adds, one at a time, the component
    /// whose linear regression has the lowest 5-fold CV NMSE by trajectory, up to
    /// --max-inputs, keeping the shortest prefix within 0.005 of the lowest; --select top
    /// takes the first --max-inputs. The network on the kept components chooses its
    /// hidden size over 1..=9 by test NMSE (60/20/20 by trajectory). Writes OUT (a network
    /// file naming its PCA, for a `kind = "corridor"` or `"avoid"` behavior), OUT_speed.json
    /// for avoid, OUT with .report.json (correlations, chain, PCR and network errors: thesis
    /// Fig. 6.29, Tables 6.8–6.10) and OUT with .svg (the chain's CV NMSE).
    PcaBehavior(PcaBehaviorArgs),
    /// The door detector of thesis App. E: HOG (8 px cells) on 32° windows of the
    /// panorama and a random forest, trained on rendered frames of worlds with doors.
    ///
    /// Renders --poses seeded random poses in each world (free, enclosed, any heading,
    /// random illumination and sensor noise), unwraps each frame into a 720 × 112
    /// panorama and cuts it into 90 windows of 64 px (one every 8 px, wrapping). A window
    /// is a door when the centre of a door's opening lies within its span and that door is
    /// 1–4 m away, in line of sight and seen at most 60° off its axis; not a door when no
    /// seen door's centre is in it (every door window is kept, a not-door window with
    /// probability --negative-keep); the rest is left out. Every 5 frames the world gets a
    /// random appearance (wall, frame, box and floor colours, floor texture). Fits --trees
    /// trees (leaves of at least --min-leaf rows), then --hard-negative-rounds times adds
    /// the not-door windows of the same frames an earlier forest gives a door probability
    /// ≥ --hard-negative-p and fits again. Writes OUT (a `door_detector` model file, compact JSON) and
    /// OUT with .report.json (the OOB error by trees, the OOB confusion matrix, precision,
    /// recall).
    Doors(DoorsArgs),
    /// Context classification by perceptual trace (thesis §5.2): label, match, cross-validate.
    ///
    /// Cuts every demonstration of the recordings (`omnipilot record`, any task) into
    /// context segments: OL / OR (turning left / right with the critical distance dc_m
    /// below 1.2 m), L / R (turning, no close obstacle), S (straight or stopped), DE (a
    /// turn one way of at least 90° with the three front sonar sectors all below 1.2 m at
    /// some tick); turning is |ω| ≥ 0.04 rad/s and |κ| ≥ 0.15 1/m, κ = ω/|v| clamped to
    /// ±4 1/m; a segment is a maximal run of at least --min-ticks ticks of one label and
    /// one scenario. Each segment's perceptual trace is its first 20 ticks of (1/rc, θc,
    /// κ), with β for --scenario corridor. Every segment in turn is matched against all
    /// the others by its first 1, 2, … 20 elements ("add one more"), by the least
    /// open-end DTW distance and by the greatest LCSS similarity (standardised by the
    /// references' std; ε = --epsilon-std, δ = --delta ticks). Prints segments and
    /// accuracy per context at lengths 1, 5, 10, 15, 20; writes DIR/context_cv.json,
    /// DIR/context_cv.svg (accuracy against trace length) and DIR/context_set.json (the
    /// labelled reference set, kind context_set, with per context an Elman network
    /// predicting the next κ from the last 5 trace elements: a behavior's `model` in a
    /// config, which drives by matching the trace of its last --run-trace ticks).
    Context(ContextArgs),
    /// Improve the corridor-following model by reinforcement learning (thesis ch. 8).
    ///
    /// Value iteration with the model (a SEDS file over omega_rad_s, alpha_rad, beta_rad)
    /// as the world model: from 14 start configurations (plus 10 near the centre when not
    /// all succeed), 60 steps of 0.3 s, each step the best of the actions ω + {−3..+3} °/s
    /// by Q(s, a) over 10 samples of GMR's transition Gaussian and a 25-step (dense) or
    /// 40-step (sparse) look-ahead, γ = 0.99, executed in a reference corridor. Rollouts
    /// whose final dense reward exceeds 0.55 train the next model; it stops when the
    /// Cauchy–Schwarz divergence between successive models is below 1 and all 14 starts
    /// succeed. Writes OUT (a model file a behavior set loads), OUT.report.json (per
    /// iteration: iteration, d_cs, successes, starts, extra_successes, extra_starts, kept,
    /// components, seconds), OUT.iterN.rl.svg and OUT.iterN.model.svg (trajectories per
    /// iteration) and OUT.q.svg (Q-value curves). Deterministic by --seed.
    Rl(RlArgs),
}

#[derive(Args)]
pub struct RunArgs {
    /// The behavior-set config (TOML).
    #[arg(long, default_value = "models/wander.toml")]
    pub config: PathBuf,
    /// Output folder for the report.
    #[arg(long, default_value = "out/run")]
    pub out: PathBuf,
    /// Robot to drive, overriding robot.connection: `sim`, `serial:/dev/ttyUSB0[@9600]`,
    /// `tcp:HOST:PORT` (MobileSim/AMRISim: tcp:127.0.0.1:8101).
    #[arg(long)]
    pub robot: Option<String>,
    /// World file (TOML or ARIA .map) overriding sim.world; with a TCP/serial robot it is
    /// only drawn in the trajectory plot.
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Print a complete, commented example config and exit.
    #[arg(long)]
    pub print_default_config: bool,
    /// Do not write OUT/run.mcap.
    #[arg(long)]
    pub no_record: bool,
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
    pub camera: Option<String>,
    /// Teleoperate with a joystick instead of the behavior set, to record
    /// demonstrations: `joystick:DEVICE[,turn-only][,v=M_S][,w=DEG_S][,range=MIN:MAX][,dead=FRACTION]`,
    /// e.g. `joystick:/dev/input/event0`. The robot moves only while the trigger (or the
    /// gamepad's south button) is held; stick forward drives (up to v, default 0.3 m/s),
    /// sideways turns (up to w, default 30 °/s); turn-only cruises at v and the sonar
    /// stop of the safety layer slows it. The axes' ranges are read from the device
    /// (EVIOCGABS) and the dead zone is the larger of 8 % and its flat; `range=` and `dead=`
    /// override them when the device reports nonsense. Add --camera to record the features.
    ///
    /// Or `remote:ADDR:PORT[,timeout=MS][,view=PORT][,token-file=PATH]`, e.g.
    /// `remote:127.0.0.1:8200`: listen for a steering-wheel station (`omnipilot wheel`)
    /// and drive with the commands it sends after its first line `AUTH <token>` (the token
    /// printed at start, or the first line of token-file, created 0600 if missing); no
    /// command for timeout (default 300 ms) or a lost connection stops the robot.
    /// `,view=PORT` also serves the camera image with the sonar echoes as MJPEG
    /// (`http://HOST:PORT/?token=TOKEN`; needs --camera and the recording).
    ///
    /// Or `web[:ADDR:PORT][,allow-remote][,token-file=PATH][,v=M_S][,w=DEG_S]` (default
    /// 127.0.0.1:8200): the browser teaching station; open the URL printed at start. Omni
    /// and bird's-eye views, sonar, the safety verdict; a wheel through the Gamepad API or
    /// the arrow keys; one driver at a time.
    ///
    /// Or `gesture[:ADDR:PORT][,token-file=PATH][,v=][,w=][,full=DEG][,kp=1_S]` (default
    /// 127.0.0.1:8300, UDP): a body tracker's skeleton as JSON datagrams (README "Gesture
    /// steering"); psi pose to calibrate, hands as the steering wheel, distance for v.
    #[arg(long)]
    pub teleop: Option<String>,
    /// Serve a live view for Foxglove while the robot drives: the channels of run.mcap
    /// (camera, floor mask, sonar ring, pose, commands, …) as they are recorded, over the
    /// Foxglove WebSocket protocol on ADDR:PORT (or PORT alone: 127.0.0.1:PORT). In
    /// Foxglove: Open connection → Foxglove WebSocket → ws://127.0.0.1:PORT/?token=TOKEN.
    /// The token is the first line of --live-token-file, else the environment variable
    /// OMNIPILOT_LIVE_TOKEN, else made up at start and printed; a client without it gets
    /// no data. Needs the recording (not with --no-record). A viewer that falls behind
    /// loses messages (summary.json live.messages_dropped); the robot never waits for it.
    #[arg(long, value_name = "ADDR:PORT")]
    pub live: Option<String>,
    /// File whose first line is the live view's token (at least 16 letters, digits or
    /// - . _ ~).
    #[arg(long, value_name = "FILE", requires = "live")]
    pub live_token_file: Option<PathBuf>,
    /// Let --live listen on an address other than loopback (other machines connect, with
    /// the token).
    #[arg(long, requires = "live")]
    pub live_allow_remote: bool,
}

#[derive(Args)]
pub struct WheelArgs {
    /// The wheel set's evdev device, e.g. /dev/input/by-id/usb-…-event-joystick.
    #[arg(long)]
    pub device: PathBuf,
    /// The robot's `--teleop remote:` address, HOST:PORT.
    #[arg(long)]
    pub connect: String,
    /// The file whose first line is the robot's secret (the robot's `token-file=`, copied
    /// here; or write the token it printed at start into it). Sent as `AUTH <token>`.
    #[arg(long)]
    pub token_file: PathBuf,
    /// evdev ABS code of the wheel axis.
    #[arg(long, default_value_t = 0)]
    pub wheel_axis: u16,
    /// Raw wheel values at full left and full right, LEFT:RIGHT [default: the axis's
    /// minimum and maximum as the device reports them (EVIOCGABS)]. Give it when the device
    /// reports nonsense (e.g. 0..0) or a range the wheel does not reach.
    #[arg(long)]
    pub wheel_range: Option<String>,
    /// Degrees of wheel rotation from full left to full right.
    #[arg(long, default_value_t = 900.0)]
    pub lock_deg: f64,
    /// evdev ABS code of the accelerator pedal.
    #[arg(long, default_value_t = 2)]
    pub pedal_axis: u16,
    /// Raw pedal values released and fully pressed, RELEASED:PRESSED [default: the axis's
    /// maximum and minimum as the device reports them (EVIOCGABS): released at the maximum,
    /// as Logitech pedals read 255 released, 0 pressed]. Give it when the device reports
    /// nonsense or the pedal reads its minimum released.
    #[arg(long)]
    pub pedal_range: Option<String>,
    /// Speed at full pedal, m/s.
    #[arg(long, default_value_t = 0.3)]
    pub v: f64,
    /// Turn rate at 60° of steering, °/s.
    #[arg(long, default_value_t = 30.0)]
    pub w: f64,
}

#[derive(Args)]
pub struct BenchDataArgs {
    /// Output MCAP file.
    #[arg(long, default_value = "benches/data/frames.mcap")]
    pub out: PathBuf,
    /// Camera rig (calibration) file.
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub calib: PathBuf,
    /// Seed of the poses and the sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Args)]
pub struct SimArgs {
    /// World file (TOML or ARIA .map).
    #[arg(long, default_value = "worlds/office.toml")]
    pub world: PathBuf,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8101")]
    pub listen: String,
    /// Named start pose of the world (default: the first).
    #[arg(long)]
    pub start: Option<String>,
    /// Seed of the sonar noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

#[derive(Args)]
pub struct RolloutArgs {
    /// Model file written by `omnipilot train ds`.
    #[arg(long)]
    pub model: PathBuf,
    /// Start state, comma-separated in the model's state column order, e.g. `-0.5,1.2`.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub start: Vec<f64>,
    /// Integration step (seconds).
    #[arg(long, default_value_t = 0.05)]
    pub dt: f64,
    /// Number of steps.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
}

#[derive(Args)]
pub struct DemoExportArgs {
    /// The recording.
    #[arg(long)]
    pub mcap: PathBuf,
    /// What was demonstrated: corridor | avoid | homing | wander.
    #[arg(long, value_parser = task_in(&DEMONSTRATED))]
    pub task: Task,
    /// The world of a simulated run, for the truth columns.
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// CSV to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct DemoQualityArgs {
    /// Demonstration CSVs of `omnipilot record` or `demo-export` (comma-separated or
    /// repeated), each as `FILE` or `MODE=FILE` to group the demonstrations by teaching mode
    /// (e.g. `joystick=a.csv,wheel=b.csv,web=c.csv`; without `MODE=` the file's stem is its
    /// group).
    #[arg(long, value_delimiter = ',', required = true)]
    pub csv: Vec<String>,
    /// Print JSON (an array of objects, one per demonstration, with its `mode`) instead of
    /// the table.
    #[arg(long)]
    pub json: bool,
    /// Also draw box plots of every measure per mode into this SVG (thesis Figs. 4.9–4.11).
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

#[derive(Args)]
pub struct FeaturesArgs {
    /// Print the catalog, one feature a line.
    #[arg(long)]
    pub list: bool,
}

#[derive(Args)]
pub struct PerceiveArgs {
    /// World file (TOML or ARIA .map) to render; needs --pose.
    #[arg(long, requires = "pose", conflicts_with = "image")]
    pub world: Option<PathBuf>,
    /// Simulated robot pose in the world: x_m,y_m,heading_deg, e.g. `2.0,0.5,30`.
    #[arg(long, allow_hyphen_values = true, requires = "world")]
    pub pose: Option<String>,
    /// A recorded RGB frame (PNG or JPEG) of the calibration's size instead of a simulated one.
    #[arg(long, required_unless_present_any = ["world", "recording"], conflicts_with = "recording")]
    pub image: Option<PathBuf>,
    /// An MCAP recording (e.g. run.mcap) whose image frame --frame is perceived.
    #[arg(long, conflicts_with = "world")]
    pub recording: Option<PathBuf>,
    /// With --recording: the frame index, from 0.
    #[arg(long, default_value_t = 0, requires = "recording")]
    pub frame: usize,
    /// Camera rig (calibration) file.
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub calib: PathBuf,
    /// Overlay PNG to write.
    #[arg(long, default_value = "overlay.png")]
    pub out: PathBuf,
    /// Print the features (and the truth for a simulated pose) as a JSON object.
    #[arg(long)]
    pub json: bool,
    /// Segmentation passes over the frame (the segmenter adapts between passes).
    #[arg(long, default_value_t = 8)]
    pub passes: usize,
    /// With --image (no sonar): free floor assumed ahead of the robot, seeding the floor
    /// model (m).
    #[arg(long, default_value_t = 0.8)]
    pub free_ahead_m: f32,
    /// A door detector (`omnipilot train doors`, e.g. models/doors_rf.json) to run on the
    /// frame: its detections (robot-frame azimuth, cumulative probability, width) are
    /// printed, and in --json as "doors": [{"azimuth_deg", "peak", "width_deg"}].
    #[arg(long)]
    pub doors: Option<PathBuf>,
    /// A behavior set with a [scenario] classifier or behaviors on principal components:
    /// the frame's scenario (label and class probabilities) is printed, and in --json as
    /// "scenario": {"label", "p"}; the features then hold the set's components pc_01….
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Args)]
pub struct CheckConfigArgs {
    /// Config files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

#[derive(Args)]
pub struct DoctorArgs {
    /// The behavior-set config (TOML) the run would use.
    #[arg(long, default_value = "/etc/omnipilot/behavior.toml")]
    pub config: PathBuf,
    /// Robot, overriding robot.connection, as `run --robot` takes it (`sim`,
    /// `serial:/dev/pioneer[@9600]`, `tcp:HOST:PORT`).
    #[arg(long)]
    pub robot: Option<String>,
    /// Camera, overriding camera.source, as `run --camera` takes it.
    #[arg(long)]
    pub camera: Option<String>,
    /// The run's output folder.
    #[arg(long, default_value = "out/run")]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct EvalArgs {
    /// The behavior set (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// World (TOML or ARIA .map); use worlds not used for recording or tuning.
    #[arg(long)]
    pub world: PathBuf,
    /// corridor | avoid | wander | homing | course | scenario (the wander through labelled
    /// scenarios, scoring the config's [scenario] classifier: scenario_error_rate)
    #[arg(long)]
    pub task: Task,
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seconds per episode (default: corridor 60, avoid 120, homing 60, wander 300,
    /// course 180).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Bypass the safety layer (behavior metrics only; never on a robot).
    #[arg(long)]
    pub no_safety: bool,
    /// Camera rig (calibration) file.
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub calib: PathBuf,
    /// Worker threads (default: the available cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Also write each episode's ticks to OUT/trace_EEE.csv (the `record` CSV format:
    /// pose, command, truth, every feature), to see why an episode failed.
    #[arg(long)]
    pub trace: bool,
    /// Label the whole world with this scenario (a world that is one scenario throughout,
    /// e.g. an ARIA .map), replacing its [[scenarios]] regions (--task scenario).
    #[arg(long)]
    pub label: Option<crate::scenario::Scenario>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct RecordArgs {
    /// corridor | avoid | homing | wander | scenario
    #[arg(long, value_parser = task_in(&DEMONSTRATED))]
    pub task: Task,
    /// World file (TOML or ARIA .map).
    #[arg(long)]
    pub world: PathBuf,
    /// Number of episodes (demonstrations).
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Seed of the starts, lighting, noise and teacher choices.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Seconds per episode (default per task: corridor 30, avoid 90, homing 40, wander 120).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Behavior set whose limits, safety and control rate apply.
    #[arg(long, default_value = "models/wander.toml")]
    pub config: PathBuf,
    /// Camera rig (calibration) file.
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub calib: PathBuf,
    /// Label the whole world with this scenario (a world that is one scenario throughout,
    /// e.g. an ARIA .map), replacing its [[scenarios]] regions.
    #[arg(long)]
    pub label: Option<crate::scenario::Scenario>,
    /// Also write each frame's floor mask downsampled to 20 × 20 into OUT with .masks.csv
    /// (always done for --task scenario): what `train scenario --inputs pca` reads.
    #[arg(long)]
    pub masks: bool,
    /// CSV to write.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct DsArgs {
    /// Demonstrations: CSV with a header line naming the columns.
    #[arg(long)]
    pub csv: PathBuf,
    /// State columns, comma-separated, e.g. `x,y`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub state: Vec<String>,
    /// Velocity columns (time derivatives of the states, same order), e.g. `vx,vy`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub velocity: Vec<String>,
    /// Column holding the trajectory id; without it, blank lines separate trajectories.
    #[arg(long)]
    pub group: Option<String>,
    /// Largest number of Gaussians tried by BIC.
    #[arg(long, default_value_t = 10)]
    pub k_max: usize,
    /// What SEDS minimises: mse (of the velocities) or likelihood (of state and velocity
    /// under the constrained mixture; on LASA it reached the attractor less often,
    /// README "LASA").
    #[arg(long, value_enum, default_value = "mse")]
    pub objective: crate::learn::seds::SedsObjective,
    /// Seed of EM's k-means++ starts (training is deterministic for a seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
#[command(group(clap::ArgGroup::new("initial").args(["from_scratch", "one_shot"])))]
pub struct RlArgs {
    /// The corridor-following model to start from (SEDS JSON over omega_rad_s, alpha_rad,
    /// beta_rad, e.g. models/corridor_ds.json). With --from-scratch or --one-shot it only
    /// names the feature layout; the initial model is learned as those options say.
    #[arg(long)]
    pub init: PathBuf,
    /// dense: R = 0.1/(|ω̂|+1) + 0.2/(|α̂|+1) + 0.7/(|β̂|+1) (α/90°, β/10°, ω/(15 °/s)),
    /// 25-step look-ahead; sparse: 0 inside |α| ≤ 5°, |β| ≤ 0.5°, |ω| ≤ 1 °/s, else −1,
    /// 40-step look-ahead.
    #[arg(long, value_enum)]
    pub reward: crate::learn::rl::Reward,
    /// new: each iteration fits a new model (EM with K by BIC, then SEDS); optimized: EM
    /// starts from the previous model's mixture, then SEDS.
    #[arg(long, value_enum, default_value = "new")]
    pub update: crate::learn::rl::Update,
    /// Learn from scratch: the initial model is fitted to a blind demonstration (the
    /// robot driving almost straight, its ω ignoring what it sees).
    #[arg(long)]
    pub from_scratch: bool,
    /// One-shot learning: the initial model is fitted to the first demonstration of this
    /// `omnipilot record --task corridor` CSV (not mirrored).
    #[arg(long, value_name = "DEMO")]
    pub one_shot: Option<PathBuf>,
    /// Keep the demonstrations of this `omnipilot record --task corridor` CSV (e.g. the
    /// one the --init model was trained on) in every refit's training set, half the pairs
    /// beside the kept rollouts': the improved model keeps the demonstrated behavior
    /// where the value iteration's starts do not reach (large headings, bends).
    #[arg(long, value_name = "CSV")]
    pub demos: Option<PathBuf>,
    /// Stop after this many iterations even if not converged.
    #[arg(long, default_value_t = 15)]
    pub max_iterations: usize,
    /// Largest number of Gaussians BIC tries in a new model.
    #[arg(long, default_value_t = 6)]
    pub k_max: usize,
    /// L-BFGS iterations of SEDS per refit (the cap; it stops earlier on convergence).
    #[arg(long, default_value_t = 300)]
    pub seds_iterations: usize,
    /// Seed of the transition samples and of EM (the output is deterministic for a seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The improved model to write (JSON); the report and plots go beside it.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct BehaviorArgs {
    /// corridor | avoid | homing | escape (the turn in place a blocked robot hands over to)
    #[arg(long, value_parser = task_in(&Task::LEARNED))]
    pub task: Task,
    /// Demonstration CSVs (comma-separated or repeated).
    #[arg(long, value_delimiter = ',', required = true)]
    pub csv: Vec<PathBuf>,
    /// omega | kappa
    #[arg(long, default_value = "omega")]
    pub command: CommandVariable,
    /// ds (stable dynamical system over (u, f1, f2), EM + BIC then SEDS) | ann
    /// (feedforward network (f1, f2) → u, Levenberg–Marquardt, hidden size 1..=9 by
    /// test NMSE) | rnn (Elman network over the last L ticks of (f1, f2) → u,
    /// Levenberg–Marquardt with the Jacobian by backpropagation through time; L by
    /// cross-validation by episode, then the hidden size 1..=9 by test NMSE).
    #[arg(long, default_value = "ds")]
    pub representation: Representation,
    /// With --representation rnn: the sequence lengths the cross-validation tries (each
    /// 1..=32).
    #[arg(long, value_delimiter = ',', default_value = "1,3,5,8,12,16,20")]
    pub sequence_lengths: Vec<usize>,
    /// Override the two input features (catalog names), e.g. `alpha_g_rad,beta_g_rad`.
    #[arg(long, value_delimiter = ',')]
    pub inputs: Option<Vec<String>>,
    /// Largest number of Gaussians tried by BIC.
    #[arg(long, default_value_t = 6)]
    pub k_max: usize,
    /// With --representation ann or rnn: fix the hidden size instead of choosing it over
    /// 1..=9 (rnn: the cross-validation of L uses it too, else 5).
    #[arg(long)]
    pub hidden: Option<usize>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct ScenarioArgs {
    /// Scenario recording (CSV of `omnipilot record --task scenario`); several after one
    /// --csv or by repeating it (each file's trajectories kept apart).
    #[arg(long, required = true, num_args = 1..)]
    pub csv: Vec<PathBuf>,
    /// nb (Gaussian naive Bayes) | cart (classification tree) | pnn (probabilistic neural
    /// network, spread by CV) | rf (random forest, --trees) | lda | qda | som
    /// (unsupervised 1-D map of the floor masks, --neurons)
    #[arg(long, value_enum)]
    pub classifier: crate::train::scenario::ClassifierKind,
    /// features (the visual features) | pca (principal components of the floor masks)
    #[arg(long, value_enum, default_value = "features")]
    pub inputs: crate::train::scenario::InputKind,
    /// mrmr (the first --max-inputs by mRMR) | forward (forward chaining with k-fold CV by
    /// trajectory over the mRMR top 20). Without it, every input.
    #[arg(long, value_enum)]
    pub select: Option<crate::train::scenario::Selection>,
    /// Most inputs selected.
    #[arg(long, default_value_t = 15)]
    pub max_inputs: usize,
    /// Folds of the cross-validation by trajectory.
    #[arg(long, default_value_t = 10)]
    pub folds: usize,
    /// Keep every N-th labelled row (10 Hz ticks are strongly correlated).
    #[arg(long, default_value_t = 2)]
    pub stride: usize,
    /// Trees of the random forest.
    #[arg(long, default_value_t = 100)]
    pub trees: usize,
    /// Neurons of the SOM (3 to 5).
    #[arg(long, default_value_t = 3)]
    pub neurons: usize,
    /// Seed of the folds, the forest and the SOM.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct ScenarioModelArgs {
    /// Demonstration CSVs (`omnipilot record`), with a `scenario` column.
    #[arg(long, required = true, num_args = 1..)]
    pub csv: Vec<PathBuf>,
    /// The scenario whose ticks train the model.
    #[arg(long, value_enum)]
    pub scenario: crate::scenario::Scenario,
    /// What the network predicts: kappa (the curvature κ = ω/v, the thesis; ticks with
    /// v < 0.05 m/s left out) or omega (ω, rad/s: a teacher that stops and turns in place).
    #[arg(long, value_enum, default_value = "kappa")]
    pub command: crate::learn::behavior::CommandVariable,
    /// Features mRMR passes to the forward chaining.
    #[arg(long, default_value_t = 12)]
    pub candidates: usize,
    /// Most features the network reads (at most 20, what a behavior reads at run time).
    #[arg(long, default_value_t = 6)]
    pub max_inputs: usize,
    /// Seed of the folds, the splits and the weights.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct PcaBehaviorArgs {
    /// Demonstration CSVs (`omnipilot record --masks`), each with its X.masks.csv.
    #[arg(long, required = true, num_args = 1..)]
    pub csv: Vec<PathBuf>,
    /// corridor or avoid.
    #[arg(long, value_enum)]
    pub task: crate::task::Task,
    /// The PCA to project onto (default: fit one on the demonstrations' masks).
    #[arg(long)]
    pub pca: Option<PathBuf>,
    /// The part of the masks a fitted PCA looks at: whole, or front (the blocks whose floor
    /// lies ahead of the robot, thesis §6.5.1's choice for obstacle avoidance; not with
    /// --pca).
    #[arg(long, value_enum, default_value = "whole")]
    pub region: crate::learn::behavior::pcr::MaskRegion,
    /// Camera rig (calibration) of the recordings: where each mask block looks (--region
    /// front).
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub rig: PathBuf,
    /// pcr: forward chaining by linear regression; top: the first --max-inputs components.
    #[arg(long, value_enum, default_value = "pcr")]
    pub select: crate::learn::behavior::pcr::ComponentSelection,
    /// What the network predicts: kappa (κ = ω/v, the thesis) or omega (rad/s).
    #[arg(long, value_enum, default_value = "kappa")]
    pub command: crate::learn::behavior::CommandVariable,
    /// Most components the chaining adds, or the count --select top takes (1..=20).
    #[arg(long, default_value_t = 12)]
    pub max_inputs: usize,
    /// Seed of the folds, the split and the weights.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct MonolithicArgs {
    /// Recordings of `omnipilot record --task scenario` (a `scenario` column naming the
    /// scenario of every tick; unlabelled ticks are left out).
    #[arg(long, required = true, num_args = 1..)]
    pub csv: Vec<PathBuf>,
    /// instance: the instance-based learner (§7.2.1); network: a feedforward network
    /// (§7.2.2) on what locally weighted regression keeps of (turn_flag, centroid_x_m,
    /// beta_rad, axis_ratio) plus the (dmin, θmin) of 0, 2, 4 or 8 frontal partitions,
    /// the variant with the lowest validation RMSE.
    #[arg(long, value_enum, default_value = "instance")]
    pub learner: crate::learn::behavior::monolithic::Learner,
    /// What the model predicts: omega (rad/s; the wander stops and turns in place, which a
    /// curvature cannot say) or kappa (κ = ω/v, 1/m, the thesis's; ticks with v < 0.05 m/s
    /// left out).
    #[arg(long, value_enum, default_value = "omega")]
    pub command: crate::learn::behavior::CommandVariable,
    /// Most features the chaining adds (the thesis stops at 20; a behavior reads at most 20).
    #[arg(long, default_value_t = 12)]
    pub max_inputs: usize,
    /// Neighbours of the constant model that scores the feature subsets.
    #[arg(long, default_value_t = 5)]
    pub k_select: usize,
    /// Outputs of neighbours further apart than this (in the command's unit) fall into
    /// different clusters; only the largest answers. 0: no clustering. Default 0.2 rad/s
    /// for omega, 0.67 1/m for kappa.
    #[arg(long)]
    pub cluster_gap: Option<f64>,
    /// Seed of the validation table's folds.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct ContextArgs {
    /// Recording (CSV of `omnipilot record`, any task); repeat for several.
    #[arg(long, required = true)]
    pub csv: Vec<PathBuf>,
    /// Keep only the segments of this scenario (the rows' `scenario` column); corridor
    /// adds β to the trace. Without it, every segment, no β.
    #[arg(long, value_enum)]
    pub scenario: Option<crate::scenario::Scenario>,
    /// Shortest context segment (ticks; 5 = 0.5 s at 10 Hz).
    #[arg(long, default_value_t = 5)]
    pub min_ticks: usize,
    /// LCSS ε in every dimension, in standard deviations of the reference set.
    #[arg(long, default_value_t = 0.5)]
    pub epsilon_std: f64,
    /// LCSS δ: most ticks two matched elements may lie apart in time.
    #[arg(long, default_value_t = 5)]
    pub delta: usize,
    /// What the context RNNs read: the whole trace element, κ among it (the thesis), or
    /// only its perceived dimensions (1/rc, θc, [β]); both predict the next κ.
    #[arg(long, value_enum, default_value_t = crate::learn::context::RnnInputs::Trace)]
    pub rnn_inputs: crate::learn::context::RnnInputs,
    /// Add the corridor's lateral offset angle alpha_rad to the trace (after θc): not in
    /// the thesis's trace, which cannot tell a robot driving straight beside a wall from one
    /// on the centre line.
    #[arg(long)]
    pub trace_alpha: bool,
    /// The trace a behavior driving by this set matches at run time: the last N ticks
    /// (1..=20).
    #[arg(long, default_value_t = crate::learn::context::RUN_TRACE_TICKS)]
    pub run_trace: usize,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct AnnArgs {
    /// Samples: CSV with a header line naming the columns.
    #[arg(long)]
    pub csv: PathBuf,
    /// Input columns, comma-separated, e.g. `alpha,beta`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub inputs: Vec<String>,
    /// Output columns, comma-separated, e.g. `omega`.
    #[arg(long, value_delimiter = ',', required = true)]
    pub outputs: Vec<String>,
    /// Column holding the trajectory id; without it, blank lines separate trajectories.
    #[arg(long)]
    pub group: Option<String>,
    /// Hidden neurons (1..=9 tried when absent).
    #[arg(long)]
    pub hidden: Option<usize>,
    /// Seed of the split and of the Nguyen–Widrow starts (deterministic for a seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Epoch cap per network.
    #[arg(long, default_value_t = 1000)]
    pub max_epochs: usize,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct DoorsArgs {
    /// Training worlds (TOML with [[doors]]); several after one --world or by repeating it.
    #[arg(long, required = true, num_args = 1..)]
    pub world: Vec<PathBuf>,
    /// Random poses rendered in each world.
    #[arg(long, default_value_t = 100)]
    pub poses: usize,
    /// Probability of keeping a not-door window (a pose has about 80).
    #[arg(long, default_value_t = 0.1)]
    pub negative_keep: f64,
    /// Trees of the random forest (the thesis's 100).
    #[arg(long, default_value_t = 100)]
    pub trees: usize,
    /// Fewest training windows in a leaf (a node of fewer than twice this is a leaf).
    #[arg(long, default_value_t = 45)]
    pub min_leaf: usize,
    /// Window width in HOG cells of 8 px (0.5° a px: 8 cells = 32°).
    #[arg(long, default_value_t = crate::learn::doors::WINDOW_CELLS)]
    pub window_cells: usize,
    /// Centre cells of a window its door probability is added to in the cumulative
    /// probability (window and mask differ by an even number of cells).
    #[arg(long, default_value_t = crate::learn::doors::MASK_CELLS)]
    pub mask_cells: usize,
    /// Render the worlds as their files colour them (default: every 5 frames a random
    /// appearance of the same geometry: wall, frame, box and floor colours, floor texture).
    #[arg(long)]
    pub no_recolour: bool,
    /// Retrainings after adding the hard negatives: the not-door windows of the same
    /// frames the previous forest gives a door probability ≥ 0.3.
    #[arg(long, default_value_t = 2)]
    pub hard_negative_rounds: usize,
    /// Door probability from which a not-door window is a hard negative.
    #[arg(long, default_value_t = crate::train::doors::HARD_NEGATIVE_P)]
    pub hard_negative_p: f64,
    /// Camera rig (calibration) file.
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub rig: PathBuf,
    /// Seed of the poses, the lighting, the noise, the negatives and the forest.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Model file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Args)]
pub struct EvalDoorsArgs {
    /// The detector (`omnipilot train doors`).
    #[arg(long)]
    pub model: PathBuf,
    /// Worlds with [[doors]] to score on.
    #[arg(long, required = true, num_args = 1..)]
    pub world: Vec<PathBuf>,
    /// Random poses rendered in each world.
    #[arg(long, default_value_t = 100)]
    pub poses: usize,
    /// Camera rig (calibration) file.
    #[arg(long, default_value = "calib/sim_omni_640x480/rig.toml")]
    pub rig: PathBuf,
    /// Seed of the poses, the lighting and the noise.
    #[arg(long, default_value_t = 2)]
    pub seed: u64,
    /// Report file to write (JSON).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Folder for the first --image-count panoramas as PNG with the cumulative
    /// probability below them (green ticks: doors to find; yellow: seen doors outside
    /// the rule; red: detections).
    #[arg(long)]
    pub images: Option<PathBuf>,
    #[arg(long, default_value_t = 12)]
    pub image_count: usize,
    /// Door-passing episodes after the scores (`decide::door_pass`: steer at the nearest
    /// detected door ahead, straight on when it is too close to detect), the worlds in
    /// turn, from 1.6–2.2 m before a random door facing it ± 20°; passed, contacts and
    /// timeouts (40 s) in the report. 0: none.
    #[arg(long, default_value_t = 0)]
    pub pass_starts: usize,
}
