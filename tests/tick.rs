//! One tick for every driver: the same recorded SIPs and camera frames, fed to the
//! real-time control thread (slots, a frame slot, the control loop on a clock that the test
//! moves) and to the lockstep driver (a plant that replays them), give bit-identical
//! command sequences — the learned vision set with the safety layer, built from one config.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use omnipilot::camera::grabber::frame_slot;
use omnipilot::camera::{Frame, FrameSource};
use omnipilot::clock::{Clock, SimClock};
use omnipilot::config::Config;
use omnipilot::motion::Command;
use omnipilot::omni::OmniRig;
use omnipilot::robot::odometry::Odometry;
use omnipilot::robot::packet::PacketReader;
use omnipilot::robot::sip::{Sip, SipFlags, SonarReading};
use omnipilot::robot::state::RobotState;
use omnipilot::runtime::control::{control_loop, ControlIo};
use omnipilot::runtime::lockstep::{Lockstep, Plant, Sensed};
use omnipilot::runtime::robot_io::apply_sip;
use omnipilot::runtime::robot_io::ControlCommand;
use omnipilot::runtime::tick::{camera_pipeline, ControlTick, TickParams};
use omnipilot::sim::body::{BodyMotion, RobotBody, SonarEcho};
use omnipilot::sim::camera::{shared_pose, SimCamera, SimCameraOptions};
use omnipilot::sim::emulator::raw_pose;
use omnipilot::sim::robot::{SimParams, SimRobot};
use omnipilot::sim::world::World;
use omnipilot::slot::latest_slot;

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Inputs of `n` ticks: the robot state each tick folded from a SIP (encoded to bytes and
/// parsed back, as the robot thread does) and the frame rendered at the true pose.
struct Recorded {
    states: Vec<RobotState>,
    frames: Vec<Frame>,
}

fn record(config: &Config, rig: &OmniRig, n: usize) -> Recorded {
    let world = Arc::new(World::load(root().join("worlds/course.toml")).unwrap());
    let start = world.starts()[0].pose;
    let mut robot = SimRobot::new(world.clone(), start, SimParams::default(), 5);
    let pose = Arc::new(std::sync::Mutex::new(start));
    let mut camera = SimCamera::new(
        rig,
        &world,
        shared_pose(pose.clone()),
        SimCameraOptions {
            noise_sigma: Some(2.0),
            seed: 9,
            ..SimCameraOptions::default()
        },
    )
    .unwrap();
    let (w, h) = camera.size_px();
    let (mut odometry, mut state) = (Odometry::new(), RobotState::default());
    let (mut reader, mut echoes) = (PacketReader::new(), Vec::<SonarEcho>::new());
    let period_s = config.control_period_s();
    let mut out = Recorded {
        states: Vec::new(),
        frames: Vec::new(),
    };
    for k in 0..n {
        let t_s = k as f64 * period_s;
        echoes.clear();
        robot.drain_sonar(&mut echoes);
        let (x_raw, y_raw, th_raw) = raw_pose(&robot.odometry());
        let (l, r) = robot.wheel_velocities_m_s();
        let mut sip = Sip {
            moving: true,
            x_raw,
            y_raw,
            th_raw,
            left_vel_mm_s: (l * 1000.0).round() as i16,
            right_vel_mm_s: (r * 1000.0).round() as i16,
            battery_dv: 125,
            flags: SipFlags {
                motors_enabled: true,
                ..SipFlags::default()
            },
            ..Sip::default()
        };
        for e in &echoes {
            sip.sonar.push(SonarReading {
                number: e.index,
                range_mm: (e.range_m * 1000.0).round() as u16,
            });
        }
        let bytes = sip.to_packet().to_frame();
        let mut parsed = None;
        reader.feed(&bytes, |p| parsed = Some(Sip::from_packet(&p).unwrap()));
        apply_sip(&mut state, &mut odometry, &parsed.expect("a SIP"), t_s);
        out.states.push(state);
        *pose.lock().unwrap() = robot.pose();
        let mut frame = Frame::new(w, h);
        camera.grab(&mut frame, t_s).unwrap();
        out.frames.push(frame);
        // A drive along the corridor with a slow weave, so the features and the state
        // change from tick to tick.
        robot.command(BodyMotion::Twist {
            v_m_s: 0.25,
            w_rad_s: 0.15 * (k as f64 * 0.2).sin(),
        });
        robot.advance(period_s);
    }
    out
}

/// The recorded inputs as a lockstep plant.
struct Replay<'a> {
    inputs: &'a Recorded,
    k: usize,
}

impl Plant for Replay<'_> {
    fn sense(&mut self, _t_s: f64, state: &mut RobotState) -> Sensed<'_> {
        *state = self.inputs.states[self.k];
        Sensed {
            frame: Some(&self.inputs.frames[self.k]),
            true_pose: None,
        }
    }
    fn act(&mut self, _command: &Command, _dt_s: f64) {
        self.k += 1;
    }
}

fn bits(c: &Command) -> (u64, u64) {
    (c.v_m_s.to_bits(), c.w_rad_s.to_bits())
}

#[test]
fn the_real_time_and_the_lockstep_driver_give_bit_identical_commands() {
    let config = Config::load(&root().join("models/learned.toml")).unwrap();
    let rig = OmniRig::load(&config.camera.calib).unwrap();
    const TICKS: usize = 60;
    let inputs = record(&config, &rig, TICKS);

    // The lockstep driver.
    let mut ls = Lockstep::with_plant(
        &config,
        Replay {
            inputs: &inputs,
            k: 0,
        },
        config.controller().unwrap(),
    )
    .with_pipeline(camera_pipeline(&rig).unwrap());
    let lockstep: Vec<Command> = (0..TICKS).map(|_| ls.step().safe.command).collect();

    // The real-time control thread, stepped by moving its clock.
    let clock = SimClock::new();
    let (mut state_w, state_r) = latest_slot(RobotState::default());
    let (cmd_w, mut cmd_r) = latest_slot(ControlCommand::STOP);
    let (w, h) = (inputs.frames[0].width_px, inputs.frames[0].height_px);
    let (mut frame_w, frame_r) = frame_slot(w, h);
    let period_s = config.control_period_s();
    state_w.publish(inputs.states[0], 0.0);
    frame_w.publish(&inputs.frames[0], 0.0);
    let stop = Arc::new(AtomicBool::new(false));
    let tick = ControlTick::new(
        TickParams::from_config(&config),
        Some(camera_pipeline(&rig).unwrap()),
        config.controller().unwrap(),
    );
    let thread = {
        let (clock, stop) = (Arc::new(clock.clone()) as Arc<dyn Clock>, stop.clone());
        let io = ControlIo {
            states: state_r,
            frames: Some(frame_r),
            tap: None,
            commands: cmd_w,
        };
        std::thread::spawn(move || control_loop(tick, clock, period_s, io, stop))
    };
    let mut real_time = Vec::new();
    for k in 0..TICKS {
        if k > 0 {
            state_w.publish(inputs.states[k], k as f64 * period_s);
            frame_w.publish(&inputs.frames[k], k as f64 * period_s);
            clock.set(k as f64 * period_s);
        }
        let deadline = Instant::now() + Duration::from_secs(20);
        let c = loop {
            let c = cmd_r.latest();
            if c.seq == k as u64 + 1 {
                break c;
            }
            assert!(Instant::now() < deadline, "tick {k} never came");
            std::thread::sleep(Duration::from_micros(200));
        };
        assert_eq!(c.stamp_s.to_bits(), (k as f64 * period_s).to_bits());
        real_time.push(c.value.command);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let stats = thread.join().unwrap();
    assert_eq!(stats.tick.ticks, TICKS as u64);
    assert_eq!(stats.tick.frames_perceived, TICKS as u64);

    for (k, (a, b)) in lockstep.iter().zip(&real_time).enumerate() {
        assert_eq!(
            bits(a),
            bits(b),
            "tick {k}: lockstep {a:?}, real time {b:?}"
        );
    }
    // The sequence is worth comparing: the learned set drives and turns on these frames.
    let moving = lockstep.iter().filter(|c| c.v_m_s > 0.05).count();
    let turning = lockstep.iter().filter(|c| c.w_rad_s.abs() > 0.01).count();
    assert!(
        moving > TICKS / 2,
        "{moving} of {TICKS} ticks drive: {lockstep:?}"
    );
    assert!(
        turning > TICKS / 4,
        "{turning} of {TICKS} ticks turn: {lockstep:?}"
    );
}
