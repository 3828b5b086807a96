//! What-if over the whole session: the open session's flow inputs read
//! into one packed call log (once, then a live session's new chunks), and
//! re-run with other thresholds, flow or κ, in the page.

use std::collections::BTreeMap;

use leptos::prelude::*;
use tandem_shared::flow::calls::{CallLog, packed};
use tandem_shared::flow::itvt::Flow;
use tandem_shared::session::replay::{RerunOutcome, WhatIf, rerun_session};
use tandem_shared::session::topics;
use tandem_view::thresholds::{as_map, patch};

use super::state::{Replay, WhatIfRun, pause_ms};
use crate::perf;
use crate::recording::{Recording, Source};

impl Replay {
    /// Re-runs the whole session with the given thresholds (and flow and
    /// κ, when changed), from its flow inputs as packed once
    /// ([`Replay::read_calls`]).
    pub(super) fn what_if(self, draft: BTreeMap<String, f64>, flow: Option<Flow>, kappa: Option<f64>) {
        let Some(opened) = self.opened.get_untracked() else { return };
        let thresholds = patch(&draft, &as_map(&opened.recorded_thresholds)).unwrap_or_default();
        let what_if = WhatIf { thresholds, flow, kappa };
        self.busy.set(Some("re-running the session".into()));
        leptos::task::spawn_local(async move {
            let started = perf::now_ms();
            let result = match self.read_calls().await {
                Ok(()) if self.calls.with_value(|c| c.log.is_empty()) => {
                    Err("this session recorded no flow inputs: it cannot be re-run".into())
                }
                Ok(()) => {
                    let rerun_started = perf::now_ms();
                    // A later part: the re-run from the session's start, cut to it.
                    let part = opened.part.as_ref();
                    let result = self.calls.with_value(|c| rerun_session(&c.log, what_if, &opened.decisions, part));
                    perf::record("whatif_rerun_ms", perf::now_ms() - rerun_started);
                    result.map_err(|e| e.to_string())
                }
                Err(e) => Err(e),
            };
            match result {
                Ok(RerunOutcome { decisions, modes, differences }) => {
                    let trials = opened.trial_starts.len();
                    self.whatif.set(Some(WhatIfRun { trials, end_ns: opened.end_ns, modes, decisions, differences }));
                    perf::record("whatif_ms", perf::now_ms() - started);
                }
                Err(e) => self.error.set(Some(e)),
            }
            self.busy.set(None);
        });
    }

    /// Reads the flow inputs logged since the last read into the packed
    /// log: the whole session the first time, a live session's new chunks
    /// after that. Only the chunks that hold flow inputs are unpacked (a
    /// session writes them apart), and each request's worth is decoded
    /// (protobuf, or an older session's JSON) and packed at once, so an
    /// hour's messages are never held whole. One read at a
    /// time: a second caller waits for the first, then reads what is left.
    pub(super) async fn read_calls(self) -> Result<(), String> {
        while self.calls.with_value(|c| c.reading) {
            pause_ms(50).await;
        }
        let Some(recording) = self.recording() else { return Ok(()) };
        let generation = self.generation.get_value();
        let (from, to) = (self.calls.with_value(|c| c.read_to_ns), recording.end_ns + 1);
        if from >= to {
            return Ok(());
        }
        let started = perf::now_ms();
        let fetch_ms = recording.fetch_ms.get();
        let mut decode_ms = 0.0;
        self.calls.update_value(|c| c.reading = true);
        let same_session = move || self.generation.get_value() == generation;
        let mut failed = None;
        let mut pack = |run: Vec<crate::recording::Message>| {
            let decoding = perf::now_ms();
            if failed.is_none() {
                failed = self.pack(&run).err();
            }
            decode_ms += perf::now_ms() - decoding;
        };
        // A later part of a session goes on from the flow of the parts
        // before it: their calls first, the first time.
        let earlier = if from == 0 { self.read_earlier_parts(&recording, &same_session).await } else { Ok(true) };
        let read = match earlier {
            Ok(true) => recording.each_run(&[topics::FLOW_INPUTS], from, to, &same_session, &mut pack).await,
            other => other,
        };
        if !same_session() {
            return Ok(()); // another session was opened meanwhile: its log is new
        }
        self.calls.update_value(|c| {
            c.reading = false;
            if matches!(read, Ok(true)) && failed.is_none() {
                c.read_to_ns = to;
            } else {
                // Read again from the start next time.
                c.log = CallLog::default();
                c.read_to_ns = 0;
            }
        });
        // The read's time is the fetches', the decoding's and the rest
        // (unpacking the chunks, mostly).
        perf::record("whatif_read_ms", perf::now_ms() - started);
        perf::record("whatif_fetch_ms", recording.fetch_ms.get() - fetch_ms);
        perf::record("whatif_decode_ms", decode_ms);
        perf::record("replay_fetched_bytes", recording.fetched.get() as f64);
        perf::record("whatif_calls", self.calls.with_value(|c| c.log.len()) as f64);
        match (read, failed) {
            (Err(e), _) | (_, Some(e)) => Err(e),
            _ => Ok(()),
        }
    }

    /// Decodes a run of flow-input messages (protobuf, or an older
    /// session's JSON) onto the packed log.
    fn pack(self, run: &[crate::recording::Message]) -> Result<(), String> {
        for m in run {
            packed::decode(&m.channel.message_encoding, &m.data)
                .and_then(|batch| self.calls.try_update_value(|c| c.log.push(&batch)).unwrap_or(Ok(())))
                .map_err(|e| format!("the flow inputs at {:.3} s: {e}", m.log_time as f64 / 1e9))?;
        }
        Ok(())
    }

    /// Of a later part of a session, the calls of every part before it,
    /// oldest first, onto the log: each opened from the server by the id
    /// its successor names (`SessionPart::previous`). `Ok(false)` when
    /// another session was opened meanwhile.
    async fn read_earlier_parts(self, recording: &Recording, wanted: &dyn Fn() -> bool) -> Result<bool, String> {
        let Some(part) = recording.index.part.clone().filter(|p| p.number > 1) else { return Ok(true) };
        if !matches!(recording.source(), Source::Server { .. }) {
            return Err(format!(
                "this file is part {} of session {}: a what-if re-runs the session from its first part, which the \
                 server's copy can reach (or `tandem replay` beside the other parts), not a file opened here",
                part.number, part.session
            ));
        }
        let mut earlier = Vec::new();
        let mut previous = part.previous.clone();
        // At most the parts before it: a chain that loops is damage.
        while let Some(id) = previous.filter(|_| earlier.len() + 1 < part.number as usize) {
            let opened = Recording::open(Source::Server { id: id.clone() })
                .await
                .map_err(|e| format!("{id}, the part this one goes on from: {e}"))?;
            previous = opened.index.part.as_ref().and_then(|p| p.previous.clone());
            earlier.push(opened);
        }
        if earlier.len() + 1 != part.number as usize {
            return Err(format!(
                "part {} of session {} names {} parts before it",
                part.number,
                part.session,
                earlier.len()
            ));
        }
        let mut failed = None;
        let mut pack = |run: Vec<crate::recording::Message>| {
            if failed.is_none() {
                failed = self.pack(&run).err();
            }
        };
        for before in earlier.iter().rev() {
            if !before.each_run(&[topics::FLOW_INPUTS], 0, before.end_ns + 1, wanted, &mut pack).await? {
                return Ok(false);
            }
        }
        failed.map_or(Ok(true), Err)
    }
}
