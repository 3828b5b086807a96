//! `tandem replay`: a recorded session's decision flow re-run offline, with
//! the recorded thresholds or other ones, as JSON lines.
//!
//! Data flow: SESSION.mcap (`/tandem/flow_inputs`, `/tandem/events`) (+
//! T.toml, the thresholds to change, and optionally another flow or κ) → [`rerun_session`] → on stdout,
//! one line per re-run event (the `tandem itvt` format, plus `trial` and
//! `session_s`), one per difference from the recording
//! (`"event": "difference"`), and a last `"event": "summary"` line. Readers
//! that dispatch on `event` skip the lines they do not know.
//!
//! A later part of a session that rolled over into several files is
//! re-run from the session's start: every part from the first through the
//! one given, read from beside it (`tandem serve --session-part-s`), and
//! every decision of those parts compared.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use serde::Serialize;
use serde_json::json;
use tandem_shared::flow::itvt::Flow;
use tandem_shared::session::index::Decision;
use tandem_shared::session::replay::{Change, Difference, RecordedFlow, WhatIf, rerun_session};
use tandem_shared::session::topics;

use crate::config::load_thresholds_patch;
use crate::record::{FileMessages, parts_through};

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// A session recorded by `tandem serve` (or imported).
    #[arg(value_name = "SESSION.mcap")]
    pub file: PathBuf,
    /// The thresholds to change (TOML); the ones left out follow the
    /// recording, changes made during it included.
    #[arg(long, value_name = "T.toml")]
    pub thresholds: Option<PathBuf>,
    /// Another decision flow: hit-itvt (both trees), hit-it (the IT tree
    /// only), task-only (no interaction layer).
    #[arg(long, value_parser = parse_flow)]
    pub flow: Option<Flow>,
    /// Another κ for every group of both trees, in [0, 1].
    #[arg(long)]
    pub kappa: Option<f64>,
}

fn parse_flow(text: &str) -> Result<Flow, String> {
    let flows: Vec<&str> = <Flow as strum::VariantArray>::VARIANTS.iter().map(|f| f.as_str()).collect();
    let (last, others) = flows.split_last().expect("flows");
    text.parse().map_err(|_| format!("'{text}' is not a flow: {} or {last}", others.join(", ")))
}

#[derive(Serialize)]
struct EventLine<'a> {
    trial: usize,
    session_s: f64,
    #[serde(flatten)]
    event: &'a tandem_shared::flow::itvt::Event,
}

#[derive(Serialize)]
struct DifferenceLine<'a> {
    event: &'static str,
    #[serde(flatten)]
    difference: &'a Difference,
}

pub fn run(args: &ReplayArgs, out: &mut impl Write) -> Result<()> {
    let what_if =
        WhatIf { thresholds: load_thresholds_patch(args.thresholds.as_deref())?, flow: args.flow, kappa: args.kappa };
    let flow = read_flow(&args.file)?;
    let calls = flow.calls().with_context(|| format!("{}: the flow inputs", args.file.display()))?;
    let recorded = flow.decisions();
    // Every decision of the parts read, from the session's start: no window.
    let rerun = rerun_session(&calls, what_if, &recorded, None).map_err(|e| anyhow!("{}: {e}", args.file.display()))?;
    let diffs = &rerun.differences;
    for Decision { trial, session_s, event } in &rerun.decisions {
        write_line(out, &EventLine { trial: *trial, session_s: *session_s, event })?;
    }
    for difference in diffs {
        write_line(out, &DifferenceLine { event: "difference", difference })?;
    }
    let count = |change| diffs.iter().filter(|d| d.change == change).count();
    let summary = json!({
        "event": "summary",
        "trials": flow.trial_starts().len(),
        "recorded_events": recorded.len(),
        "rerun_events": rerun.decisions.len(),
        "differences": diffs.len(),
        "gained": count(Change::Gained),
        "lost": count(Change::Lost),
        "earlier": count(Change::Earlier),
        "later": count(Change::Later),
    });
    write_line(out, &summary)?;
    out.flush()?;
    Ok(())
}

fn write_line(out: &mut impl Write, line: &impl Serialize) -> Result<()> {
    serde_json::to_writer(&mut *out, line)?;
    out.write_all(b"\n")?;
    Ok(())
}

/// The flow inputs and events of a session file, up to any damage; of a
/// later part of a session, those of every part from the first through it
/// (its flow goes on from theirs), on the session's clock.
fn read_flow(path: &std::path::Path) -> Result<RecordedFlow> {
    let mut flow = RecordedFlow::default();
    // The session's clock and trials: each later part's config names them.
    let files = parts_through(path)?;
    for file in &files {
        for message in FileMessages::open(file)? {
            flow.add(&message.channel, message.log_time, &message.data).with_context(|| {
                format!("{}: a {} message at {} ns", file.display(), message.channel.topic, message.log_time)
            })?;
        }
    }
    if !flow.has_inputs() {
        return Err(anyhow!(
            "{}: no {} messages: the session was recorded without a decision flow (a baseline system) or by an older tandem",
            path.display(),
            topics::FLOW_INPUTS
        ));
    }
    Ok(flow)
}
