//! The offline tools, end to end: the real `tandem` binary on files, as a
//! user runs it. One test binary for the four areas (one link instead of
//! four); each area is a module of its own.

mod support;

#[path = "cli_eval.rs"]
mod eval;
#[path = "golden.rs"]
mod golden;
#[path = "cli_itvt.rs"]
mod itvt;
#[path = "cli_track.rs"]
mod track;
