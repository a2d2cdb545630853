//! The `omnipilot` command line, which the binary only calls ([`main`]): clap parses the raw
//! flags ([`args`]), each command turns them into the library's typed options (checking what
//! clap cannot: positive durations, sizes in range), calls the library and prints its
//! report (every report is a `Display` beside its type). An error rises to [`main`] with its
//! context and is printed there once, as `error: …` and one `  caused by: …` line per cause,
//! with exit code 1; clap's own refusals of bad flags exit with 2. Also here: the commands
//! that are more than a call into the library, perceiving one frame ([`perceive`]) and
//! rendering the bench recording ([`bench_data`]).

pub mod args;
pub mod bench_data;
pub mod perceive;

use std::io::Write;
use std::ops::RangeInclusive;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Parser;

use crate::config::{Config, DEFAULT_CONFIG_TOML};
use crate::learn::behavior::{BehaviorSpec, BehaviorTraining, Representation};
use crate::progress::{Progress, Show};
use crate::train::{speed_law_path, train_behavior_files};
use args::{
    AnnArgs, BehaviorArgs, BenchDataArgs, CheckConfigArgs, Cli, Cmd, ContextArgs, DemoExportArgs,
    DemoQualityArgs, DoctorArgs, DoorsArgs, DsArgs, EvalArgs, EvalDoorsArgs, FeaturesArgs,
    MonolithicArgs, PcaBehaviorArgs, PerceiveArgs, RecordArgs, RlArgs, RolloutArgs, RunArgs,
    ScenarioArgs, ScenarioModelArgs, SimArgs, TrainCmd, WheelArgs,
};

/// The whole program: parse the flags (clap exits on bad ones and on `--help`), set up
/// logging, run the command, print the error chain of a failure.
/// `error: …` and a `  caused by: …` line per cause, leaving out a cause whose text the
/// message before it already ends with (an error that prints its source as well as
/// chaining it).
pub fn error_report(e: &anyhow::Error) -> String {
    let mut out = format!("error: {e}\n");
    let mut previous = e.to_string();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !previous.ends_with(&text) {
            out.push_str(&format!("  caused by: {text}\n"));
        }
        previous = text;
    }
    out
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match init_logging(&cli.log)
        .and_then(|()| run(cli.command, show(cli.quiet, cli.plain_progress)))
    {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprint!("{}", error_report(&e));
            ExitCode::FAILURE
        }
    }
}

/// Logs to stderr at `filter` (or `RUST_LOG` when set): a default level and per-target
/// levels, `info` or `warn,omnipilot=debug` (tracing-subscriber's `Targets`: the env-filter
/// syntax without span and field filters, and without the regex engine it compiles). At
/// `trace` every stage span of the control tick (tick, perceive, decide, safety, tap; grab
/// and write in their threads) prints its time when it closes; at `debug` the control
/// thread prints its stage times every 10 s.
fn init_logging(filter: &str) -> anyhow::Result<()> {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    use tracing_subscriber::Layer;
    let filter = std::env::var("RUST_LOG").unwrap_or_else(|_| filter.to_string());
    let targets: tracing_subscriber::filter::Targets = filter.parse().map_err(|e| {
        anyhow::anyhow!(
            "--log {filter:?} (or RUST_LOG): {e}; e.g. warn, info, debug, trace or warn,omnipilot=debug"
        )
    })?;
    let layer = tracing_subscriber::fmt::layer()
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_filter(targets);
    tracing_subscriber::registry().with(layer).init();
    Ok(())
}

/// What `--quiet` and `--plain-progress` ask for; quiet wins.
fn show(quiet: bool, plain_progress: bool) -> Show {
    match (quiet, plain_progress) {
        (true, _) => Show::Nothing,
        (false, true) => Show::Lines,
        (false, false) => Show::Auto,
    }
}

/// Runs one parsed command, its progress on stderr as `show` says (`Show::Nothing`: no
/// progress and no status line).
pub fn run(command: Cmd, show: Show) -> anyhow::Result<()> {
    match command {
        Cmd::Run(a) => drive(a, show),
        Cmd::Wheel(a) => wheel(a),
        Cmd::BenchData(a) => write_bench_data(a, show),
        Cmd::Sim(a) => serve_sim(a),
        Cmd::Train { what } => match what {
            TrainCmd::Ds(a) => train_ds(a, show),
            TrainCmd::Behavior(a) => train_behavior(a, show),
            TrainCmd::Ann(a) => train_ann(a, show),
            TrainCmd::Scenario(a) => train_scenario(a, show),
            TrainCmd::ScenarioModel(a) => train_scenario_model(a, show),
            TrainCmd::Monolithic(a) => train_monolithic(a, show),
            TrainCmd::PcaBehavior(a) => train_pca_behavior(a, show),
            TrainCmd::Doors(a) => train_doors(a, show),
            TrainCmd::Context(a) => train_context(a),
            TrainCmd::Rl(a) => train_rl(a, show),
        },
        Cmd::Rollout(a) => rollout(a),
        Cmd::DemoExport(a) => demo_export(a),
        Cmd::DemoQuality(a) => demo_quality(a),
        Cmd::Features(a) => features(a),
        Cmd::Perceive(a) => perceive_frame(a),
        Cmd::CheckConfig(a) => check_config(a),
        Cmd::Doctor(a) => doctor(a),
        Cmd::Eval(a) => eval(a, show),
        Cmd::EvalDoors(a) => eval_doors(a, show),
        Cmd::Record(a) => record(a, show),
    }
}

/// `run`: drive the robot with the behavior set (or a teacher), then the report.
fn drive(a: RunArgs, show: Show) -> anyhow::Result<()> {
    if a.print_default_config {
        print!("{DEFAULT_CONFIG_TOML}");
        return Ok(());
    }
    let config = Config::load(&a.config)?;
    if let Some(d) = a.duration_s {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration-s {d}: must be a positive number of seconds"
        );
    }
    let opts = crate::runtime::run::RunOptions {
        out_dir: a.out.clone(),
        duration_s: a.duration_s,
        robot: a.robot,
        world: a.world,
        status_line: show != Show::Nothing,
        record: !a.no_record,
        camera: a.camera,
        teleop: a.teleop,
        live: match &a.live {
            Some(text) => Some(crate::runtime::run::LiveSpec {
                addr: crate::runtime::run::LiveSpec::parse_addr(text)?,
                allow_remote: a.live_allow_remote,
                token_file: a.live_token_file.clone(),
            }),
            None => None,
        },
    };
    let s = match crate::runtime::run::run(&config, &opts) {
        Ok(s) => s,
        Err(e) => match e.downcast_ref::<crate::runtime::run::Interrupted>() {
            Some(stopped) => {
                eprintln!("{stopped}");
                return Ok(());
            }
            None => return Err(e),
        },
    };
    println!("{s}");
    let recording = s
        .recording
        .as_deref()
        .map(|r| format!(", {r} ({} messages)", s.recorded_messages))
        .unwrap_or_default();
    let out = a.out.display();
    println!("report: {out}/trajectory.svg, {out}/summary.json{recording}");
    Ok(())
}

/// `wheel`: the steering-wheel station, until SIGINT or SIGTERM.
fn wheel(a: WheelArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let pair = |name: &str, text: &str| -> anyhow::Result<(i32, i32)> {
        crate::teleop::joystick::parse_raw_pair(text)
            .ok_or_else(|| anyhow::anyhow!("--{name} {text:?}: expected two integers A:B"))
    };
    let spec = crate::teleop::remote::WheelSpec {
        device: a.device,
        wheel_axis: a.wheel_axis,
        wheel_range: a.wheel_range.map(|t| pair("wheel-range", &t)).transpose()?,
        lock_deg: a.lock_deg,
        pedal_axis: a.pedal_axis,
        pedal_range: a.pedal_range.map(|t| pair("pedal-range", &t)).transpose()?,
        v_max_m_s: a.v,
        w_max_rad_s: a.w.to_radians(),
    };
    spec.validate().map_err(anyhow::Error::msg)?;
    let device = crate::teleop::input::open(&spec.device).context("opening the wheel")?;
    let token = crate::secret::read_token_file(&a.token_file)?;
    let stop = Arc::new(AtomicBool::new(false));
    let _signals = crate::signals::StopSignals::install(&stop)?;
    crate::teleop::remote::run_station(&spec, Box::new(device), &a.connect, &token, &stop)
}

/// `bench-data`: render the bench recording.
fn write_bench_data(a: BenchDataArgs, show: Show) -> anyhow::Result<()> {
    let progress = Progress::for_stderr("bench-data", show);
    let n = bench_data::write_bench_recording(
        std::path::Path::new("."),
        &a.calib,
        &a.out,
        a.seed,
        &progress,
    )?;
    let bytes = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    println!("{}: {n} frames, {bytes} bytes", a.out.display());
    Ok(())
}

/// `sim`: serve a simulated Pioneer over ARCOS/TCP.
fn serve_sim(a: SimArgs) -> anyhow::Result<()> {
    crate::sim::serve::serve_tcp(&a.world, &a.listen, a.start.as_deref(), a.seed)
}

/// `train ds`: a stable dynamical system from a CSV, progress on stderr.
fn train_ds(a: DsArgs, show: Show) -> anyhow::Result<()> {
    anyhow::ensure!(a.k_max >= 1, "--k-max {}: must be at least 1", a.k_max);
    let job = crate::train::DsTrainJob {
        csv: &a.csv,
        state: &a.state,
        velocity: &a.velocity,
        group: a.group.as_deref(),
        options: crate::learn::fit::DsOptions {
            k_max: a.k_max,
            seed: a.seed,
            objective: a.objective,
        },
        out: &a.out,
    };
    let r = crate::train::train_ds_from_csv(&job, &Progress::for_stderr("train ds", show))?;
    println!("{r}");
    println!("model: {}", a.out.display());
    if let Some(svg) = &r.plot {
        println!("plot: {svg}");
    }
    Ok(())
}

/// `train rl`: reinforcement learning of the corridor-following model, one progress bar
/// per iteration on stderr, the table of iterations on stdout.
fn train_rl(a: RlArgs, show: Show) -> anyhow::Result<()> {
    use crate::train::rl::{train_rl as run_rl, RlJob, RlStart};
    anyhow::ensure!(a.k_max >= 1, "--k-max {}: must be at least 1", a.k_max);
    anyhow::ensure!(
        a.max_iterations >= 1,
        "--max-iterations {}: must be at least 1",
        a.max_iterations
    );
    anyhow::ensure!(
        a.seds_iterations >= 1,
        "--seds-iterations {}: must be at least 1",
        a.seds_iterations
    );
    let start = match (a.from_scratch, a.one_shot) {
        (true, _) => RlStart::FromScratch,
        (false, Some(csv)) => RlStart::OneShot(csv),
        (false, None) => RlStart::Model,
    };
    let job = RlJob {
        init: a.init,
        start,
        demos: a.demos,
        config: crate::learn::rl::RlConfig {
            reward: a.reward,
            update: a.update,
            max_iterations: a.max_iterations,
            k_max: a.k_max,
            seds_iterations: a.seds_iterations,
            seed: a.seed,
            ..Default::default()
        },
        out: a.out,
    };
    let r = run_rl(&job, &Progress::for_stderr("train rl", show))?;
    println!("{r}");
    println!("model: {}", job.out.display());
    println!("report: {}", r.report.display());
    println!("plots: {} SVGs beside the model", r.plots.len());
    Ok(())
}

/// `train behavior`: one visual behavior from demonstration CSVs, and its speed law,
/// progress on stderr.
fn train_behavior(a: BehaviorArgs, show: Show) -> anyhow::Result<()> {
    let mut spec = BehaviorSpec::default_for(a.task, a.command)?;
    if let Some(i) = a.inputs {
        anyhow::ensure!(
            i.len() == 2,
            "--inputs: give exactly two feature names, not {}",
            i.len()
        );
        spec.inputs = i;
    }
    anyhow::ensure!(a.k_max >= 1, "--k-max {}: must be at least 1", a.k_max);
    if let Some(h) = a.hidden {
        anyhow::ensure!(
            a.representation != Representation::Ds,
            "--hidden {h}: only with --representation ann or rnn"
        );
    }
    let max_l = crate::learn::ann::MAX_SEQUENCE;
    if let Some(l) = a
        .sequence_lengths
        .iter()
        .find(|l| !(1..=max_l).contains(*l))
    {
        anyhow::bail!("--sequence-lengths: {l} must be 1..={max_l}");
    }
    let training = BehaviorTraining {
        representation: a.representation,
        k_max: a.k_max,
        hidden: hidden_sizes(a.hidden)?,
        sequence_lengths: a.sequence_lengths,
        seed: a.seed,
    };
    let kind = match a.representation {
        Representation::Ds => "ds",
        Representation::Ann => "ann",
        Representation::Rnn => "rnn",
    };
    let label = format!("train {} {kind}", a.task);
    let progress = Progress::for_stderr(&label, show);
    let (report, law) = train_behavior_files(&a.csv, &spec, &training, &a.out, &progress)?;
    println!("{}", report.display(&spec));
    println!("model: {}", a.out.display());
    println!(
        "plot: {} (the learned command over the inputs, reproductions)",
        a.out.with_extension("svg").display()
    );
    if let Some(law) = law {
        println!("speed law: {law}: {}", speed_law_path(&a.out).display());
    }
    Ok(())
}

/// `train ann`: a feedforward network from a CSV, progress on stderr.
fn train_ann(a: AnnArgs, show: Show) -> anyhow::Result<()> {
    let hidden = hidden_sizes(a.hidden)?;
    anyhow::ensure!(
        a.max_epochs >= 1,
        "--max-epochs {}: must be at least 1",
        a.max_epochs
    );
    let config = crate::learn::ann::LmConfig {
        seed: a.seed,
        max_epochs: a.max_epochs,
        ..Default::default()
    };
    let job = crate::train::AnnTrainJob {
        csv: &a.csv,
        inputs: &a.inputs,
        outputs: &a.outputs,
        group: a.group.as_deref(),
        hidden,
        out: &a.out,
    };
    let r =
        crate::train::train_ann_from_csv(&job, &config, &Progress::for_stderr("train ann", show))?;
    println!("{r}");
    println!("model: {}", a.out.display());
    Ok(())
}

/// `train scenario`: a scenario classifier and its reports.
fn train_scenario(a: ScenarioArgs, show: Show) -> anyhow::Result<()> {
    use crate::train::scenario::{train_scenario, ScenarioTrainJob};
    let s = train_scenario(
        &ScenarioTrainJob {
            csv: a.csv,
            classifier: a.classifier,
            inputs: a.inputs,
            select: a.select,
            max_inputs: a.max_inputs,
            folds: a.folds,
            stride: a.stride,
            trees: a.trees,
            neurons: a.neurons,
            seed: a.seed,
            out: a.out,
        },
        &Progress::for_stderr("train scenario", show),
    )?;
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}

/// `train doors`: the door detector and its report.
fn train_doors(a: DoorsArgs, show: Show) -> anyhow::Result<()> {
    use crate::train::doors::{train_doors, DoorTrainJob};
    let r = train_doors(
        &DoorTrainJob {
            worlds: a.world,
            rig: a.rig,
            poses_per_world: a.poses,
            negative_keep: a.negative_keep,
            trees: a.trees,
            min_leaf: a.min_leaf,
            window_cells: a.window_cells,
            mask_cells: a.mask_cells,
            recolour: !a.no_recolour,
            hard_negative_rounds: a.hard_negative_rounds,
            hard_negative_p: a.hard_negative_p,
            seed: a.seed,
            out: a.out,
        },
        &Progress::for_stderr("train doors", show),
    )?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

/// `eval-doors`: the door detector's precision and recall on rendered panoramas.
fn eval_doors(a: EvalDoorsArgs, show: Show) -> anyhow::Result<()> {
    use crate::train::doors::{eval_doors, DoorEvalJob};
    let r = eval_doors(
        &DoorEvalJob {
            model: a.model,
            worlds: a.world,
            rig: a.rig,
            poses_per_world: a.poses,
            seed: a.seed,
            out: a.out,
            images: a.images.map(|d| (d, a.image_count)),
            pass_starts: a.pass_starts,
        },
        &Progress::for_stderr("eval-doors", show),
    )?;
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}

/// `train scenario-model`: a scenario's curvature network and its report.
fn train_scenario_model(a: ScenarioModelArgs, show: Show) -> anyhow::Result<()> {
    use crate::learn::behavior::scenario_model::ScenarioModelOptions;
    let max = crate::decide::learned::MAX_NETWORK_INPUTS;
    anyhow::ensure!(
        (1..=max).contains(&a.max_inputs),
        "--max-inputs {}: must be 1..={max} (what a behavior network reads at run time)",
        a.max_inputs
    );
    anyhow::ensure!(a.candidates >= 1, "--candidates 0: must be at least 1");
    let report = crate::train::train_scenario_model_files(
        &a.csv,
        &ScenarioModelOptions {
            scenario: a.scenario,
            command: a.command,
            candidates: a.candidates,
            max_inputs: a.max_inputs,
            seed: a.seed,
        },
        &a.out,
        &Progress::for_stderr("train scenario-model", show),
    )?;
    println!("{report}");
    println!("model: {}", a.out.display());
    Ok(())
}

/// `train pca-behavior`: a behavior network on principal components and its report.
fn train_pca_behavior(a: PcaBehaviorArgs, show: Show) -> anyhow::Result<()> {
    use crate::learn::behavior::pcr::PcrOptions;
    let max = crate::perception::features::catalog::PC.len();
    anyhow::ensure!(
        (1..=max).contains(&a.max_inputs),
        "--max-inputs {}: must be 1..={max} (the components the run time projects)",
        a.max_inputs
    );
    let report = crate::train::train_pcr_files(
        &a.csv,
        a.pca.as_deref(),
        (a.region, &a.rig),
        &PcrOptions {
            task: a.task,
            command: a.command,
            select: a.select,
            max_inputs: a.max_inputs,
            seed: a.seed,
        },
        &a.out,
        &Progress::for_stderr("train pca-behavior", show),
    )?;
    println!("{report}");
    println!("model: {}", a.out.display());
    Ok(())
}

/// `train monolithic`: the monolithic instance model and its report.
fn train_monolithic(a: MonolithicArgs, show: Show) -> anyhow::Result<()> {
    use crate::learn::behavior::monolithic::MonolithicOptions;
    let max = crate::decide::learned::MAX_INSTANCE_INPUTS;
    anyhow::ensure!(
        (1..=max).contains(&a.max_inputs),
        "--max-inputs {}: must be 1..={max} (what an instance-based behavior reads at run time)",
        a.max_inputs
    );
    // 0.2 rad/s, or its curvature at the teacher's cruise speed (0.3 m/s).
    let gap = a.cluster_gap.unwrap_or(match a.command {
        crate::learn::behavior::CommandVariable::Omega => 0.2,
        crate::learn::behavior::CommandVariable::Curvature => 0.2 / 0.3,
    });
    anyhow::ensure!(
        gap >= 0.0 && gap.is_finite(),
        "--cluster-gap {gap}: must be ≥ 0 (0: no clustering)"
    );
    let report = crate::train::train_monolithic_files(
        &a.csv,
        a.learner,
        &MonolithicOptions {
            command: a.command,
            max_inputs: a.max_inputs,
            k_select: a.k_select,
            ks: (1..=15).collect(),
            cluster_gap: (gap > 0.0).then_some(gap),
            seed: a.seed,
        },
        &a.out,
        &Progress::for_stderr("train monolithic", show),
    )?;
    println!("{report}");
    println!("model: {}", a.out.display());
    Ok(())
}

/// `train context`: context segments, their "add one more" CV and the reference set.
fn train_context(a: ContextArgs) -> anyhow::Result<()> {
    use crate::learn::context::{LabelRule, MatchParams};
    use crate::train::context::{format_table, train_context, ContextTrainJob};
    anyhow::ensure!(
        a.min_ticks >= 1,
        "--min-ticks {}: must be at least 1",
        a.min_ticks
    );
    anyhow::ensure!(
        a.epsilon_std.is_finite() && a.epsilon_std > 0.0,
        "--epsilon-std {}: must be a positive number of standard deviations",
        a.epsilon_std
    );
    let s = train_context(&ContextTrainJob {
        csv: a.csv,
        scenario: a.scenario,
        rule: LabelRule {
            min_ticks: a.min_ticks,
            ..LabelRule::default()
        },
        matching: MatchParams {
            epsilon_std_fraction: a.epsilon_std,
            delta_ticks: a.delta,
        },
        rnn_inputs: a.rnn_inputs,
        trace_alpha: a.trace_alpha,
        run_trace_ticks: a.run_trace,
        out_dir: a.out,
    })?;
    print!("{}", format_table(&s));
    println!("report: {}", s.report);
    println!("plot: {}", s.plot);
    println!("model: {}", s.model);
    Ok(())
}

/// The hidden sizes a network training tries: `--hidden` alone, else the thesis' 1..=9.
fn hidden_sizes(hidden: Option<usize>) -> anyhow::Result<RangeInclusive<usize>> {
    let max = crate::learn::ann::MAX_HIDDEN;
    match hidden {
        Some(h) => {
            anyhow::ensure!((1..=max).contains(&h), "--hidden {h}: must be 1..={max}");
            Ok(h..=h)
        }
        None => Ok(1..=9),
    }
}

/// `rollout`: integrate a learned dynamical system; CSV to stdout.
fn rollout(a: RolloutArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.dt.is_finite() && a.dt > 0.0,
        "--dt {}: must be a positive number of seconds",
        a.dt
    );
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    crate::train::rollout(&a.model, &a.start, a.dt, a.steps, &mut out)?;
    out.flush()?;
    Ok(())
}

/// `demo-export`: a recorded run as a demonstration CSV; the summary as JSON.
fn demo_export(a: DemoExportArgs) -> anyhow::Result<()> {
    let world = a
        .world
        .map(|w| crate::sim::world::World::load(&w))
        .transpose()?;
    let s = crate::demo::export::export(&a.mcap, a.task, world.as_ref(), &a.out)?;
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}

/// `demo-quality`: the quality of every demonstration, as a table or JSON, grouped by
/// teaching mode, and box plots per mode.
fn demo_quality(a: DemoQualityArgs) -> anyhow::Result<()> {
    use crate::demo::quality::{demo_quality, format_table, DemoQuality};
    #[derive(serde::Serialize)]
    struct Row<'a> {
        mode: &'a str,
        #[serde(flatten)]
        quality: &'a DemoQuality,
    }
    let mut groups: Vec<(String, Vec<DemoQuality>)> = Vec::new();
    for spec in &a.csv {
        let (mode, path) = match spec.split_once('=') {
            Some((m, p)) if !m.is_empty() && !p.is_empty() => {
                (m.to_string(), std::path::PathBuf::from(p))
            }
            Some(_) => anyhow::bail!("--csv {spec:?}: expected FILE or MODE=FILE"),
            None => {
                let p = std::path::PathBuf::from(spec);
                let stem = p
                    .file_stem()
                    .map_or(spec.clone(), |s| s.to_string_lossy().into());
                (stem, p)
            }
        };
        let table = crate::learn::behavior::DemoTable::read(&path)?;
        let q = demo_quality(&table).map_err(|e| e.context(path.display().to_string()))?;
        match groups.iter_mut().find(|(m, _)| *m == mode) {
            Some((_, all)) => all.extend(q),
            None => groups.push((mode, q)),
        }
    }
    if a.json {
        let rows: Vec<Row> = groups
            .iter()
            .flat_map(|(mode, qs)| qs.iter().map(move |quality| Row { mode, quality }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        for (mode, qs) in &groups {
            println!("mode {mode}: {} demonstrations", qs.len());
            print!("{}", format_table(qs));
        }
    }
    if let Some(path) = &a.plot {
        let measure = |f: fn(&DemoQuality) -> Option<f64>| {
            groups
                .iter()
                .map(|(_, qs)| qs.iter().filter_map(f).collect())
                .collect()
        };
        let plot = crate::plot::BoxPlot {
            title: "demonstration quality per teaching mode (thesis §4.3.2)".into(),
            groups: groups.iter().map(|(m, _)| m.clone()).collect(),
            measures: vec![
                ("duration (s)".into(), measure(|q| Some(q.duration_s))),
                ("commands".into(), measure(|q| Some(q.commands as f64))),
                ("mean v (m/s)".into(), measure(|q| Some(q.mean_v_m_s))),
                ("mean κ (1/m)".into(), measure(|q| q.mean_kappa_per_m)),
                ("var κ (1/m²)".into(), measure(|q| q.var_kappa_per_m2)),
                ("smoothness SNR".into(), measure(|q| q.smoothness_snr)),
            ],
        };
        anyhow::Context::with_context(plot.write_svg(path), || {
            format!("writing {}", path.display())
        })?;
        eprintln!("written: {}", path.display());
    }
    Ok(())
}

/// `features --list`: the feature catalog.
fn features(a: FeaturesArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.list,
        "nothing to do: `omnipilot features --list` prints the catalog"
    );
    print!("{}", crate::perception::features::catalog_table());
    Ok(())
}

/// `perceive`: one frame through segmentation and features, the overlay written.
fn perceive_frame(a: PerceiveArgs) -> anyhow::Result<()> {
    use perceive::{PerceiveOptions, PerceiveSource};
    let source = match (a.world, a.pose, a.image, a.recording) {
        (Some(world), Some(pose), None, None) => PerceiveSource::Sim {
            world,
            pose: perceive::parse_pose(&pose).map_err(anyhow::Error::msg)?,
        },
        (None, None, Some(image), None) => PerceiveSource::Image(image),
        (None, None, None, Some(path)) => PerceiveSource::Recording {
            path,
            frame: a.frame,
        },
        _ => anyhow::bail!(
            "give one of --world W --pose POSE, --image F.png, --recording F.mcap [--frame N]"
        ),
    };
    anyhow::ensure!(
        a.free_ahead_m.is_finite() && a.free_ahead_m >= 0.0,
        "--free-ahead-m {}: must be a non-negative number of metres",
        a.free_ahead_m
    );
    let p = perceive::perceive(&PerceiveOptions {
        source,
        calib: a.calib,
        out: Some(a.out.clone()),
        passes: a.passes,
        free_ahead_m: a.free_ahead_m,
        doors: a.doors,
        config: a.config,
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&p.to_json())?);
    } else {
        println!("{p}");
        println!("overlay: {}", a.out.display());
    }
    Ok(())
}

/// `check-config`: every file's first error, or `ok`; fails if any has one. Beyond the
/// file itself, every check `run` makes before it contacts the robot
/// (`runtime::preflight`): models, world, robot endpoint, camera and calibration.
fn check_config(a: CheckConfigArgs) -> anyhow::Result<()> {
    use crate::runtime::preflight;
    let mut bad = 0;
    for f in &a.files {
        let checked = Config::load(f).map_err(anyhow::Error::from).and_then(|c| {
            preflight::check(&c, &preflight::Overrides::default())?;
            Ok(c)
        });
        match checked {
            Ok(c) => println!("{}: ok ({})", f.display(), c.name),
            Err(e) => {
                println!("{e}");
                bad += 1;
            }
        }
    }
    anyhow::ensure!(bad == 0, "{bad} of {} configs have errors", a.files.len());
    Ok(())
}

/// `doctor`: every check of a robot PC, printed with its fix; fails if any check failed.
fn doctor(a: DoctorArgs) -> anyhow::Result<()> {
    let report = crate::doctor::diagnose(&crate::doctor::DoctorOptions {
        config: a.config,
        robot: a.robot,
        camera: a.camera,
        out_dir: a.out,
    });
    println!("{report}");
    let failed = report.failed();
    anyhow::ensure!(
        failed == 0,
        "{failed} of {} checks failed (each with its fix above)",
        report.checks.len()
    );
    Ok(())
}

/// `eval`: lockstep episodes of one task, progress on stderr, the summary line.
fn eval(a: EvalArgs, show: Show) -> anyhow::Result<()> {
    use crate::eval::{eval, EvalOptions};
    let config = Config::load(&a.config)?;
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let s = eval(
        &EvalOptions {
            config,
            world: a.world,
            rig: a.calib,
            task: a.task,
            episodes: a.episodes,
            seed: a.seed,
            duration_s: a.duration,
            safety: !a.no_safety,
            out: a.out.clone(),
            threads,
            trace: a.trace,
            label: a.label,
        },
        &Progress::for_stderr(&format!("eval {}", a.task), show),
    )?;
    println!("{s}");
    let out = a.out.display();
    println!("written: {out}/summary.json, {out}/trajectories.svg");
    Ok(())
}

/// `record`: scripted demonstrations as a CSV, progress on stderr, the summary as JSON.
fn record(a: RecordArgs, show: Show) -> anyhow::Result<()> {
    use crate::demo::record::{record, RecordOptions};
    let config = Config::load(&a.config)?;
    let summary = record(
        &RecordOptions {
            task: a.task,
            world: a.world,
            rig: a.calib,
            episodes: a.episodes,
            seed: a.seed,
            duration_s: a.duration,
            out_csv: a.out,
            config,
            label: a.label,
            masks: a.masks,
        },
        &Progress::for_stderr(&format!("record {}", a.task), show),
    )?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

#[cfg(test)]
mod report_tests {
    use super::error_report;

    #[test]
    fn a_cause_the_message_already_ends_with_is_not_printed_twice() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        // The same text as message and as source: printed once.
        let e = anyhow::Error::new(io).context("cannot read x.csv: no such file");
        assert_eq!(error_report(&e), "error: cannot read x.csv: no such file\n");
        // A context that does not repeat its cause keeps the cause line.
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let e = anyhow::Error::new(io).context("loading the world");
        assert_eq!(
            error_report(&e),
            "error: loading the world\n  caused by: no such file\n"
        );
    }
}
