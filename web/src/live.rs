//! The live page: the workcell drawn to scale, the intention panel, the
//! ribbons, the force plot, the event log and the threshold panel, all
//! driven by the [`Link`]'s signals.
//!
//! Structure is built once per `hello` (the trees and regions do not change
//! within a connection); per-frame updates touch only attributes and text.

use leptos::prelude::*;
use tandem_shared::flow::itvt::{Mode, Tree};
use tandem_shared::hit::tree::NodeSpec;
use tandem_shared::protocol::{ClientMessage, SimAction, StateFrame};
use tandem_shared::robot::ur5e::Ur5e;

use crate::history::{Beliefs, History, WINDOW_S};
use crate::link::Link;
use crate::thresholds::ThresholdPanel;

#[component]
pub fn LivePage(link: Link) -> impl IntoView {
    view! {
        <div class="live">
            <section class="panel workcell-panel">
                <h2>"Workcell"</h2>
                <WorkcellView link=link />
            </section>
            <section class="panel intention-panel">
                <h2>"Intentions"</h2>
                <IntentionPanel link=link />
            </section>
            <section class="panel ribbons-panel">
                <h2>"Most likely intention, last 30 s"</h2>
                <Ribbons link=link />
            </section>
            <section class="panel force-panel">
                <h2>"Force at the tool (500 Hz)"</h2>
                <ForcePlot link=link />
            </section>
            <section class="panel events-panel">
                <h2>"Events"</h2>
                <EventLog link=link />
            </section>
            <section class="panel thresholds-panel">
                <h2>"Thresholds"</h2>
                <ThresholdPanel link=link />
                <SimControls link=link />
            </section>
        </div>
    }
}

/// A number for display: `digits` decimals, or a dash.
pub fn fixed(value: Option<f64>, digits: usize) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{v:.digits$}"))
}

fn posterior(frame: &StateFrame, name: &str) -> Option<f64> {
    frame.posteriors.iter().find(|(n, _)| n == name).map(|(_, p)| *p)
}

// ---------------------------------------------------------------- workcell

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

impl Projection {
    const TOP: Projection = Projection { right: 0, up: 1, right_range: (-0.3, 1.0), up_range: (-0.7, 0.7) };
    const SIDE: Projection = Projection { right: 0, up: 2, right_range: (-0.3, 1.0), up_range: (-0.1, 1.0) };

    fn point(&self, p: &[f64; 3]) -> (f64, f64) {
        ((p[self.right] - self.right_range.0) * PX_PER_M, (self.up_range.1 - p[self.up]) * PX_PER_M)
    }

    fn view_box(&self) -> String {
        let w = (self.right_range.1 - self.right_range.0) * PX_PER_M;
        let h = (self.up_range.1 - self.up_range.0) * PX_PER_M;
        format!("0 0 {w:.0} {h:.0}")
    }

    fn polyline<'a>(&self, points: impl Iterator<Item = &'a [f64; 3]>) -> String {
        points.map(|p| self.point(p)).map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ")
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
    let regions = move || {
        link.hello.with(|h| {
            h.as_ref()
                .map(|h| {
                    h.workcell
                        .regions
                        .iter()
                        .map(|r| {
                            let c = [r.center.x, r.center.y, r.center.z];
                            let half = r.half_size.map_or([0.05; 3], |h| [h.x, h.y, h.z]);
                            let (x, y) = p.point(&[c[0] - half[0], c[1] + half[1], c[2] + half[2]]);
                            let (w, h) = (2.0 * half[p.right] * PX_PER_M, 2.0 * half[p.up] * PX_PER_M);
                            let y = if p.up == 1 { y } else { p.point(&c).1 - half[2] * PX_PER_M };
                            let name = r.name.clone();
                            let label = name.clone();
                            // Shaded by its posterior in the active tree.
                            let opacity = move || {
                                let q = link.frame.with(|f| f.as_ref().and_then(|f| posterior(f, &name)));
                                format!("{:.3}", 0.1 + 0.8 * q.unwrap_or(0.0))
                            };
                            view! {
                                <g class="region">
                                    <rect x=format!("{x:.1}") y=format!("{y:.1}") width=format!("{w:.1}")
                                        height=format!("{h:.1}") fill-opacity=opacity />
                                    <text x=format!("{:.1}", x + 3.0) y=format!("{:.1}", y + 14.0)>{label}</text>
                                </g>
                            }
                        })
                        .collect_view()
                })
                .unwrap_or_default()
        })
    };
    let arm = move || {
        link.frame.with(|f| {
            f.as_ref().map_or_else(String::new, |f| {
                let joints = Ur5e::default().forward(&f.joints.position.into()).joint_positions();
                let points: Vec<[f64; 3]> = joints.iter().map(|j| [j.x, j.y, j.z]).collect();
                p.polyline(points.iter())
            })
        })
    };
    let trail = move |which: fn(&History) -> Vec<[f64; 3]>| {
        move || {
            let points = link.history.with(which);
            let n = points.len();
            points
                .into_iter()
                .enumerate()
                .map(|(i, q)| {
                    let (x, y) = p.point(&q);
                    let opacity = format!("{:.2}", (i + 1) as f64 / n as f64);
                    view! { <circle cx=format!("{x:.1}") cy=format!("{y:.1}") r="3" fill-opacity=opacity /> }
                })
                .collect_view()
        }
    };
    let detections = move || {
        link.frame.with(|f| {
            f.as_ref()
                .map(|f| {
                    f.detections
                        .iter()
                        .map(|d| {
                            let (x, y) = p.point(&d.position);
                            let path = format!("M{:.1},{y:.1}h10M{x:.1},{:.1}v10", x - 5.0, y - 5.0);
                            view! { <path class=format!("detection camera-{}", d.camera) d=path /> }
                        })
                        .collect_view()
                })
                .unwrap_or_default()
        })
    };
    let wrist = move || link.frame.with(|f| f.as_ref().and_then(|f| f.wrist).map(|w| p.point(&w)));
    let tool = move || link.frame.with(|f| f.as_ref().map(|f| p.point(&f.end_effector)));
    view! {
        <figure class="projection">
            <svg viewBox=p.view_box() class="cell">
                <g class="regions">{regions}</g>
                <circle class="base" cx=format!("{:.1}", p.point(&[0.0; 3]).0) cy=format!("{:.1}", p.point(&[0.0; 3]).1) r="12" />
                <polyline class="arm" points=arm />
                <g class="tool-trail">{trail(|h| h.end_effector.iter().rev().take(TRAIL_DOTS).rev().map(|e| e.1).collect())}</g>
                <g class="wrist-trail">{trail(|h| h.wrist.iter().rev().take(TRAIL_DOTS).rev().map(|w| w.1).collect())}</g>
                <g class="detections">{detections}</g>
                <Show when=move || tool().is_some()>
                    <rect class="tool" x=move || fixed(tool().map(|t| t.0 - 7.0), 1)
                        y=move || fixed(tool().map(|t| t.1 - 7.0), 1) width="14" height="14" />
                </Show>
                <Show when=move || wrist().is_some()>
                    <circle class="wrist" cx=move || fixed(wrist().map(|w| w.0), 1)
                        cy=move || fixed(wrist().map(|w| w.1), 1) r="9" />
                </Show>
            </svg>
            <figcaption>{title}</figcaption>
        </figure>
    }
}

// --------------------------------------------------------------- intentions

#[component]
pub fn IntentionPanel(link: Link) -> impl IntoView {
    let active = Memo::new(move |_| link.frame.with(|f| f.as_ref().map(|f| f.tree)));
    let tree_view = move || {
        let tree = active.get()?;
        link.hello.with(|h| {
            let h = h.as_ref()?;
            let spec = if tree == Tree::It { h.trees.it.clone() } else { h.trees.vt.clone() };
            Some(view! { <ul class="tree">{node_view(link, spec, true)}</ul> })
        })
    };
    let number = move |read: fn(&StateFrame) -> String| move || link.frame.with(|f| f.as_ref().map(read));
    view! {
        <div class="intentions">
            <div class="tree-box">
                <h3>{move || match active.get() { Some(Tree::It) => "IT tree", Some(Tree::Vt) => "VT tree", None => "tree" }}</h3>
                <div data-testid="tree">{tree_view}</div>
            </div>
            <div class="flow-box">
                <h3>"Mode (Fig. 5)"</h3>
                <ModeMachine link=link />
                <h3>"Dwell timers"</h3>
                <Timers link=link />
                <h3>"Task queue"</h3>
                <p class="queue" data-testid="queue">
                    {move || link.frame.with(|f| f.as_ref().map(|f| if f.queue.is_empty() { "empty".to_owned() } else { f.queue.join(" → ") }))}
                </p>
                <p class="clock">"t = " <span data-testid="sim-time">{number(|f| format!("{:.2}", f.t))}</span> " s"</p>
            </div>
        </div>
    }
}

/// One node and its subtree; the root itself is not drawn (its posterior is 1).
fn node_view(link: Link, spec: NodeSpec, root: bool) -> AnyView {
    let children = spec.children.into_iter().map(|c| node_view(link, c, false)).collect_view();
    if root {
        return children.into_any();
    }
    let name = spec.name.clone();
    let value = Memo::new(move |_| link.frame.with(|f| f.as_ref().and_then(|f| posterior(f, &name))));
    tree_node(spec.name, value, children)
}

/// One node of a drawn tree: its name, a bar for its posterior, the number,
/// and its children below.
pub fn tree_node(name: String, value: Memo<Option<f64>>, children: impl IntoView + 'static) -> AnyView {
    let label = name.clone();
    view! {
        <li>
            <div class="node" data-node=name>
                <span class="name">{label}</span>
                <span class="bar"><span class="fill" style:width=move || format!("{:.1}%", 100.0 * value.get().unwrap_or(0.0))></span></span>
                <span class="value">{move || fixed(value.get(), 3)}</span>
            </div>
            <ul>{children}</ul>
        </li>
    }
    .into_any()
}

#[component]
fn ModeMachine(link: Link) -> impl IntoView {
    let mode = Memo::new(move |_| link.frame.with(|f| f.as_ref().map(|f| f.mode)));
    let t = move || link.hello.with(|h| h.as_ref().map(|h| h.thresholds)).unwrap_or_default();
    let state = move |m: Mode, x: f64| {
        let class = move || if mode.get() == Some(m) { "state lit" } else { "state" };
        view! {
            <g class=class data-mode=m.as_str()>
                <rect x=format!("{x}") y="40" width="150" height="40" rx="8" />
                <text x=format!("{}", x + 75.0) y="65" text-anchor="middle">{m.as_str()}</text>
            </g>
        }
    };
    view! {
        <svg viewBox="0 0 620 180" class="mode-machine" data-testid="mode-machine">
            {state(Mode::Coexistence, 10.0)}
            {state(Mode::Approach, 235.0)}
            {state(Mode::Guidance, 460.0)}
            <path class="arrow" d="M160,60 H235" />
            <text class="edge" x="197" y="25" text-anchor="middle">{move || format!("P(coop) > {} for {} s", t().coop_enter, t().coop_dwell_s)}</text>
            <path class="arrow" d="M385,60 H460" />
            <text class="edge" x="422" y="25" text-anchor="middle">{move || format!("force > {} N", t().contact_force_n)}</text>
            <path class="arrow" d="M310,80 V110 H85 V80" />
            <text class="edge" x="197" y="128" text-anchor="middle">{move || format!("P(abnormal) > {} for {} s", t().abnormal_enter, t().abnormal_dwell_s)}</text>
            <path class="arrow" d="M535,80 V150 H60 V80" />
            <text class="edge" x="300" y="170" text-anchor="middle">{move || format!("release: force < {} N for {} s", t().release_force_n, t().release_dwell_s)}</text>
        </svg>
    }
}

#[component]
fn Timers(link: Link) -> impl IntoView {
    let t = move || link.hello.with(|h| h.as_ref().map(|h| h.thresholds)).unwrap_or_default();
    let timer = move |label: &'static str, value: fn(&StateFrame) -> f64, limit: Box<dyn Fn() -> f64 + Send + Sync>| {
        let limit = std::sync::Arc::new(limit);
        let l2 = limit.clone();
        let now = move || link.frame.with(|f| f.as_ref().map_or(0.0, value));
        view! {
            <div class="timer">
                <span class="name">{label}</span>
                <span class="bar"><span class="fill" style:width=move || format!("{:.1}%", (100.0 * now() / limit()).min(100.0))></span></span>
                <span class="value">{move || format!("{:.2} / {} s", now(), l2())}</span>
            </div>
        }
    };
    view! {
        <div class="timers" data-testid="timers">
            <p class="aligning">{move || link.frame.with(|f| f.as_ref().map(|f| {
                let running = f.timers.alignment_region.as_deref().map_or("no region above the threshold".to_owned(), |r| format!("region {r} above the threshold"));
                match &f.timers.aligning { Some(a) => format!("{running}; aligning with {a}"), None => running }
            }))}</p>
            {timer("alignment", |f| f.timers.alignment_s, Box::new(move || t().align_dwell_s))}
            {timer("cooperation", |f| f.timers.cooperation_s, Box::new(move || t().coop_dwell_s))}
            {timer("abnormal", |f| f.timers.abnormal_s, Box::new(move || t().abnormal_dwell_s))}
            {timer("release", |f| f.timers.release_s, Box::new(move || t().release_dwell_s))}
        </div>
    }
}

// ------------------------------------------------------------------ ribbons

/// A stable colour per intention name.
pub fn colour(name: &str) -> String {
    let hash = name.bytes().fold(7u32, |h, b| h.wrapping_mul(31).wrapping_add(b as u32));
    format!("hsl({}, 65%, 55%)", (hash % 12) * 30)
}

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
    let legend = move || {
        link.history.with(|h| {
            let mut names: Vec<String> = h
                .beliefs
                .iter()
                .flat_map(|b| [&b.task, &b.interaction, &b.verification].into_iter().flatten().cloned())
                .collect();
            names.sort();
            names.dedup();
            names
                .into_iter()
                .map(|n| view! { <span class="swatch" style:background=colour(&n)></span><span>{n}" "</span> })
                .collect_view()
        })
    };
    view! {
        <svg viewBox=format!("0 0 {} 100", RIBBON_W + 100.0) class="ribbons" data-testid="ribbons">
            {rows.into_iter().enumerate().map(|(i, r)| row(r, i as f64 * 33.0)).collect_view()}
        </svg>
        <p class="legend">{legend}<Show when=simulated>" (thin bars: the simulated human's truth)"</Show></p>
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

// ------------------------------------------------------------------- events

#[component]
pub fn EventLog(link: Link) -> impl IntoView {
    view! {
        <ol class="event-log" data-testid="event-log" reversed>
            {move || link.events.with(|events| events.iter().rev().take(60).map(|e| {
                let text = serde_json::to_value(&e.kind).ok().and_then(|v| v.get("event").and_then(|e| e.as_str()).map(str::to_owned)).unwrap_or_default();
                let detail = e.kind.region().map(|r| format!(" {r}")).unwrap_or_default();
                view! { <li><span class="t">{format!("{:.2} s", e.t)}</span>" "<span class="kind">{text}</span>{detail}</li> }
            }).collect_view())}
        </ol>
    }
}

// -------------------------------------------------------------- simulation

#[component]
fn SimControls(link: Link) -> impl IntoView {
    let operator = move || link.role.get() == tandem_shared::protocol::Role::Operator;
    let simulated = move || link.hello.with(|h| h.as_ref().is_some_and(|h| h.simulated));
    let sim = move |action: SimAction, periods: Option<u32>, factor: Option<f64>| {
        move |_| {
            link.send(|id| ClientMessage::SimControl { id, action, periods, factor });
        }
    };
    view! {
        <Show when=simulated>
            <div class="sim-controls">
                <h3>"Simulation"</h3>
                <button disabled=move || !operator() on:click=sim(SimAction::Pause, None, None)>"pause"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Play, None, None)>"play"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Step, Some(17), None)>"step 1/30 s"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Speed, None, Some(1.0))>"1×"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Speed, None, Some(4.0))>"4×"</button>
                <button disabled=move || !operator() on:click=move |_| { link.send(|id| ClientMessage::ResetTrial { id }); }>"reset trial"</button>
            </div>
        </Show>
    }
}
