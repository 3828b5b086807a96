//! Tandem's decision code: Hierarchical Intention Tracking with switching
//! trees (HIT-ITVT), from the paper in `shared/paper` (Sec. III-V).
//!
//! This crate is pure and deterministic: no I/O, no threads, no clock. Time
//! is an input. It builds for `wasm32-unknown-unknown`, so the server, the
//! simulator, the replay and the browser run the same decisions on the same
//! inputs, to the bit (transcendental functions come from `libm`, not the
//! platform).
//!
//! The layers, bottom up:
//!
//! | module | what it is |
//! |---|---|
//! | [`tree`] | intention trees: JSON form, validation, breadth-first layout |
//! | [`behavior`] | the Gaussian human behaviour model (Eq. 13-15, 17) |
//! | [`motion`] | wrist history: `dt` and the windowed speed `v_t` |
//! | [`filter`] | the HIT filter (Eq. 6-11, Algorithm 1) |
//! | [`tracker`] | one tree over one trajectory (`tandem track`) |
//! | [`trajectory`] | the trajectory CSV format, read from any bytes |
//! | [`format`] | numbers as `tandem track` prints them (12 significant digits) |
//! | [`cell`] | goal regions and the IT/VT trees built from them |
//! | [`thresholds`] | every threshold of Sec. V-B, validated |
//! | [`itvt`] | the IT/VT switching flow of Fig. 5 (`tandem itvt`) |
//! | [`sim`] | the simulated workcell: UR5e, controllers, human, cameras, fusion |
//! | [`protocol`] | the websocket messages between `tandem serve` and its clients |
//! | [`replay`] | what-if replay: recorded flow inputs re-run with other thresholds |
//! | [`lab`] | the tree lab's runs: every node's Eq. 6-8 and 11 at every sample |

pub mod behavior;
pub mod cell;
pub mod filter;
pub mod format;
pub mod itvt;
pub mod lab;
pub mod motion;
pub mod ordered_map;
pub mod protocol;
pub mod real_cell;
pub mod replay;
pub mod sim;
pub mod thresholds;
pub mod tracker;
pub mod trajectory;
pub mod tree;
pub mod xyz;

pub use behavior::BehaviorParams;
pub use cell::Region;
pub use filter::HitFilter;
pub use itvt::{Event, EventKind, Flow, Itvt, ItvtConfig, Mode, Snapshot, Tree};
pub use thresholds::Thresholds;
pub use tracker::{Observation, Tracker};
pub use tree::{Goal, IntentionTree, NodeId, NodeSpec};
