//! The workcell drawn to scale in two projections of the robot base frame
//! (top: x right, y up; side: x right, z up): the regions shaded by their
//! posterior, the arm from the measured joints, the wrist and tool with their
//! trails, and each camera's raw detections. The geometry is
//! [`tandem_view::projection`].

use leptos::prelude::*;
use nalgebra::Point3;
use tandem_shared::flow::cell::Region;
use tandem_shared::flow::itvt::Mode;
use tandem_shared::robot::ur5e::Ur5e;
use tandem_view::history::History;
use tandem_view::projection::{Projection, Rect};

use super::{fixed, posterior};
use crate::link::Link;
use crate::palette::colour;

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
        let Rect { x, y, width: w, height: h } = projection.rect(r);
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
