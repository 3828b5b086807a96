//! Where a position hold holds the arm: the one rule for the real cell's
//! holds ([`RealCell`](crate::robot::real_cell::RealCell)) and for the ROS
//! node's watchdog, which publishes a hold itself when the control thread
//! falls silent.
//!
//! The rule, and why:
//! - **A hold begins at the last target sent** ([`hold_anchor`]), where the
//!   arm was already going: at most two control periods ahead of its
//!   measured position. It never sends a moving arm back to its measured
//!   position, which lags the arm by the servo's round trip: turning back
//!   is a longer motion than stopping, and a change of direction. With no
//!   target yet, it holds the measured position.
//! - **A hold keeps its anchor** ([`hold_target`]). Re-anchored on any
//!   measurement a few millimetres off, a hold would chase the arm for as
//!   long as the latency lasts: the arm, still moving when the hold
//!   begins, is that far from the anchor for a moment whenever the servo's
//!   round trip times its speed exceeds it (3 ms at the UR5e's 180°/s per
//!   10 mrad); the target jumps to where the arm was, the arm turns, and so
//!   on back and forth.
//! - **The anchor moves to the arm only** when the arm has come to rest
//!   elsewhere ([`Rest`]: within [`REST_RAD`] for [`REST_S`], so the new
//!   anchor moves nothing), or when something else has moved it beyond
//!   [`HOLD_DISPLACED_RAD`] (someone pushing it: the hold follows rather
//!   than pull it back at speed).
//! - **While the robot itself stops the arm** (a protective stop, its
//!   program or its mode), the robot ignores commands and brakes; the
//!   target then follows the measured arm, so that nothing moves when that
//!   stop ends. While the joint states are stale, the target keeps its
//!   place: never back to a stale measurement. (The cell applies these
//!   two; the functions here are the rest of the rule.)

use crate::robot::ur5e::Joints;

/// While held, an arm further than this from the hold's target (any joint)
/// has been moved by something else, at rest or not: the target moves to it
/// at once, rather than pull it back at speed (rad; about 5 cm at the tool).
/// A hold's own motion never takes the arm this far: its last target leads
/// the arm by two periods, and what the arm covers at the UR5e's 180°/s in
/// a servo round trip stays under this up to 30 ms.
pub const HOLD_DISPLACED_RAD: f64 = 0.1;

/// Measured joints that stay within this of the first of them (any joint,
/// rad; about 0.5 mm at the tool, far above a UR's encoder noise)...
pub const REST_RAD: f64 = 1e-3;

/// ...for this long (s) are an arm at rest.
pub const REST_S: f64 = 0.1;

/// Whether the measured arm is at rest: its joint states of the last
/// [`REST_S`] stayed within [`REST_RAD`] of each other. Fed with each
/// measurement and its arrival time, so that a stream that stops is not
/// taken for an arm that stopped.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rest {
    /// The first measurement within [`REST_RAD`] of all that followed it.
    since: Option<StillSince>,
    /// When the newest measurement arrived (s).
    newest_t: f64,
}

/// The first of a run of still measurements: when it arrived, and where.
#[derive(Clone, Copy, Debug, PartialEq)]
struct StillSince {
    t: f64,
    q: Joints,
}

impl Rest {
    /// Takes a joint state `q` that arrived at `t` (s).
    pub fn measured(&mut self, t: f64, q: &Joints) {
        self.newest_t = t;
        if !self.since.is_some_and(|first| (q - first.q).amax() <= REST_RAD) {
            self.since = Some(StillSince { t, q: *q });
        }
    }

    /// Whether the measurements of the last [`REST_S`] all kept still.
    pub fn at_rest(&self) -> bool {
        self.since.is_some_and(|first| self.newest_t - first.t >= REST_S)
    }
}

/// Where a hold that begins now holds the arm: the last target sent, or
/// with none yet the measured position `q` (see the module doc).
pub fn hold_anchor(last_target: Option<Joints>, q: &Joints) -> Joints {
    last_target.unwrap_or(*q)
}

/// The target of a hold while it lasts, given its `anchor` and the newest
/// measured position `q`: the anchor, unless the arm has come to rest
/// elsewhere or has been moved beyond [`HOLD_DISPLACED_RAD`] (see the
/// module doc).
pub fn hold_target(anchor: Joints, q: &Joints, rest: &Rest) -> Joints {
    let away = (q - anchor).amax();
    if away > HOLD_DISPLACED_RAD || (away > REST_RAD && rest.at_rest()) { *q } else { anchor }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q(first_joint: f64) -> Joints {
        Joints::from_row_slice(&[first_joint, -1.4, 1.6, -1.77, -1.57, 0.0])
    }

    #[test]
    fn an_arm_is_at_rest_only_after_keeping_still_for_rest_s() {
        let mut rest = Rest::default();
        assert!(!rest.at_rest(), "nothing measured yet");
        rest.measured(0.0, &q(0.0));
        rest.measured(REST_S * 0.5, &q(REST_RAD * 0.5));
        assert!(!rest.at_rest());
        rest.measured(REST_S, &q(REST_RAD * 0.9));
        assert!(rest.at_rest());
        rest.measured(REST_S * 1.5, &q(REST_RAD * 2.0));
        assert!(!rest.at_rest(), "a move starts the run again");
    }

    #[test]
    fn a_hold_keeps_its_anchor_until_the_arm_rests_elsewhere_or_is_pushed_far() {
        let anchor = q(0.0);
        let moving = Rest::default();
        let near = q(0.01);
        assert_eq!(hold_target(anchor, &near, &moving), anchor, "no chase of a lagging measurement");
        let mut still = Rest::default();
        still.measured(0.0, &near);
        still.measured(REST_S, &near);
        assert_eq!(hold_target(anchor, &near, &still), near, "an arm at rest elsewhere is held where it stands");
        let pushed = q(HOLD_DISPLACED_RAD * 1.5);
        assert_eq!(hold_target(anchor, &pushed, &moving), pushed, "a pushed arm is followed, not pulled back");
        assert_eq!(hold_anchor(Some(anchor), &near), anchor);
        assert_eq!(hold_anchor(None, &near), near);
    }
}
