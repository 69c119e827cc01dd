//! Evaluation: pose accuracy (`pose`), image quality (`image`) and surface
//! accuracy (`geometry`), each against ground truth.

pub mod geometry;
pub mod image;
pub mod matches;
pub mod pose;

/// The median of `v` (the mean of the two middle values for an even
/// count); NaN when `v` is empty.
pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
