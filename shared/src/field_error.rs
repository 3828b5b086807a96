//! The one error of a validated input: a field, the value it was given,
//! and what it expects. Thresholds, behaviour parameters and the protocol's
//! range checks all report through it, so a UI or a log names the field the
//! same way whichever check refused it.

use serde::Serialize;

/// A value outside what its field allows.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
#[error("{field} = {value} is out of range: expected {expected}")]
pub struct FieldError {
    /// The field's name, as in the file or message it came from.
    pub field: &'static str,
    pub value: f64,
    /// The allowed values, in words ("a probability in (0, 1]").
    pub expected: String,
}
