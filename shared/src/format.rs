//! Number formatting for CSV output: a fixed number of significant digits,
//! plain decimals where they read well and exponents where they do not
//! (like C's `%#.12g`, which Rust's formatter lacks).

/// Significant digits of every posterior `tandem track` prints. Twelve
/// keeps round-off far below the 1e-9 at which outputs are compared.
pub const SIGNIFICANT_DIGITS: usize = 12;

/// `value` with `digits` significant digits, `%g` style.
pub fn significant(value: f64, digits: usize) -> String {
    if value == 0.0 || !value.is_finite() {
        return value.to_string();
    }
    let digits = digits.max(1);
    let scientific = format!("{:.*e}", digits - 1, value);
    let exponent: i32 =
        scientific.rsplit_once('e').and_then(|(_, e)| e.parse().ok()).expect("`{:e}` always writes an exponent");
    if exponent < -5 || exponent >= digits as i32 {
        return scientific;
    }
    // Trailing zeros are kept: every value shows all its significant digits.
    let decimals = (digits as i32 - 1 - exponent).max(0) as usize;
    format!("{value:.decimals$}")
}

/// A time stamp as read: the shortest text that parses back to the same
/// number (`0.033333` stays `0.033333`).
pub fn time(value: f64) -> String {
    value.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_decimals_with_twelve_significant_digits() {
        assert_eq!(significant(1.0 / 3.0, 12), "0.333333333333");
        assert_eq!(significant(0.5, 12), "0.500000000000");
        assert_eq!(significant(1.0, 12), "1.00000000000");
        assert_eq!(significant(0.012345678901234, 12), "0.0123456789012");
        assert_eq!(significant(0.0, 12), "0");
        assert_eq!(time(0.033333), "0.033333");
    }

    #[test]
    fn exponents_for_tiny_values() {
        assert_eq!(significant(1.0 / 3.0 * 1e-7, 12), "3.33333333333e-8");
        let parsed: f64 = significant(2.0e-300, 12).parse().unwrap();
        assert_eq!(parsed, 2.0e-300);
    }

    #[test]
    fn round_trip_error_is_far_below_1e_9() {
        for v in [0.1234567890123456, 0.999999999999, 1e-5 / 7.0] {
            let back: f64 = significant(v, SIGNIFICANT_DIGITS).parse().unwrap();
            assert!((back - v).abs() <= v * 1e-11, "{v} -> {back}");
        }
    }
}
