//! Every threshold of the ITVT decision flow (paper Sec. V-B), as one value
//! that the CLI, the server and the UI share and validate the same way.
//!
//! Data flow: `T.toml`, `set_thresholds` or the UI's sliders →
//! [`Thresholds::validate`] → [`crate::flow::itvt::Itvt`].

use serde::{Deserialize, Serialize};

pub use crate::field_error::FieldError;

/// The thresholds of Sec. V-B. Probabilities are compared strictly ("above",
/// "below"), durations are in seconds, forces in newtons.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Thresholds {
    /// A region's posterior above this starts the alignment timer.
    pub align_enter: f64,
    /// How long above `align_enter` registers an alignment (s).
    pub align_dwell_s: f64,
    /// An alignment ends when its region falls below this.
    pub align_exit: f64,
    /// `P(cooperation)` above this starts the cooperation timer.
    pub coop_enter: f64,
    /// How long above `coop_enter` detects cooperation (s).
    pub coop_dwell_s: f64,
    /// `P(abnormal)` above this starts the abnormal timer.
    pub abnormal_enter: f64,
    /// How long above `abnormal_enter` detects an abnormal case (s).
    pub abnormal_dwell_s: f64,
    /// A force above this, while approaching, is contact: guidance starts (N).
    pub contact_force_n: f64,
    /// A force below this during guidance starts the release timer (N).
    pub release_force_n: f64,
    /// How long below `release_force_n` is a release (s).
    pub release_dwell_s: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            align_enter: 0.8,
            align_dwell_s: 2.0,
            align_exit: 0.25,
            coop_enter: 0.9,
            coop_dwell_s: 0.5,
            abnormal_enter: 0.8,
            abnormal_dwell_s: 1.0,
            contact_force_n: 20.0,
            release_force_n: 3.0,
            release_dwell_s: 1.5,
        }
    }
}

/// Longest dwell accepted (s): longer ones are almost surely a unit mistake.
pub const MAX_DWELL_S: f64 = 60.0;
/// Largest contact force accepted (N): well above what a UR5e's sensor reads
/// from a hand.
pub const MAX_FORCE_N: f64 = 500.0;

/// The valid range of one field, for UIs that draw sliders.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
pub struct Range {
    pub field: &'static str,
    pub min: f64,
    pub max: f64,
    /// Whether `min` itself is allowed.
    pub min_inclusive: bool,
    pub unit: &'static str,
}

impl Thresholds {
    /// The static ranges of every field. Two fields are further bounded by
    /// another: `align_exit < align_enter` and `release_force_n < contact_force_n`.
    pub const RANGES: [Range; 10] = [
        Range::prob("align_enter"),
        Range::dwell("align_dwell_s"),
        Range { min_inclusive: true, ..Range::prob("align_exit") },
        Range::prob("coop_enter"),
        Range::dwell("coop_dwell_s"),
        Range::prob("abnormal_enter"),
        Range::dwell("abnormal_dwell_s"),
        Range::force("contact_force_n", false),
        Range::force("release_force_n", true),
        Range::dwell("release_dwell_s"),
    ];

    /// Every field by its name (the serde key, as [`Thresholds::RANGES`]
    /// names it) and its value, in the order of `RANGES`.
    pub fn fields(&self) -> [(&'static str, f64); 10] {
        let values = self.values();
        std::array::from_fn(|i| (Self::RANGES[i].field, values[i]))
    }

    fn values(&self) -> [f64; 10] {
        [
            self.align_enter,
            self.align_dwell_s,
            self.align_exit,
            self.coop_enter,
            self.coop_dwell_s,
            self.abnormal_enter,
            self.abnormal_dwell_s,
            self.contact_force_n,
            self.release_force_n,
            self.release_dwell_s,
        ]
    }

    /// Checks every field against its range, then the two cross-field bounds.
    pub fn validate(&self) -> Result<(), FieldError> {
        for (range, value) in Self::RANGES.iter().zip(self.values()) {
            range.check(value)?;
        }
        if self.align_exit >= self.align_enter {
            return Err(FieldError {
                field: "align_exit",
                value: self.align_exit,
                expected: format!("a probability in [0, align_enter = {})", self.align_enter),
            });
        }
        if self.release_force_n >= self.contact_force_n {
            return Err(FieldError {
                field: "release_force_n",
                value: self.release_force_n,
                expected: format!("a force in [0, contact_force_n = {}) N", self.contact_force_n),
            });
        }
        Ok(())
    }
}

impl Range {
    const fn prob(field: &'static str) -> Range {
        Range { field, min: 0.0, max: 1.0, min_inclusive: false, unit: "" }
    }

    const fn dwell(field: &'static str) -> Range {
        Range { field, min: 0.0, max: MAX_DWELL_S, min_inclusive: true, unit: "s" }
    }

    const fn force(field: &'static str, min_inclusive: bool) -> Range {
        Range { field, min: 0.0, max: MAX_FORCE_N, min_inclusive, unit: "N" }
    }

    /// Whether `value` is inside this field's own range.
    pub fn contains(&self, value: f64) -> bool {
        let above_min = if self.min_inclusive { value >= self.min } else { value > self.min };
        value.is_finite() && above_min && value <= self.max
    }

    fn check(&self, value: f64) -> Result<(), FieldError> {
        if self.contains(value) {
            return Ok(());
        }
        let open = if self.min_inclusive { '[' } else { '(' };
        let unit = if self.unit.is_empty() { String::new() } else { format!(" {}", self.unit) };
        Err(FieldError {
            field: self.field,
            value,
            expected: format!("a number in {open}{}, {}]{unit}", self.min, self.max),
        })
    }
}

/// A partial threshold update: the fields given replace the current ones.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ThresholdsPatch {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub align_enter: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub align_dwell_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub align_exit: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coop_enter: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coop_dwell_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub abnormal_enter: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub abnormal_dwell_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact_force_n: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub release_force_n: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub release_dwell_s: Option<f64>,
}

impl ThresholdsPatch {
    /// `current` with the given fields replaced, validated as a whole.
    pub fn apply(&self, current: &Thresholds) -> Result<Thresholds, FieldError> {
        let t = Thresholds {
            align_enter: self.align_enter.unwrap_or(current.align_enter),
            align_dwell_s: self.align_dwell_s.unwrap_or(current.align_dwell_s),
            align_exit: self.align_exit.unwrap_or(current.align_exit),
            coop_enter: self.coop_enter.unwrap_or(current.coop_enter),
            coop_dwell_s: self.coop_dwell_s.unwrap_or(current.coop_dwell_s),
            abnormal_enter: self.abnormal_enter.unwrap_or(current.abnormal_enter),
            abnormal_dwell_s: self.abnormal_dwell_s.unwrap_or(current.abnormal_dwell_s),
            contact_force_n: self.contact_force_n.unwrap_or(current.contact_force_n),
            release_force_n: self.release_force_n.unwrap_or(current.release_force_n),
            release_dwell_s: self.release_dwell_s.unwrap_or(current.release_dwell_s),
        };
        t.validate()?;
        Ok(t)
    }

    pub fn is_empty(&self) -> bool {
        *self == ThresholdsPatch::default()
    }

    /// Sets one field by its name (the serde key); `false` for a name that
    /// is no threshold.
    pub fn set(&mut self, field: &str, value: f64) -> bool {
        let slot = match field {
            "align_enter" => &mut self.align_enter,
            "align_dwell_s" => &mut self.align_dwell_s,
            "align_exit" => &mut self.align_exit,
            "coop_enter" => &mut self.coop_enter,
            "coop_dwell_s" => &mut self.coop_dwell_s,
            "abnormal_enter" => &mut self.abnormal_enter,
            "abnormal_dwell_s" => &mut self.abnormal_dwell_s,
            "contact_force_n" => &mut self.contact_force_n,
            "release_force_n" => &mut self.release_force_n,
            "release_dwell_s" => &mut self.release_dwell_s,
            _ => return false,
        };
        *slot = Some(value);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_field_name_is_its_serde_key_and_a_patch_sets_it_by_name() {
        let thresholds = Thresholds::default();
        let json = serde_json::to_value(thresholds).unwrap();
        let keys: Vec<&str> = json.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys.len(), 10);
        for (field, value) in thresholds.fields() {
            assert_eq!(json[field], value, "{field}");
            let mut patch = ThresholdsPatch::default();
            assert!(patch.set(field, value + 0.01), "{field}");
            assert_eq!(serde_json::to_value(patch).unwrap(), serde_json::json!({ field: value + 0.01 }), "{field}");
        }
        assert!(!ThresholdsPatch::default().set("align_entr", 0.5), "a misspelt name");
    }

    #[test]
    fn defaults_are_the_papers_and_valid() {
        let t = Thresholds::default();
        assert_eq!(t.values(), [0.8, 2.0, 0.25, 0.9, 0.5, 0.8, 1.0, 20.0, 3.0, 1.5]);
        t.validate().unwrap();
    }

    type Mutation = fn(&mut Thresholds);

    #[test]
    fn each_field_is_checked_and_named() {
        let cases: [(Mutation, &str); 6] = [
            (|t| t.align_enter = 1.2, "align_enter"),
            (|t| t.coop_enter = 0.0, "coop_enter"),
            (|t| t.abnormal_dwell_s = -1.0, "abnormal_dwell_s"),
            (|t| t.release_dwell_s = f64::NAN, "release_dwell_s"),
            (|t| t.contact_force_n = 0.0, "contact_force_n"),
            (|t| t.align_dwell_s = 61.0, "align_dwell_s"),
        ];
        for (mutate, field) in cases {
            let mut t = Thresholds::default();
            mutate(&mut t);
            assert_eq!(t.validate().unwrap_err().field, field);
        }
    }

    #[test]
    fn cross_field_bounds_hold() {
        let t = Thresholds { align_exit: 0.8, ..Thresholds::default() };
        let e = t.validate().unwrap_err();
        assert_eq!(e.field, "align_exit");
        assert!(e.expected.contains("align_enter = 0.8"), "{e}");
        let t = Thresholds { release_force_n: 25.0, ..Thresholds::default() };
        assert_eq!(t.validate().unwrap_err().field, "release_force_n");
    }

    #[test]
    fn the_message_says_the_range() {
        let t = Thresholds { contact_force_n: 900.0, ..Thresholds::default() };
        assert_eq!(
            t.validate().unwrap_err().to_string(),
            "contact_force_n = 900 is out of range: expected a number in (0, 500] N"
        );
    }
}
