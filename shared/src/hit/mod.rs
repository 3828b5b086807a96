//! Hierarchical Intention Tracking (paper Sec. III-IV): one intention tree
//! tracked over a wrist trajectory. The bottom layer: it knows nothing of
//! workcells, robots or the IT/VT flow.
//!
//! Data flow of one tracking step ([`tracker`]):
//!
//! ```text
//! wrist sample ─▶ motion (dt, v_t) ─▶ behaviour model (Eq. 13-15, 17) ─▶ HIT filter (Eq. 6-11) ─▶ posteriors
//! ```
//!
//! | module | what it is |
//! |---|---|
//! | [`tree`] | intention trees: JSON form, validation, breadth-first layout |
//! | [`behavior`] | the Gaussian human behaviour model (Eq. 13-15, 17) |
//! | [`motion`] | wrist history: `dt` and the windowed speed `v_t` |
//! | [`filter`] | the HIT filter (Eq. 6-11, Algorithm 1) |
//! | [`tracker`] | one tree over one trajectory (`tandem track`) |
//! | [`trajectory`] | the trajectory CSV format, read from any bytes |

pub mod behavior;
pub mod filter;
pub mod motion;
pub mod tracker;
pub mod trajectory;
pub mod tree;
