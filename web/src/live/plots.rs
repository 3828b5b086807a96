//! The two time plots of the live page: the ribbons of the most likely
//! intention per layer (with the simulated truth under them) and the force at
//! the tool with its contact and release thresholds.

use leptos::prelude::*;
use tandem_view::history::{Beliefs, WINDOW_S, leaf_names};

use super::fixed;
use crate::link::Link;
use crate::palette::colour;

/// Runs of equal values as (start t, end t, value).
fn runs(beliefs: &[&Beliefs], pick: Pick) -> Vec<(f64, f64, String)> {
    let mut out: Vec<(f64, f64, String)> = Vec::new();
    for (i, b) in beliefs.iter().enumerate() {
        let end = beliefs.get(i + 1).map_or(b.t, |n| n.t);
        match (pick(b), out.last_mut()) {
            (Some(v), Some(last)) if last.2 == *v && (last.1 - b.t).abs() < 1e-9 => last.1 = end,
            (Some(v), _) => out.push((b.t, end, v.clone())),
            (None, _) => {}
        }
    }
    out
}

const RIBBON_W: f64 = 900.0;

/// Which belief of a frame a ribbon shows.
type Pick = fn(&Beliefs) -> &Option<String>;
/// A ribbon: its label, the tracked belief, and the truth under it.
type Layer = (&'static str, Pick, Pick);

#[component]
pub fn Ribbons(link: Link) -> impl IntoView {
    let rows: [Layer; 3] = [
        ("task", |b| &b.task, |b| &b.truth_task),
        ("interaction", |b| &b.interaction, |b| &b.truth_interaction),
        ("verification", |b| &b.verification, |b| &b.truth_verification),
    ];
    let simulated = move || link.hello.with(|h| h.as_ref().is_some_and(|h| h.simulated));
    let row = move |(label, tracked, truth): Layer, y: f64| {
        let bars = move |pick: Pick, y: f64, h: f64| {
            move || {
                link.history.with(|history| {
                    let beliefs: Vec<&Beliefs> = history.beliefs.iter().collect();
                    let now = beliefs.last().map_or(0.0, |b| b.t);
                    let x = |t: f64| RIBBON_W * (1.0 - (now - t) / WINDOW_S);
                    runs(&beliefs, pick)
                        .into_iter()
                        .map(|(a, b, v)| {
                            let title = v.clone();
                            view! {
                                <rect x=format!("{:.1}", x(a)) y=format!("{y}") width=format!("{:.1}", (x(b) - x(a)).max(0.5))
                                    height=format!("{h}") fill=colour(&v)><title>{title}</title></rect>
                            }
                        })
                        .collect_view()
                })
            }
        };
        view! {
            <g class="ribbon">
                <text x="0" y=format!("{}", y + 14.0) class="label">{label}</text>
                <g transform="translate(100,0)">
                    {bars(tracked, y, 18.0)}
                    <Show when=simulated><g class="truth">{bars(truth, y + 20.0, 8.0)}</g></Show>
                </g>
            </g>
        }
    };
    // A legend per ribbon, from the trees: the task layer's leaves, the
    // interaction layer's IT branches, the verification layer's VT ones.
    let legend = move |layer: usize| {
        let names = link.hello.with(|h| {
            h.as_ref().map_or_else(Vec::new, |h| match layer {
                0 => leaf_names(&h.trees.it),
                1 => h.trees.it.children.iter().map(|c| c.name.clone()).collect(),
                _ => h.trees.vt.children.iter().map(|c| c.name.clone()).collect(),
            })
        });
        names
            .into_iter()
            .map(|n| view! { <span class="swatch" style:background=colour(&n)></span><span class="key">{n}</span> })
            .collect_view()
    };
    view! {
        <svg viewBox=format!("0 0 {} 100", RIBBON_W + 100.0) class="ribbons" data-testid="ribbons">
            {rows.into_iter().enumerate().map(|(i, r)| row(r, i as f64 * 33.0)).collect_view()}
        </svg>
        <div class="ribbon-legends" data-testid="ribbon-legends">
            {rows.iter().enumerate().map(|(i, (label, _, _))| view! {
                <p class="legend" data-layer=*label><span class="layer">{*label}</span>{move || legend(i)}</p>
            }).collect_view()}
            <Show when=simulated><p class="legend">"thin bars: the simulated human's truth"</p></Show>
        </div>
    }
}

// -------------------------------------------------------------------- force

const FORCE_W: f64 = 900.0;
const FORCE_H: f64 = 160.0;
/// The plot's columns: each shows the highest force within it.
const FORCE_BINS: usize = 450;

#[component]
pub fn ForcePlot(link: Link) -> impl IntoView {
    let top = move || {
        let contact = link.hello.with(|h| h.as_ref().map_or(20.0, |h| h.thresholds.contact_force_n));
        (contact * 1.5).max(link.history.with(|h| h.forces.iter().map(|f| f.force_n).fold(0.0, f64::max)) * 1.1)
    };
    let y = move |force: f64, top: f64| FORCE_H * (1.0 - force / top);
    let line = move || {
        let top = top();
        link.history.with(|h| {
            let now = h.forces.back().map_or(0.0, |f| f.t);
            let mut bins = vec![None::<f64>; FORCE_BINS];
            for f in &h.forces {
                let i = ((1.0 - (now - f.t) / WINDOW_S) * (FORCE_BINS - 1) as f64).round();
                if (0.0..FORCE_BINS as f64).contains(&i) {
                    let bin = &mut bins[i as usize];
                    *bin = Some(bin.map_or(f.force_n, |b: f64| b.max(f.force_n)));
                }
            }
            bins.iter()
                .enumerate()
                .filter_map(|(i, b)| {
                    b.map(|b| format!("{:.1},{:.1}", i as f64 * FORCE_W / FORCE_BINS as f64, y(b, top)))
                })
                .collect::<Vec<_>>()
                .join(" ")
        })
    };
    let threshold = move |pick: fn(&tandem_shared::Thresholds) -> f64| {
        move || {
            let value = link.hello.with(|h| h.as_ref().map_or(0.0, |h| pick(&h.thresholds)));
            format!("{:.1}", y(value, top()))
        }
    };
    let now = move || link.frame.with(|f| f.as_ref().and_then(|f| f.forces.last()).map(|f| f.force_n));
    view! {
        <svg viewBox=format!("0 0 {FORCE_W} {FORCE_H}") class="force" data-testid="force-plot">
            <line class="contact" x1="0" x2=format!("{FORCE_W}") y1=threshold(|t| t.contact_force_n) y2=threshold(|t| t.contact_force_n) />
            <line class="release" x1="0" x2=format!("{FORCE_W}") y1=threshold(|t| t.release_force_n) y2=threshold(|t| t.release_force_n) />
            <polyline class="trace" points=line />
        </svg>
        <p class="legend">"now " <span data-testid="force-now">{move || fixed(now(), 2)}</span>
            " N; dashed: contact " {move || link.hello.with(|h| h.as_ref().map(|h| h.thresholds.contact_force_n))}
            " N, release " {move || link.hello.with(|h| h.as_ref().map(|h| h.thresholds.release_force_n))} " N"</p>
    }
}
