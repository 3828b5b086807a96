//! The replay timeline's geometry: the session's span onto
//! [0, [`TIMELINE_W`]] SVG units, and the mode lanes drawn on it.

use tandem_shared::flow::itvt::Mode;

pub const TIMELINE_W: f64 = 1000.0;

/// The timeline's geometry: the session's span onto [0, `TIMELINE_W`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scale {
    start_ns: u64,
    end_ns: u64,
}

impl Scale {
    /// The span from `start_ns` to `end_ns`, at least a nanosecond long.
    pub fn new(start_ns: u64, end_ns: u64) -> Scale {
        Scale { start_ns, end_ns: end_ns.max(start_ns + 1) }
    }

    /// Where session time `s` lies, clamped to the timeline.
    pub fn x_of_s(self, s: f64) -> f64 {
        let span = (self.end_ns - self.start_ns) as f64;
        ((s * 1e9 - self.start_ns as f64) / span * TIMELINE_W).clamp(0.0, TIMELINE_W)
    }

    /// The session time (ns) at a `fraction` of the timeline's width.
    pub fn ns_at(self, fraction: f64) -> u64 {
        self.start_ns + ((self.end_ns - self.start_ns) as f64 * fraction.clamp(0.0, 1.0)) as u64
    }

    /// One path of a lane at height `y`: a 14-unit-high bar for each span of
    /// `modes` (each from its time to the next's, the last to `end_s`) in
    /// mode `wanted`, at least half a unit wide so that a short one shows.
    pub fn lane(self, modes: &[(f64, Mode)], end_s: f64, y: f64, wanted: Mode) -> String {
        let mut d = String::new();
        for (i, (from, mode)) in modes.iter().enumerate() {
            if *mode == wanted {
                let to = modes.get(i + 1).map_or(end_s, |m| m.0);
                let (x0, x1) = (self.x_of_s(*from), self.x_of_s(to));
                let width = (x1 - x0).max(0.5);
                d.push_str(&format!("M{x0:.1},{y}h{width:.1}v14h{:.1}z", -width));
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_maps_the_session_onto_the_timeline_and_back() {
        let scale = Scale::new(10_000_000_000, 20_000_000_000);
        assert_eq!(scale.x_of_s(10.0), 0.0);
        assert_eq!(scale.x_of_s(15.0), TIMELINE_W / 2.0);
        assert_eq!(scale.x_of_s(25.0), TIMELINE_W, "clamped at the end");
        assert_eq!(scale.x_of_s(0.0), 0.0, "clamped at the start");
        assert_eq!(scale.ns_at(0.25), 12_500_000_000);
        assert_eq!(scale.ns_at(-1.0), 10_000_000_000);
        assert_eq!(scale.ns_at(2.0), 20_000_000_000);
        assert_eq!(Scale::new(5, 5).x_of_s(1.0), TIMELINE_W, "an empty session is a nanosecond long");
    }

    #[test]
    fn a_lane_draws_each_span_of_its_mode_and_a_short_one_still_shows() {
        let scale = Scale::new(0, 10_000_000_000);
        let modes = [(0.0, Mode::Coexistence), (5.0, Mode::Approach), (5.001, Mode::Coexistence)];
        assert_eq!(
            scale.lane(&modes, 10.0, 4.0, Mode::Coexistence),
            "M0.0,4h500.0v14h-500.0zM500.1,4h499.9v14h-499.9z"
        );
        assert_eq!(scale.lane(&modes, 10.0, 22.0, Mode::Approach), "M500.0,22h0.5v14h-0.5z");
        assert_eq!(scale.lane(&modes, 10.0, 4.0, Mode::Guidance), "");
    }
}
