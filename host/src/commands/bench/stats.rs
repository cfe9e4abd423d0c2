//! The one rule every bench prints its figures with: nearest-rank percentiles.

/// The `p` quantile of `xs` (0.5: the median), nearest rank; NaN when empty. The one rule
/// every bench prints its figures with.
pub fn percentile(xs: &[f64], p: f64) -> f64 {
    let mut sorted = xs.to_vec();
    sorted.sort_by(f64::total_cmp);
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// The median of `xs`.
pub fn median(xs: &[f64]) -> f64 {
    percentile(xs, 0.5)
}
