//! The robot side of a workcell, shared by the simulated and the real one:
//! the UR5e's kinematics, the velocity limit, the controllers, perception
//! fusion, the workcell file, and the cell core that runs them with the
//! flow ([`core`]). Built on [`crate::flow`]; knows nothing of the
//! simulated human (that is [`crate::sim`], above it).
//!
//! | module | what it is |
//! |---|---|
//! | [`ur5e`] | Denavit-Hartenberg kinematics, Jacobian, damped least squares |
//! | [`safety`] | the joint velocity limit, the last stage before the joints |
//! | [`controller`] | the Coexistence and Cooperation modules (Sec. V-B) |
//! | [`camera`] | a camera's configuration, and its points as base-frame detections |
//! | [`fusion`] | the Kalman filter that fuses the cameras' wrist detections |
//! | [`workcell`] | the workcell file (TOML): regions, robot, cameras, fusion |
//! | [`core`] | one cell's loop: fusion, the 30 Hz tick, the flow, the task queue, the controller |
//! | [`streams`] | what the real cell hears: streams, freshness limits, checked inputs, safety events |
//! | [`hold`] | where a position hold holds the arm, for the cell and the ROS node's watchdog |
//! | [`measure`] | what Table I measures, defined once: path length, the human's force and work |
//! | [`real_cell`] | the real workcell: the core behind input freshness and holds |

pub mod camera;
pub mod controller;
pub mod core;
pub mod fusion;
pub mod hold;
pub mod measure;
pub mod real_cell;
pub mod safety;
pub mod streams;
pub mod ur5e;
pub mod workcell;
