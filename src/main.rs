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
    /// ARCOS path. Writes OUT/trajectory.svg and OUT/summary.json.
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
    /// Check behavior-set configs and report the first error in each.
    CheckConfig {
        /// Config files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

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
            };
            let s = omnipilot::runtime::run::run(&config, &opts)?;
            println!(
                "{}: {:.1} s, {:.2} m driven, min clearance {:.3} m ({}), {} collisions, {} packets dropped, max command gap {:.0} ms",
                s.behavior, s.duration_s, s.distance_m, s.min_clearance_m, s.clearance_source, s.collisions, s.packets_dropped, s.max_command_gap_ms
            );
            println!(
                "report: {}/trajectory.svg, {}/summary.json",
                out.display(),
                out.display()
            );
            Ok(())
        }
        Cmd::Sim {
            world,
            listen,
            start,
            seed,
        } => omnipilot::sim::serve::serve_tcp(&world, &listen, start.as_deref(), seed),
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
