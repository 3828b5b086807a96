//! The cell core: what every workcell runs, simulated, real or imported.
//! Its periods, for now.

/// The control period (s): the UR5e's 500 Hz.
pub const CONTROL_PERIOD_S: f64 = 1.0 / 500.0;
/// The tracking period (s): 30 Hz.
pub const TRACKING_PERIOD_S: f64 = 1.0 / 30.0;
