//! Range-checked option values: an out-of-range number is a usage error (exit code 2)
//! naming the option, like any other bad argument.

/// A parser for a finite number in `lo..=hi` (`lo` itself excluded when `open_lo`).
fn checked(
    lo: f64,
    hi: f64,
    open_lo: bool,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let v: f64 = text.trim().parse().map_err(|_| format!("`{text}` is not a number"))?;
        let above_lo = if open_lo { v > lo } else { v >= lo };
        if v.is_finite() && above_lo && v <= hi {
            Ok(v)
        } else if open_lo {
            Err(format!("{text} must be above {lo} and at most {hi}"))
        } else {
            Err(format!("{text} is outside {lo}..={hi}"))
        }
    }
}

/// A parser for a finite number in `lo..=hi`.
pub fn number(
    lo: f64,
    hi: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    checked(lo, hi, false)
}

/// A parser for a finite number in `(lo, hi]` (strictly above `lo`).
pub fn above(
    lo: f64,
    hi: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    checked(lo, hi, true)
}
