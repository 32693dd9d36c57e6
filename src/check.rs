//! Derivative checks: central differences against analytic Jacobians, compared element
//! by element (never by norms, which would pass a sign error).
//!
//! The public checker is what the test suite uses for every analytic derivative in the
//! library; users extending the model (a new observation type, a new primitive) can run
//! it on their own code.

use crate::field::PosedModel;
use crate::model::Model;
use crate::observation::{ObservationSet, Scratch};

/// The outcome of comparing an analytic Jacobian with central differences.
#[derive(Debug, Clone, PartialEq)]
pub struct JacobianCheck {
    /// Largest `|analytic − numeric| / scale` over all entries, where `scale` is the
    /// largest magnitude in that entry's row (so near-zero entries are judged against the
    /// row they belong to, not against themselves).
    pub max_relative_error: f64,
    /// Row and column of the worst entry.
    pub worst: (usize, usize),
    /// Analytic and numeric values of the worst entry.
    pub worst_values: (f64, f64),
}

/// Central-difference derivative of the scalar `f` at `x` for each coordinate, with step
/// `h` (relative to `max(1, |x_i|)`).
pub fn central_difference(f: impl Fn(&[f64]) -> f64, x: &[f64], h: f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            let step = h * x[i].abs().max(1.0);
            xp[i] = x[i] + step;
            let fp = f(&xp);
            xp[i] = x[i] - step;
            let fm = f(&xp);
            xp[i] = x[i];
            (fp - fm) / (2.0 * step)
        })
        .collect()
}

/// Compares an analytic Jacobian (row-major, `rows × cols`) with a numeric one.
pub fn compare_jacobians(analytic: &[f64], numeric: &[f64], cols: usize) -> JacobianCheck {
    assert_eq!(analytic.len(), numeric.len());
    let mut out = JacobianCheck {
        max_relative_error: 0.0,
        worst: (0, 0),
        worst_values: (0.0, 0.0),
    };
    for (r, (a_row, n_row)) in analytic.chunks(cols).zip(numeric.chunks(cols)).enumerate() {
        let scale = a_row
            .iter()
            .chain(n_row)
            .fold(0.0f64, |m, v| m.max(v.abs()))
            .max(f64::MIN_POSITIVE);
        for (c, (a, n)) in a_row.iter().zip(n_row).enumerate() {
            let e = (a - n).abs() / scale;
            if e > out.max_relative_error || e.is_nan() {
                out = JacobianCheck {
                    max_relative_error: if e.is_nan() { f64::INFINITY } else { e },
                    worst: (r, c),
                    worst_values: (*a, *n),
                };
            }
        }
    }
    out
}

/// Checks the rows `rows` of an observation set: its linearization at the model state
/// `params` (root, angles and shape, [`crate::pose::ParamLayout`] order) against central
/// differences of its values with step `h`. Returns the comparison and the largest
/// difference between a linearization's value and the set's value (both should be the
/// same number).
pub fn check_observation_set(
    set: &dyn ObservationSet,
    model: &Model,
    params: &[f64],
    rows: &[usize],
    h: f64,
) -> (JacobianCheck, f64) {
    let posed = PosedModel::from_params(model, params);
    let cols = params.len();
    let mut scratch = Scratch::default();
    let mut analytic = vec![0.0; rows.len() * cols];
    let mut numeric = vec![0.0; rows.len() * cols];
    let mut value_error = 0.0f64;
    for (row, &i) in rows.iter().enumerate() {
        let lin = set.linearize(&posed, i, &mut scratch);
        value_error = value_error.max((lin.value - set.value(&posed, i)).abs());
        for (c, d) in lin.columns.iter().zip(lin.derivatives) {
            analytic[row * cols + c] += d;
        }
        let d = central_difference(
            |q| set.value(&PosedModel::from_params(model, q), i),
            params,
            h,
        );
        numeric[row * cols..(row + 1) * cols].copy_from_slice(&d);
    }
    (compare_jacobians(&analytic, &numeric, cols), value_error)
}
