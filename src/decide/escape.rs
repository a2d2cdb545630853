//! The handover to the escape behavior: a learned set never lets the safety layer hold the
//! robot (issue 13). The robot is *blocked* when, for `blocked_after_s`, the safety layer
//! has cut the forward motion the set asked for (the tick's `held_s`), or the set itself
//! has commanded standing still while not homing (a behavior that froze). Then the learned
//! escape behavior (`Task::Escape`: the teacher stops and turns in place towards the freer
//! side until the way ahead is free) takes over:
//!
//! - it turns in place (v = 0) at its learned rate, at least [`MIN_TURN_FRACTION`] of the
//!   limit (a turn that creeps is no escape), always to the side it chose when it started:
//!   the sign of its learned ω then (left when 0), so noisy features cannot make it dither;
//! - once it has turned for its minimum time, its learned speed law says the teacher
//!   would drive on (v ≥ [`GO_FRACTION`] of v_max) and the safety layer would let it drive
//!   [`GO_CLEAR_M`] straight ahead (the speed law reads the camera's features, and a box
//!   the colour of the floor is free floor to them: it goes on only when the sonar agrees),
//!   it goes on with its own learned command for [`GO_S`] (held meanwhile: it turns again)
//!   and then hands back;
//! - a turn the safety layer holds for `blocked_after_s` (the body would sweep into
//!   something that side) turns the other way; held both ways (the rectangular body wedged
//!   in a gap), it backs straight up at [`REVERSE_V_M_S`] for [`REVERSE_S`] (the rear
//!   sonars and the safety layer guard that too), or, when that is held as well, creeps
//!   straight ahead as long, then turns again. Moving straight is not demonstrated by the
//!   teacher: it is this handover's fallback;
//! - blocked again within [`MEMORY_S`] of the last escape: the same side again, and the
//!   minimum time grows by [`MIN_TURN_S`] per repeat (up to [`MAX_MIN_TURN_S`]), so a
//!   robot that the behaviors steer back into the same corner turns further each time
//!   instead of looping.
//!
//! The safety layer still filters every command the escape gives (it lets a turn in place
//! through unless the sonar sees the body would sweep into something).

use super::learned::Proposal;
use crate::motion::Command;

/// An escape turns in place at least this fraction of the turn-rate limit.
pub const MIN_TURN_FRACTION: f64 = 0.5;
/// The escape hands back when its learned speed is at least this fraction of v_max.
pub const GO_FRACTION: f64 = 0.5;
/// … and the safety layer would let the robot drive this far straight ahead (m): travel
/// of its inflated footprint, whose front is 0.26 m ahead of the axle with the default
/// margin, so a lane ≈ 0.9 m long from the robot centre — between the escape teacher's
/// stop (lane free for less than 0.65 m) and go (1.2 m) thresholds. Not tuned.
pub const GO_CLEAR_M: f64 = 0.65;
/// Once free, the escape goes on with its own learned command this long before it hands
/// back (s), as its teacher drove on: the behaviors take over clear of the obstacle.
pub const GO_S: f64 = 1.5;
/// A blocked state this soon after the last escape repeats it (s).
pub const MEMORY_S: f64 = 10.0;
/// The first escape turns at least this long; each repeat within [`MEMORY_S`] this much
/// longer (s).
pub const MIN_TURN_S: f64 = 1.0;
/// Cap of the growing minimum turn time (s): 4 s at 22.5 °/s is 90°.
pub const MAX_MIN_TURN_S: f64 = 4.0;
/// Moving straight when the turn is held both ways (back, else ahead): speed (m/s) and
/// time (s).
pub const REVERSE_V_M_S: f64 = 0.1;
pub const REVERSE_S: f64 = 1.5;
/// A command slower than these is standing still (m/s, rad/s).
pub const STANDING_V_M_S: f64 = 0.02;
pub const STANDING_W_RAD_S: f64 = 0.05;

/// An escape in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Active {
    since_s: f64,
    /// +1 left, −1 right.
    sign: f64,
    min_turn_s: f64,
    repeat: u32,
    /// Turns held so far in this escape (each flips the side).
    held_turns: u32,
    /// Moving straight (backing up, or creeping ahead when the back is held too) until
    /// then (s) at that speed (m/s).
    straight: Option<(f64, f64)>,
    /// Free again: going on with the escape's own command until then (s).
    go_until_s: Option<f64>,
}

/// How the last escape ended.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ended {
    at_s: f64,
    sign: f64,
    repeat: u32,
}

/// The blocked-state detector and the escape's turn (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Handover {
    blocked_after_s: f64,
    standing_since_s: Option<f64>,
    active: Option<Active>,
    last: Option<Ended>,
    /// Escapes started (for reports).
    pub escapes: u64,
}

impl Handover {
    pub fn new(blocked_after_s: f64) -> Self {
        Self {
            blocked_after_s,
            standing_since_s: None,
            active: None,
            last: None,
            escapes: 0,
        }
    }

    /// Whether an escape drives now.
    pub fn active(&self) -> bool {
        self.active.is_some()
    }

    /// Forgets the blocked timers and ends an escape (the set stopped for stale features).
    pub fn reset(&mut self) {
        self.standing_since_s = None;
        self.active = None;
    }

    /// Notes the set's own command of this tick (`homing`: the set is homing, whose standing
    /// still at the goal is arrival, not a freeze).
    pub fn observe(&mut self, command: Proposal, homing: bool, t_s: f64) {
        let standing = !homing
            && command.v_m_s.abs() < STANDING_V_M_S
            && command.w_rad_s.abs() < STANDING_W_RAD_S;
        self.standing_since_s = if standing {
            self.standing_since_s.or(Some(t_s))
        } else {
            None
        };
    }

    /// The escape's command this tick, or `None` when the coordinated behaviors drive.
    /// `held_s`: how long the safety layer has held the set's forward motion;
    /// `clear_ahead_m`: how far it would let the robot drive straight ahead; `escape`: the
    /// escape behavior's proposal for this tick's features; `(v_max_m_s, w_max_rad_s)`: the
    /// limits its speed and turn are measured against.
    pub fn step(
        &mut self,
        t_s: f64,
        held_s: f64,
        clear_ahead_m: f64,
        escape: Proposal,
        (v_max_m_s, w_max_rad_s): (f64, f64),
    ) -> Option<Command> {
        if let Some(a) = self.active.as_mut() {
            if let Some(until_s) = a.go_until_s {
                if held_s > 0.0 {
                    // Held while going on: turn again, to the same side.
                    a.go_until_s = None;
                    a.since_s = t_s;
                } else if t_s >= until_s {
                    self.hand_back(t_s);
                    return None;
                } else {
                    return Some(learned(escape));
                }
            }
            // Held only counts from the start of the present phase (turn or back-up).
            let held_here_s = held_s.min(t_s - a.since_s);
            let straight = |v_m_s: f64| Command {
                v_m_s,
                w_rad_s: 0.0,
            };
            if let Some((until_s, v_m_s)) = a.straight {
                let held = held_here_s >= self.blocked_after_s;
                if t_s < until_s && !held {
                    return Some(straight(v_m_s));
                }
                a.straight = None;
                a.since_s = t_s;
                if held && v_m_s < 0.0 {
                    a.straight = Some((t_s + REVERSE_S, REVERSE_V_M_S));
                    return Some(straight(REVERSE_V_M_S));
                }
            } else if held_here_s >= self.blocked_after_s {
                a.held_turns += 1;
                a.sign = -a.sign;
                a.since_s = t_s;
                if a.held_turns % 2 == 0 {
                    a.straight = Some((t_s + REVERSE_S, -REVERSE_V_M_S));
                    return Some(straight(-REVERSE_V_M_S));
                }
            }
            let a = *a;
            let turned_enough = t_s - a.since_s >= a.min_turn_s;
            let free = escape.v_m_s >= GO_FRACTION * v_max_m_s && clear_ahead_m >= GO_CLEAR_M;
            if turned_enough && free {
                if let Some(x) = self.active.as_mut() {
                    x.go_until_s = Some(t_s + GO_S);
                }
                return Some(learned(escape));
            }
        } else {
            let standing_s = self.standing_since_s.map_or(0.0, |s| t_s - s);
            if held_s.max(standing_s) < self.blocked_after_s {
                return None;
            }
            let (sign, repeat) = match self.last {
                Some(e) if t_s - e.at_s <= MEMORY_S => (e.sign, e.repeat + 1),
                _ => (if escape.w_rad_s < 0.0 { -1.0 } else { 1.0 }, 0),
            };
            self.escapes += 1;
            self.active = Some(Active {
                since_s: t_s,
                sign,
                min_turn_s: (MIN_TURN_S * f64::from(repeat + 1)).min(MAX_MIN_TURN_S),
                repeat,
                held_turns: 0,
                straight: None,
                go_until_s: None,
            });
        }
        let a = self.active.expect("set above");
        let rate = escape
            .w_rad_s
            .abs()
            .clamp(MIN_TURN_FRACTION * w_max_rad_s, w_max_rad_s);
        Some(Command {
            v_m_s: 0.0,
            w_rad_s: a.sign * rate,
        })
    }

    /// Ends the escape in progress (it has gone on for its time): the coordinated behaviors
    /// drive again.
    fn hand_back(&mut self, t_s: f64) {
        if let Some(a) = self.active.take() {
            self.standing_since_s = None;
            self.last = Some(Ended {
                at_s: t_s,
                sign: a.sign,
                repeat: a.repeat,
            });
        }
    }
}

/// The escape behavior's own command (going on, as the teacher did once free).
fn learned(p: Proposal) -> Command {
    Command {
        v_m_s: p.v_m_s,
        w_rad_s: p.w_rad_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const V_MAX: f64 = 0.4;
    const W_MAX: f64 = 0.8;
    const LIMITS: (f64, f64) = (V_MAX, W_MAX);
    /// Nothing within the safety layer's view ahead.
    const FAR: f64 = f64::INFINITY;

    fn blocked_proposal(w: f64) -> Proposal {
        Proposal {
            v_m_s: 0.0,
            w_rad_s: w,
        }
    }

    fn free_proposal() -> Proposal {
        Proposal {
            v_m_s: 0.3,
            w_rad_s: 0.0,
        }
    }

    #[test]
    fn a_held_robot_escapes_after_the_delay_to_the_side_it_chose_and_hands_back_when_free() {
        let mut h = Handover::new(1.0);
        // Held 0.9 s: not yet.
        assert_eq!(h.step(0.9, 0.9, FAR, blocked_proposal(-0.2), LIMITS), None);
        // Held 1.0 s: the escape starts to the right (its ω < 0), at least half the limit.
        let c = h
            .step(1.0, 1.0, FAR, blocked_proposal(-0.2), LIMITS)
            .unwrap();
        assert_eq!(c.v_m_s, 0.0);
        assert!(
            (c.w_rad_s + MIN_TURN_FRACTION * W_MAX).abs() < 1e-12,
            "{c:?}"
        );
        // The network's ω flips sign: the escape keeps turning right, at the learned rate.
        let c = h
            .step(1.1, 0.0, FAR, blocked_proposal(0.7), LIMITS)
            .unwrap();
        assert!((c.w_rad_s + 0.7).abs() < 1e-12, "{c:?}");
        // Free before the minimum turn time: keeps turning.
        assert!(h.step(1.5, 0.0, FAR, free_proposal(), LIMITS).is_some());
        // Free after it: goes on with its own command for GO_S, then hands back.
        let go = Some(learned(free_proposal()));
        assert_eq!(h.step(2.0, 0.0, FAR, free_proposal(), LIMITS), go);
        assert_eq!(
            h.step(2.0 + GO_S - 0.1, 0.0, FAR, free_proposal(), LIMITS),
            go
        );
        assert_eq!(
            h.step(2.0 + GO_S + 0.1, 0.0, FAR, free_proposal(), LIMITS),
            None
        );
        assert!(!h.active());
        assert_eq!(h.escapes, 1);
        // Held while going on: it turns again, to the same side.
        let mut h = Handover::new(1.0);
        assert!(
            h.step(1.0, 1.0, FAR, blocked_proposal(0.3), LIMITS)
                .unwrap()
                .w_rad_s
                > 0.0
        );
        assert_eq!(h.step(2.1, 0.0, FAR, free_proposal(), LIMITS), go);
        let c = h.step(2.2, 0.1, FAR, free_proposal(), LIMITS).unwrap();
        assert_eq!(c.v_m_s, 0.0);
        assert!(c.w_rad_s > 0.0, "{c:?}");
    }

    #[test]
    fn the_escape_goes_on_only_when_the_safety_layer_sees_the_way_ahead_free() {
        // The camera's features say free (a box the colour of the floor), the sonar says a
        // box 0.3 m ahead: the escape keeps turning, past its minimum time, until the
        // safety layer would let it drive GO_CLEAR_M straight ahead.
        let mut h = Handover::new(1.0);
        let start = h
            .step(1.0, 1.0, 0.3, blocked_proposal(0.3), LIMITS)
            .unwrap();
        assert!(start.w_rad_s > 0.0 && start.v_m_s == 0.0, "{start:?}");
        for k in 1..=40 {
            let t = 1.0 + 0.1 * f64::from(k);
            let c = h.step(t, 0.0, 0.3, free_proposal(), LIMITS).unwrap();
            assert_eq!(c, start, "t = {t}: still turning the same way");
        }
        let just_short = GO_CLEAR_M - 0.01;
        let c = h.step(5.1, 0.0, just_short, free_proposal(), LIMITS);
        assert_eq!(c, Some(start), "{just_short} m is not free enough");
        let go = Some(learned(free_proposal()));
        assert_eq!(h.step(5.2, 0.0, GO_CLEAR_M, free_proposal(), LIMITS), go);
    }

    #[test]
    fn a_set_that_freezes_escapes_but_one_that_arrived_home_does_not() {
        let stop = Proposal::default();
        let mut h = Handover::new(1.0);
        for i in 0..=10 {
            let t = 0.1 * i as f64;
            h.observe(stop, true, t);
            assert_eq!(h.step(t, 0.0, FAR, blocked_proposal(0.1), LIMITS), None);
        }
        let mut h = Handover::new(1.0);
        let mut started = None;
        for i in 0..=12 {
            let t = 0.1 * i as f64;
            if h.step(t, 0.0, FAR, blocked_proposal(0.1), LIMITS).is_some() {
                started.get_or_insert(t);
            }
            h.observe(stop, false, t);
        }
        // Standing since t = 0 (observed after the tick's step): blocked at 1.0 s + a tick.
        let t = started.expect("escaped");
        assert!((1.0..=1.1 + 1e-9).contains(&t), "{t}");
        assert_eq!(
            h.step(1.3, 0.0, FAR, blocked_proposal(0.1), LIMITS)
                .unwrap()
                .w_rad_s,
            0.4
        );
    }

    #[test]
    fn repeats_turn_the_same_way_and_longer_until_the_memory_lapses() {
        let mut h = Handover::new(1.0);
        let start =
            |h: &mut Handover, t: f64, w: f64| h.step(t, 1.0, FAR, blocked_proposal(w), LIMITS);
        // Turned for its minimum time, then going on for GO_S: within a tick of that.
        let ends_after = |h: &mut Handover, t0: f64, turn_s: f64| {
            // First tick at which a free view hands back.
            let end = (1..100)
                .map(|i| t0 + 0.1 * i as f64)
                .find(|&t| h.step(t, 0.0, FAR, free_proposal(), LIMITS).is_none())
                .unwrap()
                - t0;
            assert!(
                (end - (turn_s + GO_S)).abs() <= 0.1 + 1e-9,
                "{end} after {t0}"
            );
        };
        assert!(start(&mut h, 0.0, 0.3).unwrap().w_rad_s > 0.0);
        ends_after(&mut h, 0.0, 1.0);
        // Blocked again 3 s later with the network now saying right: left again, 2 s.
        let c = start(&mut h, 5.5, -0.3).unwrap();
        assert!(c.w_rad_s > 0.0, "{c:?}");
        ends_after(&mut h, 5.5, 2.0);
        // After the memory lapsed (it ended at 9.0): the network's side, 1 s again.
        let t = 9.0 + MEMORY_S + 0.5;
        let c = start(&mut h, t, -0.3).unwrap();
        assert!(c.w_rad_s < 0.0, "{c:?}");
        ends_after(&mut h, t, 1.0);
        assert_eq!(h.escapes, 3);
    }

    #[test]
    fn a_turn_held_both_ways_backs_up_then_creeps_ahead_then_turns_again() {
        let mut h = Handover::new(1.0);
        let held = |h: &mut Handover, t: f64, held_s: f64| {
            h.step(t, held_s, FAR, blocked_proposal(0.3), LIMITS)
                .unwrap()
        };
        // Starts turning left at t = 1 (held 1 s asking forward).
        assert!(held(&mut h, 1.0, 1.0).w_rad_s > 0.0);
        // The left turn is held from t = 1.1: at 2.1 it turns right.
        let mut t = 1.1;
        while t < 2.05 {
            assert!(held(&mut h, t, t - 1.1).w_rad_s > 0.0, "{t}");
            t += 0.1;
        }
        assert!(held(&mut h, 2.1, 1.0).w_rad_s < 0.0);
        // Held the other way too (held time keeps counting, but only this turn's second
        // counts): at 3.1 it backs up.
        assert!(held(&mut h, 2.6, 1.5).w_rad_s < 0.0);
        let c = held(&mut h, 3.1, 2.0);
        assert_eq!((c.v_m_s, c.w_rad_s), (-REVERSE_V_M_S, 0.0));
        // The back-up is held too: after a second of it (and a little: 4.1 − 3.1 < 1 in
        // floating point), ahead.
        assert_eq!(held(&mut h, 3.6, 2.5).v_m_s, -REVERSE_V_M_S);
        let c = held(&mut h, 4.15, 3.05);
        assert_eq!((c.v_m_s, c.w_rad_s), (REVERSE_V_M_S, 0.0));
        // Ahead passes for its whole time, then it turns again, to the side it chose first.
        assert_eq!(
            h.step(5.0, 0.0, FAR, blocked_proposal(0.3), LIMITS)
                .unwrap()
                .v_m_s,
            REVERSE_V_M_S
        );
        let c = h
            .step(5.7, 0.0, FAR, blocked_proposal(0.3), LIMITS)
            .unwrap();
        assert_eq!(c.v_m_s, 0.0);
        assert!(c.w_rad_s > 0.0, "{c:?}");
    }
}
