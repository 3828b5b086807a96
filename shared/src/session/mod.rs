//! Recorded sessions: the channels a session file holds, and what-if
//! replay of the recorded flow calls. Built on [`crate::sim`] (a replayed
//! simulated trial re-runs its world) and everything below it.
//!
//! | module | what it is |
//! |---|---|
//! | [`file`] | reading session files that may be damaged or hostile: bounded, never a panic |
//! | [`index`] | a session's index: decisions, trial starts, actions, notes, study, its part |
//! | [`topics`] | the session file's channel names, one place for the recorder and the readers |
//! | [`metrics`] | Table I's per-trial metrics from a session's recorded streams |
//! | [`replay`] | what-if replay: recorded flow inputs re-run with other thresholds |

pub mod file;
pub mod index;
pub mod metrics;
pub mod replay;
pub mod topics;
