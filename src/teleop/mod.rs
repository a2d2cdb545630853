//! Teleoperation inputs: how a teacher drives the robot to demonstrate (SPEC §5, thesis
//! ch. 4). Each input runs in its own thread and publishes the teacher's command into a
//! latest-value slot that the control tick reads instead of the behavior set; every
//! command still passes the safety layer.
//!
//! - `joystick`: an evdev joystick or gamepad on the robot PC, direct or turn-rate only,
//!   with a dead-man trigger.
//! - `input`: opening an evdev device (the `evdev` crate) with its axis ranges, and the
//!   seam through which the joystick and the wheel station read it.
//! - `remote`: a steering wheel and pedals at another PC (thesis §4.2.1): the station
//!   (`remote::station`, `omnipilot wheel`), the robot's command server and its line protocol
//!   (`remote::server`, `run --teleop remote:`), and the teacher's view (`remote::view`, the
//!   camera image with the sonar, MJPEG over HTTP).
//! - `gesture`: gesture steering from a body tracker's skeleton stream (UDP JSON, thesis
//!   §4.2.3): psi-pose calibration, the hands' line as the steering wheel, v by the
//!   teacher's distance.
//! - `web`: the browser teaching station (`run --teleop web`): the page with the omni and
//!   bird's-eye views, the sonar and the safety verdict, the wheel through the Gamepad
//!   API, one driver at a time, behind the token and a session cookie (cargo feature
//!   `live`).

pub mod gesture;
pub mod input;
pub mod joystick;
pub mod remote;
#[cfg(feature = "live")]
pub mod web;

use crate::decide::{Policy, PolicyInput};
use crate::motion::Command;
use crate::slot::SlotReader;

/// A streamed teleoperation command older than this stops the robot (s), whatever the
/// station's `timeout=` or the config's `safety.max_command_age_ms` allow: six periods of
/// a station sending every 50 ms, i.e. five lost lines in a row.
pub const MAX_STREAMED_COMMAND_AGE_S: f64 = 0.3;

/// The teacher's input as the control tick's policy: the newest command a teleop thread
/// published.
pub struct TeleopPolicy {
    commands: SlotReader<Command>,
    /// The input sends a stream of commands: each is issued when it arrived, it becomes a
    /// stop once older than [`MAX_STREAMED_COMMAND_AGE_S`], and the safety layer stops one
    /// older than its own age limit. Otherwise the input holds its last state until the
    /// next event (a joystick at rest), which is issued anew every tick.
    streamed: bool,
    issued_s: f64,
}

impl TeleopPolicy {
    /// A joystick: its state stands until the next event.
    pub fn held(commands: SlotReader<Command>) -> Self {
        Self {
            commands,
            streamed: false,
            issued_s: f64::NEG_INFINITY,
        }
    }

    /// A station sending a command every 50 ms: each command ages from its arrival.
    pub fn streamed(commands: SlotReader<Command>) -> Self {
        Self {
            streamed: true,
            ..Self::held(commands)
        }
    }

    /// The command at `now_s`: the newest published, or a stop if it is a streamed one
    /// older than [`MAX_STREAMED_COMMAND_AGE_S`].
    pub fn command_at(&mut self, now_s: f64) -> Command {
        let latest = self.commands.latest();
        self.issued_s = latest.stamp_s;
        if self.streamed && !(now_s - latest.stamp_s <= MAX_STREAMED_COMMAND_AGE_S) {
            return Command::STOP;
        }
        latest.value
    }
}

impl Policy for TeleopPolicy {
    fn command(&mut self, input: &PolicyInput) -> Command {
        self.command_at(input.t_s)
    }

    fn issued_s(&self, now_s: f64) -> f64 {
        if self.streamed {
            self.issued_s
        } else {
            now_s
        }
    }
}

/// A teleoperation input opened before the robot is: a joystick device or the listening
/// sockets of a steering-wheel station (and its view).
pub enum TeleopInput {
    Joystick(joystick::StickMapping, Box<dyn input::InputDevice>),
    Remote {
        spec: remote::RemoteSpec,
        /// The secret the station's first line and the view's URL must carry.
        token: String,
        commands: std::net::TcpListener,
        view: Option<std::net::TcpListener>,
    },
    Gesture {
        spec: gesture::GestureSpec,
        token: String,
        socket: std::net::UdpSocket,
    },
    #[cfg(feature = "live")]
    Web {
        spec: web::WebSpec,
        token: String,
        listener: std::net::TcpListener,
    },
}

impl TeleopInput {
    /// Parses `--teleop` (`joystick:…` or `remote:…`) and opens the device or the sockets,
    /// so that a wrong path or a taken port fails the run before anything moves. A
    /// `joystick` device given here is read instead of opening the one the text names.
    pub fn open(text: &str, joystick: Option<Box<dyn input::InputDevice>>) -> anyhow::Result<Self> {
        use anyhow::Context;
        if text == "web" || text.starts_with("web:") || text.starts_with("web,") {
            #[cfg(not(feature = "live"))]
            anyhow::bail!(
                "--teleop web: this omnipilot was built without the browser station: build \
                 with --features live"
            );
            #[cfg(feature = "live")]
            {
                let spec = web::WebSpec::parse(text).map_err(anyhow::Error::msg)?;
                let listener = std::net::TcpListener::bind(spec.listen).with_context(|| {
                    format!(
                        "listening for the browser teaching station on {}",
                        spec.listen
                    )
                })?;
                let (token, source) =
                    crate::secret::resolve(spec.token_file.as_deref(), true, None)?;
                eprintln!(
                    "teaching station: open http://{}/?token={} in a browser",
                    listener.local_addr()?,
                    source.shown(&token)
                );
                return Ok(TeleopInput::Web {
                    spec,
                    token,
                    listener,
                });
            }
        }
        if text == "gesture" || text.starts_with("gesture:") || text.starts_with("gesture,") {
            let spec = gesture::GestureSpec::parse(text).map_err(anyhow::Error::msg)?;
            let socket = std::net::UdpSocket::bind(spec.listen)
                .with_context(|| format!("listening for the gesture stream on {}", spec.listen))?;
            let (token, source) = crate::secret::resolve(spec.token_file.as_deref(), true, None)?;
            eprintln!(
                "gesture steering: send the skeleton as UDP JSON to {} with \"token\": \"{}\"",
                socket.local_addr()?,
                source.shown(&token)
            );
            return Ok(TeleopInput::Gesture {
                spec,
                token,
                socket,
            });
        }
        if text.starts_with("remote:") {
            let spec = remote::RemoteSpec::parse(text).map_err(anyhow::Error::msg)?;
            let commands = std::net::TcpListener::bind(spec.listen)
                .with_context(|| format!("listening for the teleop station on {}", spec.listen))?;
            let view = spec
                .view
                .map(|addr| {
                    std::net::TcpListener::bind(addr)
                        .with_context(|| format!("serving the teleop view on {addr}"))
                })
                .transpose()?;
            let (token, source) = crate::secret::resolve(spec.token_file.as_deref(), true, None)?;
            let shown = source.shown(&token);
            eprintln!(
                "teleop station: omnipilot wheel --connect {} --token-file FILE (the first \
                 line AUTH {shown})",
                spec.listen
            );
            if let Some(addr) = spec.view {
                eprintln!("teleop view: http://{addr}/?token={shown}");
            }
            return Ok(TeleopInput::Remote {
                spec,
                token,
                commands,
                view,
            });
        }
        let spec = joystick::TeleopSpec::parse(text).map_err(|e| {
            anyhow::anyhow!(
                "{e} (or remote:ADDR:PORT for a steering-wheel station, web for the browser \
                 station, gesture for a body tracker's stream)"
            )
        })?;
        let device = match joystick {
            Some(device) => device,
            None => {
                let device = input::open(&spec.device).context("opening the joystick")?;
                tracing::info!(device = %spec.device.display(), name = device.name(), "joystick opened");
                Box::new(device)
            }
        };
        let mapping = spec.resolve_for(&*device).map_err(anyhow::Error::msg)?;
        Ok(TeleopInput::Joystick(mapping, device))
    }

    /// Starts the input's threads (joystick reader or station server, and the view
    /// server). The returned handles are watched by the run for a panic but never joined:
    /// a blocking read on an idle device would hold the shutdown, and the process ends
    /// with the run.
    pub fn start(
        self,
        clock: &std::sync::Arc<dyn crate::clock::Clock>,
        stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
    ) -> std::io::Result<TeleopRun> {
        let (mut w, r) = crate::slot::latest_slot(Command::STOP);
        let report = std::sync::Arc::new(std::sync::Mutex::new(match &self {
            TeleopInput::Joystick(..) => TeleopReport::Joystick(Default::default()),
            TeleopInput::Remote { .. } => TeleopReport::Remote(Default::default()),
            TeleopInput::Gesture { .. } => TeleopReport::Gesture(Default::default()),
            #[cfg(feature = "live")]
            TeleopInput::Web { .. } => TeleopReport::Web(Default::default()),
        }));
        let mut threads = Vec::new();
        let mut view = None;
        let streamed = !matches!(self, TeleopInput::Joystick(..));
        #[cfg(feature = "live")]
        if matches!(self, TeleopInput::Web { .. }) {
            view = Some(std::sync::Arc::new(remote::ViewFeed::default()));
        }
        #[cfg(feature = "live")]
        let web_feed = view.clone();
        let input = match self {
            TeleopInput::Remote {
                spec,
                token,
                commands,
                view: Some(listener),
            } => {
                let feed = std::sync::Arc::new(remote::ViewFeed::default());
                let (f, stop, t) = (feed.clone(), stop.clone(), token.clone());
                threads.push(crate::threads::spawn_named("teleop-view", move || {
                    remote::serve_view(listener, f, t, stop)
                })?);
                view = Some(feed);
                TeleopInput::Remote {
                    spec,
                    token,
                    commands,
                    view: None,
                }
            }
            other => other,
        };
        let (clock, stop, out) = (clock.clone(), stop.clone(), report.clone());
        let set = move |r: TeleopReport| *out.lock().unwrap_or_else(|e| e.into_inner()) = r;
        threads.push(crate::threads::spawn_named(
            "teleop",
            move || match input {
                TeleopInput::Joystick(mapping, mut device) => {
                    let mut on_counts = |s: &joystick::TeleopStats| set(TeleopReport::Joystick(*s));
                    let stats = joystick::read_loop(
                        &mut *device,
                        &mapping,
                        &*clock,
                        &mut w,
                        &stop,
                        &mut on_counts,
                    );
                    tracing::info!(?stats, "joystick reader ended");
                }
                TeleopInput::Remote {
                    spec,
                    token,
                    commands,
                    ..
                } => {
                    // The server polls: it ends within 50 ms of the stop, with its counters.
                    let stats = remote::serve(commands, &spec, &token, &*clock, &mut w, &stop);
                    tracing::info!(?stats, "teleop station server ended");
                    set(TeleopReport::Remote(stats));
                }
                TeleopInput::Gesture {
                    spec,
                    token,
                    socket,
                } => {
                    let stats = gesture::serve(socket, &spec, &token, &*clock, &mut w, &stop);
                    tracing::info!(?stats, "gesture stream ended");
                    set(TeleopReport::Gesture(stats));
                }
                #[cfg(feature = "live")]
                TeleopInput::Web {
                    spec,
                    token,
                    listener,
                } => {
                    let feed = web_feed.expect("the web station's feed");
                    let mut on_counts = |s: web::WebStats| set(TeleopReport::Web(s));
                    let stats = web::serve(
                        listener,
                        &spec,
                        &token,
                        clock,
                        w,
                        feed,
                        stop,
                        &mut on_counts,
                    );
                    tracing::info!(?stats, "web teaching station ended");
                }
            },
        )?);
        let policy = if streamed {
            TeleopPolicy::streamed(r)
        } else {
            TeleopPolicy::held(r)
        };
        Ok(TeleopRun {
            policy,
            view,
            threads,
            report,
        })
    }
}

/// A started teleoperation: the policy the control tick reads, the view feed the run
/// fills (a station with `,view=`), the input's threads and its counters.
pub struct TeleopRun {
    pub policy: TeleopPolicy,
    pub view: Option<std::sync::Arc<remote::ViewFeed>>,
    pub threads: Vec<std::thread::JoinHandle<()>>,
    /// The input's counters, kept current while it runs (`summary.json`'s `teleop`).
    pub report: std::sync::Arc<std::sync::Mutex<TeleopReport>>,
}

/// What a teleoperation input counted.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TeleopReport {
    Joystick(joystick::TeleopStats),
    Remote(remote::RemoteStats),
    Gesture(gesture::GestureStats),
    #[cfg(feature = "live")]
    Web(web::WebStats),
}
