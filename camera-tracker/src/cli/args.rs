//! Range-checked option values: an out-of-range number is a usage error (exit code 2)
//! naming the option, like any other bad argument.

/// A parser for a finite number in `lo..=hi`.
pub fn number(
    lo: f64,
    hi: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let v: f64 = text.trim().parse().map_err(|_| format!("`{text}` is not a number"))?;
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("{text} is outside {lo}..={hi}"))
        }
    }
}

/// A parser for a finite number in `(lo, hi]` (strictly above `lo`).
pub fn above(
    lo: f64,
    hi: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let v: f64 = text.trim().parse().map_err(|_| format!("`{text}` is not a number"))?;
        if v.is_finite() && v > lo && v <= hi {
            Ok(v)
        } else {
            Err(format!("{text} must be above {lo} and at most {hi}"))
        }
    }
}
