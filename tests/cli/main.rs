//! The offline tools, end to end: the real `tandem` binary on files, as a
//! user runs it. One test binary for the six areas (one link instead of
//! six); each area is a module of its own.

#[path = "../support/mod.rs"]
mod support;

mod eval;
mod golden;
mod itvt;
mod study;
mod track;
mod users;
