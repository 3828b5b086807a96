//! Thresholds as the panels edit them: field → value maps, the fields of a
//! draft that changed as one `set_thresholds` patch, and a valid range as
//! text.

use std::collections::BTreeMap;

use tandem_shared::Thresholds;
use tandem_shared::flow::thresholds::ThresholdsPatch;
use tandem_shared::protocol::ThresholdRange;

/// Thresholds as field → value, the shape the ranges name them in.
pub fn as_map(t: &Thresholds) -> BTreeMap<String, f64> {
    t.fields().into_iter().map(|(field, value)| (field.to_owned(), value)).collect()
}

/// The fields of `draft` that differ from `current`, as a patch; none when
/// nothing changed or a field is unknown.
pub fn patch(draft: &BTreeMap<String, f64>, current: &BTreeMap<String, f64>) -> Option<ThresholdsPatch> {
    let mut patch = ThresholdsPatch::default();
    for (field, value) in draft.iter().filter(|(k, v)| current.get(*k) != Some(v)) {
        if !patch.set(field, *value) {
            return None;
        }
    }
    (!patch.is_empty()).then_some(patch)
}

/// A valid range as the panels print it: `(0, 1] s`.
pub fn range_text(r: &ThresholdRange) -> String {
    let open = if r.min_inclusive { "[" } else { "(" };
    format!("{open}{}, {}] {}", r.min, r.max, r.unit)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_patch_holds_only_the_fields_that_changed() {
        let current = as_map(&Thresholds::default());
        assert_eq!(patch(&current, &current), None, "nothing changed");
        let mut draft = current.clone();
        draft.insert("align_enter".into(), 0.7);
        let changed = patch(&draft, &current).unwrap();
        let mut expected = ThresholdsPatch::default();
        assert!(expected.set("align_enter", 0.7));
        assert_eq!(changed, expected);
        draft.insert("no_such_threshold".into(), 1.0);
        assert_eq!(patch(&draft, &current), None, "an unknown field is no patch");
    }
}
