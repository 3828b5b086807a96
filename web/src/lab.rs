//! The tree lab: edit an intention tree, pick a trajectory, run the tracker
//! in the browser, and walk through the result sample by sample to watch
//! the upward (likelihood) and downward (posterior) propagation.
//!
//! The run itself is [`tandem_shared::sim::lab`]; this module is the page.

use std::sync::Arc;
use std::time::Duration;

use leptos::prelude::*;
use tandem_shared::BehaviorParams;
use tandem_shared::hit::tree::{IntentionTree, NodeSpec};
use wasm_bindgen::JsCast;

use crate::link::Link;
use crate::live::fixed;
use crate::perf;
use tandem_shared::sim::lab::{LabRun, parse_csv, synthesise};

const EXAMPLE_TREE: &str = include_str!("../../examples/it_tree.json");
/// Chart resolution: points per node's line.
const CHART_POINTS: usize = 800;
const CHART_W: f64 = 900.0;
const CHART_H: f64 = 220.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Live,
    Csv,
    Synthetic,
}

/// The page's state: every signal the sections share. `Copy`, like the
/// signals, so each section takes it by value.
#[derive(Clone, Copy)]
struct Lab {
    tree_text: RwSignal<String>,
    tree: Memo<Result<IntentionTree, String>>,
    source: RwSignal<Source>,
    csv: RwSignal<Option<(String, String)>>,
    seed: RwSignal<u64>,
    seconds: RwSignal<f64>,
    /// The run is shared, never cloned: an hour of samples is tens of MB.
    run: RwSignal<Option<Arc<LabRun>>>,
    error: RwSignal<Option<String>>,
    sample: RwSignal<usize>,
    playing: RwSignal<bool>,
}

impl Lab {
    fn new() -> Self {
        let tree_text = RwSignal::new(EXAMPLE_TREE.to_owned());
        Lab {
            tree_text,
            tree: Memo::new(move |_| tree_text.with(|t| IntentionTree::from_json(t).map_err(|e| e.to_string()))),
            source: RwSignal::new(Source::Synthetic),
            csv: RwSignal::new(None),
            seed: RwSignal::new(1),
            seconds: RwSignal::new(120.0),
            run: RwSignal::new(None),
            error: RwSignal::new(None),
            sample: RwSignal::new(0),
            playing: RwSignal::new(false),
        }
    }

    fn len(self) -> usize {
        self.run.with(|r| r.as_ref().map_or(0, |r| r.len()))
    }

    /// Reads the chosen trajectory and runs the tracker over it.
    fn run_now(self, link: Link) {
        let Ok(tree) = self.tree.get_untracked() else {
            self.error.set(Some("fix the tree first".into()));
            return;
        };
        let read_started = perf::now_ms();
        let samples = match self.source.get_untracked() {
            Source::Synthetic => synthesise(self.seed.get_untracked(), self.seconds.get_untracked()),
            Source::Csv => match self.csv.get_untracked() {
                Some((name, text)) => parse_csv(&name, &text, &tree),
                None => Err("choose a CSV file first".into()),
            },
            Source::Live => Ok(link.history.with_untracked(|h| {
                h.lab
                    .iter()
                    .map(|s| tandem_shared::Observation { t: s.t, wrist: s.wrist, end_effector: Some(s.end_effector) })
                    .collect()
            })),
        };
        perf::record("lab_read_ms", perf::now_ms() - read_started);
        let started = perf::now_ms();
        let result = samples.and_then(|s| {
            if s.is_empty() {
                Err("the trajectory has no samples".into())
            } else {
                LabRun::new(tree, BehaviorParams::default(), &s)
            }
        });
        match result {
            Ok(r) => {
                perf::record("lab_run_ms", perf::now_ms() - started);
                perf::record("lab_samples", r.len() as f64);
                set_export(&r);
                self.sample.set(0);
                self.run.set(Some(Arc::new(r)));
                self.error.set(None);
            }
            Err(e) => self.error.set(Some(e)),
        }
    }

    /// Playback: one sample per 1/30 s, as recorded.
    fn play(self) {
        let _ = set_interval_with_handle(
            move || {
                if self.playing.get_untracked() {
                    let last = self.run.with_untracked(|r| r.as_ref().map_or(0, |r| r.len().saturating_sub(1)));
                    if self.sample.get_untracked() >= last {
                        self.playing.set(false);
                    } else {
                        self.sample.update(|s| *s += 1);
                    }
                }
            },
            Duration::from_millis(33),
        );
    }
}

#[component]
pub fn LabPage(link: Link) -> impl IntoView {
    let lab = Lab::new();
    lab.play();
    view! {
        <div class="lab">
            <TreeEditor link=link lab=lab />
            <TrajectoryPicker link=link lab=lab />
            <SamplePlayer lab=lab />
        </div>
    }
}

/// The tree: example, the live server's, a file, or typed; drawn with the
/// selected sample's posteriors.
#[component]
fn TreeEditor(link: Link, lab: Lab) -> impl IntoView {
    let Lab { tree_text, tree, run, sample, .. } = lab;
    view! {
        <section class="panel lab-tree">
            <h2>"Tree"</h2>
            <div class="row">
                <button on:click=move |_| tree_text.set(EXAMPLE_TREE.to_owned())>"example IT tree"</button>
                <button disabled=move || link.hello.with(|h| h.is_none())
                    on:click=move |_| load_live(link, tree_text, true)>"live IT tree"</button>
                <button disabled=move || link.hello.with(|h| h.is_none())
                    on:click=move |_| load_live(link, tree_text, false)>"live VT tree"</button>
                <label>"load " <input type="file" accept=".json" data-testid="tree-file"
                    on:change=move |e| read_file(&e, move |_, text| tree_text.set(text)) /></label>
            </div>
            <textarea class="json" spellcheck="false" data-testid="tree-json" aria-label="the tree, as JSON"
                prop:value=move || tree_text.get() on:input=move |e| tree_text.set(event_target_value(&e)) />
            <p class="error" data-testid="tree-error">{move || tree.with(|t| t.as_ref().err().cloned())}</p>
            <ul class="tree">{move || tree.with(|t| t.as_ref().ok().map(|t| lab_node(t.to_spec(), true, run, sample)))}</ul>
        </section>
    }
}

/// Where the samples come from (simulated, a CSV, the live session), the
/// run button and the export.
#[component]
fn TrajectoryPicker(link: Link, lab: Lab) -> impl IntoView {
    let Lab { source, csv, seed, seconds, run, error, .. } = lab;
    let live_span = move || link.history.with(|h| h.lab.back().zip(h.lab.front()).map_or(0.0, |(b, a)| b.t - a.t));
    view! {
        <section class="panel lab-input">
            <h2>"Trajectory"</h2>
            <label><input type="radio" name="source" prop:checked=move || source.get() == Source::Synthetic
                on:change=move |_| source.set(Source::Synthetic) />" simulated human: seed "
                <input type="number" class="number" prop:value=move || seed.get().to_string()
                    on:change=move |e| { if let Ok(v) = event_target_value(&e).parse() { seed.set(v) } } />
                " for " <input type="number" class="number" prop:value=move || seconds.get().to_string()
                    on:change=move |e| { if let Ok(v) = event_target_value(&e).parse() { seconds.set(v) } } />" s"</label>
            <label><input type="radio" name="source" data-testid="source-csv" prop:checked=move || source.get() == Source::Csv
                on:change=move |_| source.set(Source::Csv) />" CSV (tandem track format) "
                <input type="file" accept=".csv" data-testid="csv-file"
                    on:change=move |e| read_file(&e, move |name, text| { csv.set(Some((name, text))); source.set(Source::Csv); }) /></label>
            <label><input type="radio" name="source" prop:checked=move || source.get() == Source::Live
                on:change=move |_| source.set(Source::Live) />
                {move || format!(" the live session's last {:.0} s", live_span())}</label>
            <div class="row">
                <button data-testid="run" on:click=move |_| lab.run_now(link)>"run"</button>
                <button data-testid="export" disabled=move || run.with(|r| r.is_none())
                    on:click=move |_| run.with_untracked(|r| { if let Some(r) = r { download(r) } })>"export tree and posteriors"</button>
                <span data-testid="lab-status">{move || run.with(|r| r.as_ref().map(|r| format!("{} samples", r.len())))}</span>
            </div>
            <p class="error" data-testid="lab-error">{move || error.get()}</p>
        </section>
    }
}

/// Walking through the run: play, step, jump, scrub; the node table and
/// the chart at the selected sample.
#[component]
fn SamplePlayer(lab: Lab) -> impl IntoView {
    let Lab { run, sample, playing, .. } = lab;
    let len = move || lab.len();
    let jump = move |text: String| {
        if let Ok(t) = text.parse::<f64>()
            && let Some(i) = run.with_untracked(|r| r.as_ref().map(|r| r.sample_at(t)))
        {
            sample.set(i);
        }
    };
    let time_now = move || run.with(|r| r.as_ref().map(|r| r.times[sample.get().min(r.len() - 1)]));
    view! {
        <section class="panel lab-player">
            <h2>"Sample"</h2>
            <div class="row">
                <button on:click=move |_| playing.update(|p| *p = !*p)>{move || if playing.get() { "pause" } else { "play" }}</button>
                <button data-testid="back" on:click=move |_| sample.update(|s| *s = s.saturating_sub(1))>"◀ step"</button>
                <button data-testid="forward" on:click=move |_| sample.update(|s| *s = (*s + 1).min(len().saturating_sub(1)))>"step ▶"</button>
                <label>" jump to t = "<input type="number" class="number" step="0.1" data-testid="jump"
                    on:change=move |e| jump(event_target_value(&e)) />" s"</label>
            </div>
            <input type="range" class="scrub" aria-label="sample" min="0" max=move || len().saturating_sub(1).to_string()
                prop:value=move || sample.get().to_string()
                on:input=move |e| { if let Ok(v) = event_target_value(&e).parse() { sample.set(v) } } />
            <p>"sample " <span data-testid="sample">{move || sample.get() + 1}</span> " of " {len}
                ", t = " <span data-testid="sample-t">{move || fixed(time_now(), 3)}</span> " s"</p>
            <NodeTable run=run sample=sample />
            <Chart run=run sample=sample />
        </section>
    }
}

/// Puts the live server's IT (or VT) tree into the editor.
fn load_live(link: Link, tree_text: RwSignal<String>, it: bool) {
    let spec =
        link.hello.with_untracked(|h| h.as_ref().map(|h| if it { h.trees.it.clone() } else { h.trees.vt.clone() }));
    if let Some(spec) = spec {
        tree_text.set(serde_json::to_string_pretty(&spec).unwrap_or_default());
    }
}

/// Reads the file chosen in an `<input type=file>` as text.
fn read_file(event: &web_sys::Event, done: impl FnOnce(String, String) + 'static) {
    let Some(input) = event.target().and_then(|t| t.dyn_into::<web_sys::HtmlInputElement>().ok()) else { return };
    let Some(file) = input.files().and_then(|f| f.get(0)) else { return };
    let name = file.name();
    leptos::task::spawn_local(async move {
        if let Ok(text) = wasm_bindgen_futures::JsFuture::from(file.text()).await
            && let Some(text) = text.as_string()
        {
            done(name, text);
        }
    });
}

/// The export: the tree and every posterior (`tandem track`'s CSV), as JSON.
fn export_json(run: &LabRun) -> String {
    serde_json::json!({ "tree": run.tree.to_spec(), "posteriors_csv": run.track_csv() }).to_string()
}

/// Also on `window.__tandem.lab_csv` for the browser tests.
fn set_export(run: &LabRun) {
    let Some(window) = web_sys::window() else { return };
    let bag = js_sys::Reflect::get(&window, &"__tandem".into()).unwrap_or_default();
    if bag.is_object() {
        let _ = js_sys::Reflect::set(&bag, &"lab_csv".into(), &run.track_csv().into());
    }
}

fn download(run: &LabRun) {
    let parts = js_sys::Array::of1(&export_json(run).into());
    let options = web_sys::BlobPropertyBag::new();
    options.set_type("application/json");
    let Ok(blob) = web_sys::Blob::new_with_str_sequence_and_options(&parts, &options) else { return };
    let Ok(url) = web_sys::Url::create_object_url_with_blob(&blob) else { return };
    let anchor = document().create_element("a").ok().and_then(|a| a.dyn_into::<web_sys::HtmlAnchorElement>().ok());
    if let Some(anchor) = anchor {
        anchor.set_href(&url);
        anchor.set_download("tandem-lab.json");
        anchor.click();
    }
    let _ = web_sys::Url::revoke_object_url(&url);
}

/// The tree with the selected sample's marginal on each node.
fn lab_node(spec: NodeSpec, root: bool, run: RwSignal<Option<Arc<LabRun>>>, sample: RwSignal<usize>) -> AnyView {
    let children = spec.children.iter().cloned().map(|c| lab_node(c, false, run, sample)).collect_view();
    if root {
        return children.into_any();
    }
    let name = spec.name.clone();
    let value = Memo::new(move |_| {
        run.with(|r| {
            let r = r.as_ref()?;
            let column = r.columns.iter().position(|&id| r.tree.node(id).name == name)?;
            Some(r.at(sample.get().min(r.len() - 1))[column].marginal)
        })
    });
    crate::live::tree_node(spec.name, value, children)
}

#[component]
fn NodeTable(run: RwSignal<Option<Arc<LabRun>>>, sample: RwSignal<usize>) -> impl IntoView {
    let rows = move || {
        run.with(|r| {
            let r = r.as_ref()?;
            let i = sample.get().min(r.len() - 1);
            let stepped = r.stepped[i];
            Some(
                r.columns
                    .iter()
                    .zip(r.at(i))
                    .map(|(&id, v)| {
                        let node = r.tree.node(id);
                        let depth = "\u{a0}\u{a0}".repeat(node.depth.saturating_sub(1));
                        let cell = |x: f64| if stepped { format!("{x:.6}") } else { "–".to_owned() };
                        view! {
                            <tr data-node=node.name.clone()>
                                <td class="name">{depth}{node.name.clone()}</td>
                                <td>{cell(v.prediction)}</td>
                                <td>{cell(v.likelihood)}</td>
                                <td>{format!("{:.6}", v.conditional)}</td>
                                <td class="marginal">{format!("{:.9}", v.marginal)}</td>
                            </tr>
                        }
                    })
                    .collect_view(),
            )
        })
    };
    view! {
        <table class="node-table" data-testid="node-table">
            <thead><tr><th>"node"</th><th>"prediction (Eq. 6)"</th><th>"likelihood (Eq. 11)"</th>
                <th>"conditional (Eq. 7)"</th><th>"marginal (Eq. 8)"</th></tr></thead>
            <tbody>{rows}</tbody>
        </table>
    }
}

#[component]
fn Chart(run: RwSignal<Option<Arc<LabRun>>>, sample: RwSignal<usize>) -> impl IntoView {
    let lines = move || {
        run.with(|r| {
            let r = r.as_ref()?;
            let n = r.len();
            let stride = n.div_ceil(CHART_POINTS).max(1);
            let x = |i: usize| CHART_W * i as f64 / (n.max(2) - 1) as f64;
            Some(
                (0..r.columns.len())
                    .map(|c| {
                        let name = r.tree.node(r.columns[c]).name.clone();
                        let points = r
                            .marginals(c)
                            .enumerate()
                            .step_by(stride)
                            .map(|(i, p)| format!("{:.1},{:.1}", x(i), CHART_H * (1.0 - p)))
                            .collect::<Vec<_>>()
                            .join(" ");
                        view! { <polyline points=points stroke=crate::palette::colour(&name)><title>{name.clone()}</title></polyline> }
                    })
                    .collect_view(),
            )
        })
    };
    let cursor =
        move || run.with(|r| r.as_ref().map_or(0.0, |r| CHART_W * sample.get() as f64 / (r.len().max(2) - 1) as f64));
    view! {
        <svg viewBox=format!("0 0 {CHART_W} {CHART_H}") class="lab-chart" data-testid="lab-chart">
            <g class="lines">{lines}</g>
            <line class="cursor" x1=move || format!("{:.1}", cursor()) x2=move || format!("{:.1}", cursor()) y1="0" y2=format!("{CHART_H}") />
        </svg>
    }
}
