//! The Study page (`#/study`, with `tandem serve --study`): where the plan
//! stands (`study_progress`) with the trial controls of the live page
//! ([`crate::trial`]), and the study's tables as `tandem study
//! report` prints them, a strip plot per metric and every trial
//! (`study_tables`: `tandem_shared::protocol::tables`). The server makes
//! them again after each trial's end and each answer; this page draws what
//! comes. They name participants, so the server sends them to operators
//! only: the page asks an observer to sign in.
//!
//! A trial's row and a plot's point open its replay at its start
//! (`tandem_view::route`). The page records how long after a trial's end
//! mark the new tables were on screen (`study_tables_after_trial_end_ms`,
//! [`crate::perf`]).

use leptos::prelude::*;
use tandem_shared::protocol::Role;
use tandem_shared::protocol::tables::{ReportTable, StripPlot, TrialLink};
use tandem_view::route::replay_hash;
use tandem_view::strip::{BOTTOM, LEFT, PLOT_H, PLOT_W, layout};

use crate::link::Link;
use crate::perf;
use crate::thresholds::SignIn;
use crate::trial::TrialPanel;

#[component]
pub fn StudyPage(link: Link) -> impl IntoView {
    let progress = Memo::new(move |_| link.hello.with(|h| h.as_ref().and_then(|h| h.study_progress.clone())));
    let operator = move || link.role.get() == Role::Operator;
    // New tables after a trial's end: how long the end took to reach the screen.
    Effect::new(move |_| {
        let trials = link.study_tables.with(|t| t.as_ref().map(|t| t.trials));
        if let (Some(_), Some(ended)) = (trials, link.trial_ended_ms.get_untracked()) {
            perf::record("study_tables_after_trial_end_ms", perf::now_ms() - ended);
            link.trial_ended_ms.set(None);
        }
    });
    view! {
        <div class="study-page" data-testid="study-page">
            <section class="panel">
                <h2>"Study"</h2>
                // Where the plan stands is the trial panel's line, below.
                {move || match progress.get() {
                    None => Some(view! { <p data-testid="study-none">"No study: start the server with "<code>"tandem serve --study DIR"</code>"."</p> }.into_any()),
                    Some(p) if !p.deviations.is_empty() => Some(view! {
                        <ul class="deviations">{p.deviations.iter().map(|d| view! { <li>{d.clone()}</li> }).collect_view()}</ul>
                    }.into_any()),
                    Some(_) => None,
                }}
                <Show when=move || !operator()>
                    <p data-testid="study-sign-in">"The tables name participants: sign in as an operator to see them."</p>
                </Show>
                <SignIn link=link />
                <TrialPanel link=link />
            </section>
            {move || link.study_tables.get().filter(|_| operator()).map(|t| view! {
                {t.error.clone().map(|e| view! { <p class="error" data-testid="study-error">{format!("the newest tables could not be made: {e}")}</p> })}
                <section class="panel">
                    <p data-testid="study-counts">{format!("{} trials recorded, {} valid", t.trials, t.valid)}</p>
                    <div class="strip-plots">{t.plots.into_iter().map(|p| view! { <Strip plot=p /> }).collect_view()}</div>
                </section>
                {t.tables.into_iter().map(|table| view! { <Table table=table /> }).collect_view()}
                <Table table=t.trial_list />
            })}
        </div>
    }
}

/// Opens `trial`'s replay at its start.
fn open_replay(trial: &TrialLink) {
    let _ = window().location().set_hash(&replay_hash(trial));
}

#[component]
fn Table(table: ReportTable) -> impl IntoView {
    let title = table.title.clone();
    view! {
        <section class="panel study-table" data-testid="study-table" data-title=table.title>
            <h3>{title}</h3>
            {table.note.map(|n| view! { <p class="note">{n}</p> })}
            {if table.rows.is_empty() {
                view! { <p>"None."</p> }.into_any()
            } else {
                view! {
                    <table>
                        <thead><tr>{table.columns.into_iter().map(|c| view! { <th>{c}</th> }).collect_view()}</tr></thead>
                        <tbody>{table.rows.into_iter().map(|row| {
                            let trial = row.trial.clone();
                            let linked = trial.is_some();
                            view! {
                                <tr class:linked=linked data-testid=if linked { "study-trial" } else { "study-row" }
                                    title=if linked { "open its replay at its start" } else { "" }
                                    on:click=move |_| if let Some(t) = &trial { open_replay(t) }>
                                    {row.cells.into_iter().map(|c| view! { <td>{c}</td> }).collect_view()}
                                </tr>
                            }
                        }).collect_view()}</tbody>
                    </table>
                }.into_any()
            }}
        </section>
    }
}

#[component]
fn Strip(plot: StripPlot) -> impl IntoView {
    let laid = layout(&plot);
    let view_box = format!("0 0 {PLOT_W} {PLOT_H}");
    let metric = plot.metric.clone();
    view! {
        <figure class="strip-plot" data-testid="strip-plot" data-metric=metric>
            <figcaption>{plot.label.clone()}</figcaption>
            <svg viewBox=view_box role="img" aria-label=plot.label.clone()>
                <line class="axis" x1=LEFT y1="0" x2=LEFT y2=PLOT_H - BOTTOM />
                {laid.ticks.into_iter().map(|(y, text)| view! {
                    <text class="tick" x=LEFT - 4.0 y=y text-anchor="end" dominant-baseline="middle">{text}</text>
                }).collect_view()}
                {laid.strips.into_iter().map(|(x, name)| view! {
                    <text class="strip-name" x=x y=PLOT_H - 6.0 text-anchor="middle">{name}</text>
                }).collect_view()}
                {laid.lines.into_iter().map(|(participant, points)| view! {
                    <polyline class="participant-line" points=points><title>{participant}</title></polyline>
                }).collect_view()}
                {laid.points.into_iter().zip(plot.points).map(|((x, y), p)| {
                    let tip = format!("{} · {} · {:.2}: open its replay", p.participant, p.system.label(), p.value);
                    let trial = p.trial;
                    view! {
                        <circle class="trial-point" data-testid="strip-point" cx=x cy=y r="3.5"
                            data-file=trial.file.clone() data-start=trial.start_s.to_string()
                            on:click=move |_| open_replay(&trial)><title>{tip}</title></circle>
                    }
                }).collect_view()}
            </svg>
        </figure>
    }
}
