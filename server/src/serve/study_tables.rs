//! The Study page's tables while `tandem serve --study` runs
//! (`study_tables`: `tandem_shared::protocol::tables`).
//!
//! They are `tandem study report`'s, made from the study folder as that
//! command makes them (`crate::study::report`, `crate::study::tables`), on
//! the blocking pool, never on the control loop's path. They are made at
//! start and again whenever the recorder finishes a part of the session
//! (with `--study` it does after each trial's end:
//! `crate::record::Parts::after_trial`) or an answer is written. A
//! [`ReadCache`] kept between makings reads each finished file once, so
//! that a trial's end costs the reading of that trial's part and the
//! statistics, not the study's every recording.
//!
//! Only the newest tables are kept (a `watch`): a client that is slow to
//! take them gets the newest when it can. Tables that cannot be made (a
//! damaged answers file, say) leave the last ones standing, with the
//! error beside them. The websocket writer sends them to operators only.

use std::sync::Arc;
use std::time::Instant;

use tandem_shared::protocol::tables::StudyTables;
use tokio::sync::{Notify, watch};

use super::AppState;
use crate::study::ReadCache;

/// The newest tables, and the wake-up for new answers.
pub struct TablesFeed {
    latest: watch::Sender<Option<Arc<StudyTables>>>,
    answers_written: Notify,
}

impl Default for TablesFeed {
    fn default() -> Self {
        TablesFeed { latest: watch::channel(None).0, answers_written: Notify::new() }
    }
}

impl TablesFeed {
    pub fn subscribe(&self) -> watch::Receiver<Option<Arc<StudyTables>>> {
        self.latest.subscribe()
    }

    /// The newest tables, if any were made.
    pub fn latest(&self) -> Option<Arc<StudyTables>> {
        self.latest.borrow().clone()
    }

    /// An answer was written: Table III changed.
    pub fn answers_written(&self) {
        self.answers_written.notify_one();
    }
}

/// Makes the tables at start and whenever `parts_finished` moves on or an
/// answer is written, until the recorder ends.
pub async fn follow(state: Arc<AppState>, mut parts_finished: watch::Receiver<u64>) {
    let Some(run) = state.study_run.as_ref() else { return };
    let mut cache = ReadCache::default();
    loop {
        let dir = run.dir.clone();
        let started = Instant::now();
        let taken = std::mem::take(&mut cache);
        let made = tokio::task::spawn_blocking(move || {
            let mut cache = taken;
            let report = crate::study::report::report_with(&dir, &mut cache);
            (report.map(|r| crate::study::tables::study_tables(&r)), cache)
        })
        .await;
        let ms = started.elapsed().as_secs_f64() * 1e3;
        match made {
            Ok((Ok(tables), kept)) => {
                cache = kept;
                tracing::info!(trials = tables.trials, ms = format!("{ms:.0}"), "study tables made");
                state.tables.latest.send_replace(Some(Arc::new(tables)));
            }
            Ok((Err(e), kept)) => {
                cache = kept;
                tracing::warn!("the study's tables cannot be made: {e:#}");
                let mut tables = state.tables.latest().map_or_else(|| empty(&run.plan.study), |t| (*t).clone());
                tables.error = Some(format!("{e:#}"));
                state.tables.latest.send_replace(Some(Arc::new(tables)));
            }
            // A panic in the making: the cache went with it.
            Err(e) => tracing::error!("making the study's tables failed: {e}"),
        }
        tokio::select! {
            changed = parts_finished.changed() => if changed.is_err() { return },
            () = state.tables.answers_written.notified() => {}
        }
    }
}

fn empty(study: &str) -> StudyTables {
    StudyTables {
        study: study.to_owned(),
        trials: 0,
        valid: 0,
        error: None,
        tables: Vec::new(),
        plots: Vec::new(),
        trial_list: Default::default(),
    }
}
