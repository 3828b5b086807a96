//! Tandem's decision code: Hierarchical Intention Tracking with switching
//! trees (HIT-ITVT), from the paper in `shared/paper` (Sec. III-V).
//!
//! This crate is pure and deterministic: no I/O, no threads, no clock. Time
//! is an input. It builds for `wasm32-unknown-unknown`, so the server, the
//! simulator, the replay and the browser run the same decisions on the same
//! inputs, to the bit (transcendental functions come from `libm`, not the
//! platform).
//!
//! The layers, bottom up. Each is a folder with its own module doc, and
//! uses only the layers below it (`shared/tests/layers.rs` fails on an
//! import that goes up or sideways):
//!
//! | layer | what it is |
//! |---|---|
//! | [`hit`] | intention trees, the behaviour model and the HIT filter (Sec. III-IV) |
//! | [`flow`] | regions, thresholds and the IT/VT switching flow (Fig. 5), and its call log |
//! | [`robot`] | the UR5e, the velocity limit, controllers, fusion, the workcell file, the cell core, the real cell |
//! | [`sim`] | the simulated human, cameras and world, a trial and its metrics, the tree lab |
//! | [`protocol`] | the websocket messages between `tandem serve` and its clients |
//! | [`session`] | recorded sessions (the live system's inputs and protocol frames): their channels and schemas, what-if replay |
//! | [`study`] | a study's plan: participants, their orders of the systems (Williams designs), blocks and trials |
//!
//! Beside them, four helpers that use nothing of the crate: [`format`](mod@format)
//! (numbers as `tandem track` prints them), [`ordered_map`] and [`xyz`]
//! (serde forms), and [`field_error`] (the one error of a validated field).

pub mod field_error;
pub mod flow;
pub mod format;
pub mod hit;
pub mod ordered_map;
pub mod protocol;
pub mod robot;
pub mod session;
pub mod sim;
pub mod study;
pub mod xyz;

pub use flow::cell::Region;
pub use flow::itvt::{Event, EventKind, Flow, Itvt, ItvtConfig, Mode, Snapshot, Tree};
pub use flow::thresholds::Thresholds;
pub use hit::behavior::BehaviorParams;
pub use hit::filter::HitFilter;
pub use hit::tracker::{Observation, Tracker};
pub use hit::tree::{Goal, IntentionTree, NodeId, NodeSpec};
