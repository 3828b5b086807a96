//! The workcell drawn to scale in two projections of the robot base frame
//! (top: x right, y up; side: x right, z up): the regions shaded by their
//! posterior, the arm from the measured joints, the wrist and tool with their
//! trails, and each camera's raw detections.

use leptos::prelude::*;
use nalgebra::{Point3, Vector3};
use tandem_shared::flow::cell::Region;
use tandem_shared::flow::itvt::Mode;
use tandem_shared::robot::ur5e::Ur5e;

use super::{fixed, posterior};
use crate::history::History;
use crate::link::Link;
use crate::palette::colour;

/// A view of the base frame onto an SVG: which two axes, and their extent.
#[derive(Clone, Copy)]
struct Projection {
    /// Axis indices (0 = x, 1 = y, 2 = z) drawn right and up.
    right: usize,
    up: usize,
    /// Visible ranges (m).
    right_range: (f64, f64),
    up_range: (f64, f64),
}

/// SVG units per metre.
const PX_PER_M: f64 = 400.0;

/// Half the side of the square drawn for a region without a box (m).
const POINT_REGION_HALF_M: f64 = 0.05;

impl Projection {
    const TOP: Projection = Projection { right: 0, up: 1, right_range: (-0.3, 1.0), up_range: (-0.7, 0.7) };
    const SIDE: Projection = Projection { right: 0, up: 2, right_range: (-0.3, 1.0), up_range: (-0.1, 1.0) };

    fn point(&self, p: &Point3<f64>) -> (f64, f64) {
        ((p[self.right] - self.right_range.0) * PX_PER_M, (self.up_range.1 - p[self.up]) * PX_PER_M)
    }

    fn view_box(&self) -> String {
        let w = (self.right_range.1 - self.right_range.0) * PX_PER_M;
        let h = (self.up_range.1 - self.up_range.0) * PX_PER_M;
        format!("0 0 {w:.0} {h:.0}")
    }

    fn polyline<'a>(&self, points: impl Iterator<Item = &'a Point3<f64>>) -> String {
        points.map(|p| self.point(p)).map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ")
    }

    /// The rectangle `(x, y, width, height)` that draws `region`: its box,
    /// or a small square around its centre when it has none.
    fn rect(&self, region: &Region) -> (f64, f64, f64, f64) {
        let half = region.half_size.unwrap_or_else(|| Vector3::repeat(POINT_REGION_HALF_M));
        // The corner at the low end of "right" and the high end of "up".
        let (x, y) = self.point(&(region.center + Vector3::new(-half.x, half.y, half.z)));
        (x, y, 2.0 * half[self.right] * PX_PER_M, 2.0 * half[self.up] * PX_PER_M)
    }
}

#[component]
pub fn WorkcellView(link: Link) -> impl IntoView {
    let mode = Memo::new(move |_| link.frame.with(|f| f.as_ref().map(|f| f.mode)));
    let class = move || format!("views mode-{}", mode.get().map_or("none", Mode::as_str));
    view! {
        <div class=class data-testid="workcell">
            <Projected link=link projection=Projection::TOP title="top (x right, y up)" />
            <Projected link=link projection=Projection::SIDE title="side (x right, z up)" />
            <div class="legend">
                <span class="wrist-key">"● wrist (fused)"</span>
                <span class="camera-key">"+ camera detections"</span>
                <span class="tool-key">"■ end-effector"</span>
                <span class="mode-key">{move || format!("mode: {}", mode.get().map_or("–", Mode::as_str))}</span>
            </div>
        </div>
    }
}

/// Trail points drawn as fading dots: the newest this many.
const TRAIL_DOTS: usize = 45;

#[component]
fn Projected(link: Link, projection: Projection, title: &'static str) -> impl IntoView {
    let p = projection;
    let (base_x, base_y) = p.point(&Point3::origin());
    let arm = move || {
        link.frame.with(|f| {
            f.as_ref().map_or_else(String::new, |f| {
                p.polyline(Ur5e::default().forward(&f.joints.position.into()).joint_positions().iter())
            })
        })
    };
    let newest = |points: &std::collections::VecDeque<(f64, Point3<f64>)>| {
        points.iter().rev().take(TRAIL_DOTS).rev().map(|(_, q)| *q).collect()
    };
    view! {
        <figure class="projection">
            <svg viewBox=p.view_box() class="cell">
                <g class="regions"><Regions link=link projection=p /></g>
                <circle class="base" cx=format!("{base_x:.1}") cy=format!("{base_y:.1}") r="12" />
                <polyline class="arm" points=arm />
                <g class="tool-trail"><Trail link=link projection=p points=move |h: &History| newest(&h.end_effector) /></g>
                <g class="wrist-trail"><Trail link=link projection=p points=move |h: &History| newest(&h.wrist) /></g>
                <g class="detections"><Detections link=link projection=p /></g>
                <Markers link=link projection=p />
            </svg>
            <figcaption>{title}</figcaption>
        </figure>
    }
}

/// The regions of the `hello`, each shaded by its posterior in the active tree.
#[component]
fn Regions(link: Link, projection: Projection) -> impl IntoView {
    let region = move |r: &Region| {
        let (x, y, w, h) = projection.rect(r);
        let name = r.name.clone();
        let label = name.clone();
        let opacity = move || {
            let q = link.frame.with(|f| f.as_ref().and_then(|f| posterior(f, &name)));
            format!("{:.3}", 0.1 + 0.8 * q.unwrap_or(0.0))
        };
        view! {
            <g class="region">
                <rect x=format!("{x:.1}") y=format!("{y:.1}") width=format!("{w:.1}")
                    height=format!("{h:.1}") fill=colour(&label) stroke=colour(&label) fill-opacity=opacity />
                <text x=format!("{:.1}", x + 3.0) y=format!("{:.1}", y + 14.0)>{label}</text>
            </g>
        }
    };
    move || link.hello.with(|h| h.as_ref().map(|h| h.workcell.regions.iter().map(region).collect_view()))
}

/// Points of the history as dots that fade with age.
#[component]
fn Trail(
    link: Link,
    projection: Projection,
    points: impl Fn(&History) -> Vec<Point3<f64>> + Send + Sync + 'static,
) -> impl IntoView {
    move || {
        let points = link.history.with(&points);
        let n = points.len();
        points
            .iter()
            .enumerate()
            .map(|(i, q)| {
                let (x, y) = projection.point(q);
                let opacity = format!("{:.2}", (i + 1) as f64 / n as f64);
                view! { <circle cx=format!("{x:.1}") cy=format!("{y:.1}") r="3" fill-opacity=opacity /> }
            })
            .collect_view()
    }
}

/// Each camera's raw detections of the current frame, as crosses.
#[component]
fn Detections(link: Link, projection: Projection) -> impl IntoView {
    move || {
        link.frame.with(|f| {
            let detections = f.as_ref().map(|f| f.detections.as_slice()).unwrap_or_default();
            detections
                .iter()
                .map(|d| {
                    let (x, y) = projection.point(&d.position);
                    let path = format!("M{:.1},{y:.1}h10M{x:.1},{:.1}v10", x - 5.0, y - 5.0);
                    view! { <path class=format!("detection camera-{}", d.camera) d=path /> }
                })
                .collect_view()
        })
    }
}

/// The tool (a square) and the fused wrist (a disc) of the current frame.
#[component]
fn Markers(link: Link, projection: Projection) -> impl IntoView {
    let wrist = move || link.frame.with(|f| f.as_ref().and_then(|f| f.wrist).map(|w| projection.point(&w)));
    let tool = move || link.frame.with(|f| f.as_ref().map(|f| projection.point(&f.end_effector)));
    view! {
        <Show when=move || tool().is_some()>
            <rect class="tool" x=move || fixed(tool().map(|t| t.0 - 7.0), 1)
                y=move || fixed(tool().map(|t| t.1 - 7.0), 1) width="14" height="14" />
        </Show>
        <Show when=move || wrist().is_some()>
            <circle class="wrist" cx=move || fixed(wrist().map(|w| w.0), 1)
                cy=move || fixed(wrist().map(|w| w.1), 1) r="9" />
        </Show>
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_top_view_puts_x_right_and_y_up_to_scale() {
        let top = Projection::TOP;
        assert_eq!(top.view_box(), "0 0 520 560");
        // The corner at the low end of x and the high end of y is the origin.
        assert_eq!(top.point(&Point3::new(-0.3, 0.7, 5.0)), (0.0, 0.0));
        let (x, y) = top.point(&Point3::new(0.2, -0.2, 0.0));
        assert!((x - 200.0).abs() < 1e-9 && (y - 360.0).abs() < 1e-9, "({x}, {y})");
        assert_eq!(
            top.polyline([Point3::new(-0.3, 0.7, 0.0), Point3::new(0.2, -0.2, 0.0)].iter()),
            "0.0,0.0 200.0,360.0"
        );
    }

    #[test]
    fn the_side_view_draws_height_up_and_a_region_as_its_box() {
        let side = Projection::SIDE;
        let (_, floor) = side.point(&Point3::new(0.0, 0.0, 0.0));
        let (_, higher) = side.point(&Point3::new(0.0, 0.0, 0.5));
        assert!(higher < floor, "z is up: SVG y grows downwards");
        let region =
            Region { half_size: Some(Vector3::new(0.06, 0.06, 0.02)), ..Region::new("0", Point3::new(0.5, 0.0, 0.1)) };
        let (x, y, w, h) = side.rect(&region);
        assert!((x - 0.74 * PX_PER_M).abs() < 1e-9 && (y - 0.88 * PX_PER_M).abs() < 1e-9, "({x}, {y})");
        assert!((w - 0.12 * PX_PER_M).abs() < 1e-9 && (h - 0.04 * PX_PER_M).abs() < 1e-9, "{w} x {h}");
        let point = Region { half_size: None, ..region };
        let (_, _, w, h) = Projection::TOP.rect(&point);
        assert_eq!((w, h), (2.0 * POINT_REGION_HALF_M * PX_PER_M, 2.0 * POINT_REGION_HALF_M * PX_PER_M));
    }
}
