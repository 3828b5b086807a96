//! The Study page's strip plots: each metric's valid trials, a strip per
//! system, and each participant's means linked across the strips
//! (`tandem_shared::protocol::tables::StripPlot`, made by the server),
//! onto a [`PLOT_W`] × [`PLOT_H`] SVG.
//!
//! A participant keeps one offset from the strip's centre in every strip
//! (their rank among the plot's participants), so that their points and
//! their line stay together, and two people's points do not hide each
//! other. The value axis spans the points, with 5 % room each side.

use tandem_shared::protocol::tables::StripPlot;

pub const PLOT_W: f64 = 360.0;
pub const PLOT_H: f64 = 200.0;
/// Room on the left for the value axis, and below for the strips' names.
pub const LEFT: f64 = 48.0;
pub const BOTTOM: f64 = 24.0;
const TOP: f64 = 8.0;

/// A plot laid out.
#[derive(Debug, Clone, PartialEq)]
pub struct StripLayout {
    /// Each strip's centre and name.
    pub strips: Vec<(f64, String)>,
    /// Each of the plot's points, in its order: where it is drawn.
    pub points: Vec<(f64, f64)>,
    /// Each participant's line, as an SVG `points` list of the strips
    /// where they have a mean, left to right.
    pub lines: Vec<(String, String)>,
    /// The value axis: (y, label) at its bottom, middle and top.
    pub ticks: Vec<(f64, String)>,
}

/// Lays `plot` out.
pub fn layout(plot: &StripPlot) -> StripLayout {
    let strip_w = (PLOT_W - LEFT) / plot.systems.len().max(1) as f64;
    let centre = |i: usize| LEFT + (i as f64 + 0.5) * strip_w;
    let n = plot.participants.len();
    // Offsets from the centre across half a strip, by participant rank.
    let offset = |participant: &str| {
        let rank = plot.participants.iter().position(|p| p.participant == participant).unwrap_or(0);
        if n < 2 { 0.0 } else { (rank as f64 / (n - 1) as f64 - 0.5) * strip_w * 0.5 }
    };
    let (lo, hi) =
        plot.points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.value), hi.max(p.value)));
    let (lo, hi) = match (lo.is_finite(), hi > lo) {
        (false, _) => (0.0, 1.0),
        (true, false) => (lo - 1.0, hi + 1.0),
        (true, true) => {
            let room = (hi - lo) * 0.05;
            (lo - room, hi + room)
        }
    };
    let y = |v: f64| TOP + (hi - v) / (hi - lo) * (PLOT_H - TOP - BOTTOM);
    let points = plot
        .points
        .iter()
        .map(|p| {
            let strip = plot.systems.iter().position(|s| *s == p.system).unwrap_or(0);
            (centre(strip) + offset(&p.participant), y(p.value))
        })
        .collect();
    let lines = plot
        .participants
        .iter()
        .map(|line| {
            let d = offset(&line.participant);
            let at: Vec<String> = line
                .means
                .iter()
                .enumerate()
                .filter_map(|(i, m)| m.map(|m| format!("{:.1},{:.1}", centre(i) + d, y(m))))
                .collect();
            (line.participant.clone(), at.join(" "))
        })
        .collect();
    let strips = plot.systems.iter().enumerate().map(|(i, s)| (centre(i), s.label().to_owned())).collect();
    let mid = (lo + hi) / 2.0;
    let ticks = [lo, mid, hi].into_iter().map(|v| (y(v), format!("{v:.2}"))).collect();
    StripLayout { strips, points, lines, ticks }
}

#[cfg(test)]
mod tests {
    use tandem_shared::protocol::tables::{ParticipantLine, StripPoint, TrialLink};
    use tandem_shared::robot::controller::System;

    use super::*;

    fn point(participant: &str, system: System, value: f64) -> StripPoint {
        StripPoint {
            participant: participant.into(),
            system,
            value,
            trial: TrialLink { file: "session-1".into(), start_s: 1.0 },
        }
    }

    #[test]
    fn points_sit_in_their_strip_higher_for_more_and_a_participant_keeps_one_offset() {
        let plot = StripPlot {
            metric: "completion_s".into(),
            label: "completion time (s)".into(),
            systems: vec![System::Coexistence, System::HitItvt],
            points: vec![
                point("P01", System::Coexistence, 10.0),
                point("P01", System::HitItvt, 20.0),
                point("P02", System::Coexistence, 30.0),
            ],
            participants: vec![
                ParticipantLine { participant: "P01".into(), means: vec![Some(10.0), Some(20.0)] },
                ParticipantLine { participant: "P02".into(), means: vec![Some(30.0), None] },
            ],
        };
        let laid = layout(&plot);
        let strip_w = (PLOT_W - LEFT) / 2.0;
        let [(x0, y0), (x1, y1), (x2, y2)] = laid.points[..] else { panic!("three points: {laid:?}") };
        assert!(x0 >= LEFT && x0 < LEFT + strip_w && x2 < LEFT + strip_w, "{laid:?}");
        assert!(x1 >= LEFT + strip_w && x1 <= PLOT_W, "{laid:?}");
        assert!(y2 < y1 && y1 < y0, "more is higher: {laid:?}");
        assert!(y2 >= TOP && y0 <= PLOT_H - BOTTOM, "inside the plot: {laid:?}");
        assert!((x1 - x0 - strip_w).abs() < 1e-9, "one offset in every strip: {laid:?}");
        assert_ne!(x0, x2, "two participants apart");
        assert_eq!(laid.lines[0].1, format!("{:.1},{:.1} {:.1},{:.1}", x0, y0, x1, y1));
        assert_eq!(laid.lines[1].1.split(' ').count(), 1, "a line only where a mean is");
        assert_eq!(laid.ticks.last().unwrap().1, "31.00", "5 % room above the highest");
    }

    #[test]
    fn one_value_or_none_still_lays_out() {
        let mut plot = StripPlot {
            metric: "m".into(),
            label: "m".into(),
            systems: vec![System::HitIt],
            points: vec![point("P01", System::HitIt, 2.0)],
            participants: vec![],
        };
        let laid = layout(&plot);
        assert!(laid.points[0].1.is_finite() && laid.ticks[0].1 == "1.00", "{laid:?}");
        plot.points.clear();
        assert!(layout(&plot).ticks.iter().all(|(y, _)| y.is_finite()));
    }
}
