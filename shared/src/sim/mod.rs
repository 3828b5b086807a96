//! The simulated workcell of the paper's assembly task, and the parts of the
//! robot side that the real server shares with it (kinematics, the velocity
//! limit, perception fusion, the controllers).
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
pub mod controller;
pub mod fusion;
pub mod human;
pub mod noise;
pub mod safety;
pub mod trial;
pub mod ur5e;
pub mod workcell;
pub mod world;
