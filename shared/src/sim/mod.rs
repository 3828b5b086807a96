//! The simulated workcell of the paper's assembly task: the human, the
//! cameras, the contact, the score, on top of the cell core that the real
//! workcell shares ([`crate::robot`]), and the tree lab's runs.
//!
//! Everything here is seeded and pure: the same seed gives the same trial,
//! natively and in the browser.
//!
//! Data flow inside one trial ([`world`], stepped to the end by [`trial`]):
//!
//! ```text
//! human ──wrist──▶ cameras ──▶ fusion ──▶ ITVT flow ──▶ controller ──▶ limit ──▶ UR5e
//!   ▲  ◀──────────── hand force, end-effector, what the robot does ─────────────┘
//! ```

pub mod camera;
pub mod human;
pub mod lab;
pub mod noise;
pub mod participant;
pub mod score;
pub mod trial;
pub mod world;
