//! Weighted, bounded Levenberg–Marquardt (docs/method.md §3, "Solver").
//!
//! The solver knows nothing about bodies or cameras. A [`Problem`] supplies the cost
//! `½ Σ rᵢ²` with the Gauss–Newton normal equations `H = JᵀJ`, `g = Jᵀr` over a chosen
//! subset of its parameters (the problem assembles them itself, so that it can exploit
//! the sparsity of its Jacobian rows). Each iteration solves
//!
//! ```text
//! (H + μ · diag(H)) δ = −g          Marquardt scaling
//! ```
//!
//! over the free parameters that are not held by an active bound (a parameter sitting on
//! its bound whose gradient pushes it outward), projects `x + δ` onto the box
//! `[lower, upper]` (joint limits), and accepts the step when the cost decreases. The
//! damping follows Nielsen's rule on the gain ratio `ρ = actual / predicted decrease`.
//!
//! The normal matrix comes in the storage the problem chooses ([`NormalMatrix`]): dense
//! (nalgebra's Cholesky) for small problems, or [`BlockArrow`] for fits over many frames
//! that share a few parameters, whose normal equations are block-banded with a dense
//! border and are solved by block elimination in time linear in the frame count.
//!
//! Hand-written because no maintained crate offers weights, box constraints and
//! problem-assembled normal equations together; the linear algebra is nalgebra's.
//! Deterministic: same input, same output.

mod block;

pub use block::{BlockArrow, StructureError};

use nalgebra::{DMatrix, DVector};

/// A symmetric positive semi-definite normal matrix `H = JᵀJ` in some storage.
pub trait NormalMatrix {
    /// Number of rows (and columns).
    fn dim(&self) -> usize;
    /// The diagonal `H_kk`.
    fn diagonal_entries(&self) -> Vec<f64>;
    /// `H x`.
    fn mul_vector(&self, x: &DVector<f64>) -> DVector<f64>;
    /// Solves `(H + diag(damping)) x = rhs` over the positions `k` with `open[k]`,
    /// holding the others at zero (they come back as zeros); `None` when the damped
    /// system is not positive definite.
    fn solve_damped(
        &self,
        open: &[bool],
        damping: &[f64],
        rhs: &DVector<f64>,
    ) -> Option<DVector<f64>>;
}

impl NormalMatrix for DMatrix<f64> {
    fn dim(&self) -> usize {
        self.nrows()
    }

    fn diagonal_entries(&self) -> Vec<f64> {
        self.diagonal().iter().copied().collect()
    }

    fn mul_vector(&self, x: &DVector<f64>) -> DVector<f64> {
        self * x
    }

    fn solve_damped(
        &self,
        open: &[bool],
        damping: &[f64],
        rhs: &DVector<f64>,
    ) -> Option<DVector<f64>> {
        let idx: Vec<usize> = (0..self.nrows()).filter(|&k| open[k]).collect();
        let m = idx.len();
        let mut a = DMatrix::zeros(m, m);
        let mut b = DVector::zeros(m);
        for (r, &kr) in idx.iter().enumerate() {
            for (c, &kc) in idx.iter().enumerate() {
                a[(r, c)] = self[(kr, kc)];
            }
            a[(r, r)] += damping[kr];
            b[r] = rhs[kr];
        }
        let x = a.cholesky()?.solve(&b);
        let mut out = DVector::zeros(self.nrows());
        for (r, &k) in idx.iter().enumerate() {
            out[k] = x[r];
        }
        Some(out)
    }
}

/// Gauss–Newton normal equations over the free parameters, in the order given.
#[derive(Debug, Clone)]
pub struct NormalEquations<M = DMatrix<f64>> {
    /// `JᵀJ` (symmetric).
    pub hessian: M,
    /// `Jᵀr`.
    pub gradient: DVector<f64>,
    /// `½ Σ rᵢ²` at the evaluation point.
    pub cost: f64,
}

/// A nonlinear least-squares problem.
pub trait Problem {
    /// The storage of its normal matrix.
    type Matrix: NormalMatrix;
    /// Normal equations (and the cost `½ Σ rᵢ²`) at `params`, the full parameter vector,
    /// restricted to the parameters `free` (indices into `params`, in this order).
    fn normal_equations(&mut self, params: &[f64], free: &[usize])
    -> NormalEquations<Self::Matrix>;
}

/// The damping never falls below this: with Marquardt scaling, smaller values change
/// nothing but make a rejected step's recovery take dozens of doublings.
const MIN_DAMPING: f64 = 1e-7;

/// Options of [`solve`]; every field has a default.
#[derive(Debug, Clone)]
pub struct LmOptions {
    /// Iteration cap (accepted and rejected steps both count). Default 50.
    pub max_iterations: usize,
    /// Initial damping `μ₀`, relative (Marquardt scaling). Default 1e-3.
    pub initial_damping: f64,
    /// Stop when no parameter changes by more than this in a step (radians, metres).
    /// Default 1e-6.
    pub step_tolerance: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction. Default 1e-9.
    pub cost_tolerance: f64,
    /// Stop when the largest gradient component of the unbound free parameters is below
    /// this. Default 1e-12.
    pub gradient_tolerance: f64,
    /// Floor of the Marquardt scaling diagonal, relative to its largest entry, so that
    /// parameters the data do not see still get damped. Default 1e-9.
    pub min_diagonal: f64,
    /// Largest change of any one parameter in one step (radians for angles, metres for
    /// positions); larger components are clipped. A trust region for directions the data
    /// barely constrain, where Gauss–Newton steps are unreliable. Default 0.25.
    pub max_step: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 50,
            initial_damping: 1e-3,
            step_tolerance: 1e-6,
            cost_tolerance: 1e-9,
            gradient_tolerance: 1e-12,
            min_diagonal: 1e-9,
            max_step: 0.25,
        }
    }
}

/// Why the solver stopped. Not converging is a result, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Termination {
    /// The step became negligible.
    StepTolerance,
    /// The cost stopped decreasing.
    CostTolerance,
    /// The gradient vanished.
    GradientTolerance,
    /// The iteration cap was reached.
    MaxIterations,
    /// No step lowered the cost even with very large damping.
    NoProgress,
    /// Nothing to solve: no free parameter.
    NothingFree,
    /// The cost or its derivatives were not finite at the start.
    NonFinite,
}

impl Termination {
    /// Whether the stop means convergence (as opposed to running out of budget or
    /// being unable to proceed).
    pub fn converged(self) -> bool {
        matches!(
            self,
            Termination::StepTolerance
                | Termination::CostTolerance
                | Termination::GradientTolerance
        )
    }
}

/// What a solve did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub iterations: usize,
    /// Accepted steps.
    pub accepted: usize,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub termination: Termination,
    /// Final damping.
    pub damping: f64,
}

/// Minimises `problem` over the parameters `free` of `params`, in place, keeping each
/// within `[lower[i], upper[i]]` (use ±∞ for unbounded).
pub fn solve<P: Problem>(
    problem: &mut P,
    params: &mut [f64],
    free: &[usize],
    lower: &[f64],
    upper: &[f64],
    options: &LmOptions,
) -> Report {
    for &i in free {
        params[i] = params[i].clamp(lower[i], upper[i]);
    }
    let mut ne = problem.normal_equations(params, free);
    let mut report = Report {
        iterations: 0,
        accepted: 0,
        initial_cost: ne.cost,
        final_cost: ne.cost,
        termination: Termination::MaxIterations,
        damping: options.initial_damping,
    };
    if free.is_empty() {
        report.termination = Termination::NothingFree;
        return report;
    }
    if !ne.cost.is_finite() || ne.gradient.iter().any(|g| !g.is_finite()) {
        report.termination = Termination::NonFinite;
        return report;
    }
    let mut mu = options.initial_damping;
    let mut nu = 2.0;
    let mut trial = params.to_vec();
    while report.iterations < options.max_iterations {
        report.iterations += 1;
        // Active bounds: on the bound, with the descent direction pointing outward.
        let active: Vec<bool> = free
            .iter()
            .enumerate()
            .map(|(k, &i)| {
                let g = ne.gradient[k];
                (params[i] <= lower[i] && g > 0.0) || (params[i] >= upper[i] && g < 0.0)
            })
            .collect();
        let inactive: Vec<usize> = (0..free.len()).filter(|&k| !active[k]).collect();
        let g_max = inactive
            .iter()
            .map(|&k| ne.gradient[k].abs())
            .fold(0.0, f64::max);
        if g_max <= options.gradient_tolerance {
            report.termination = Termination::GradientTolerance;
            break;
        }
        // Projected Newton step: parameters the damped step would push past a bound are
        // set onto it and the step is solved again for the rest (at most a few rounds).
        let mut fixed = DVector::<f64>::zeros(free.len());
        let mut clamped = active.clone();
        let mut step = None;
        let diagonal = ne.hessian.diagonal_entries();
        for _ in 0..4 {
            let open: Vec<bool> = clamped.iter().map(|c| !c).collect();
            let Some(s) = damped_step(&ne, &diagonal, &open, &fixed, mu, options.min_diagonal)
            else {
                break;
            };
            let mut crossed = false;
            for k in (0..free.len()).filter(|&k| open[k]) {
                let i = free[k];
                let target = params[i] + s[k];
                if target < lower[i] || target > upper[i] {
                    clamped[k] = true;
                    fixed[k] = target.clamp(lower[i], upper[i]) - params[i];
                    crossed = true;
                }
            }
            step = Some(s);
            if !crossed {
                break;
            }
            step = None;
        }
        let Some(step) = step else {
            mu *= nu;
            nu *= 2.0;
            if mu > 1e20 {
                report.termination = Termination::NoProgress;
                break;
            }
            continue;
        };
        // Box trust region: each component is clipped on its own, so that one parameter
        // the data barely see cannot shrink the useful part of the step to nothing.
        let step = step.map(|v| v.clamp(-options.max_step, options.max_step));
        let mut taken = DVector::zeros(free.len());
        for (k, &i) in free.iter().enumerate() {
            trial[i] = (params[i] + step[k]).clamp(lower[i], upper[i]);
            taken[k] = trial[i] - params[i];
        }
        let predicted =
            -(taken.dot(&ne.gradient) + 0.5 * taken.dot(&ne.hessian.mul_vector(&taken)));
        let small_step = taken.amax() <= options.step_tolerance;
        // The trial is evaluated with its normal equations: most steps are accepted, and
        // then the next iteration needs them anyway.
        let trial_ne = problem.normal_equations(&trial, free);
        let new_cost = trial_ne.cost;
        if new_cost.is_finite() && new_cost < ne.cost {
            // A decrease is taken even where the quadratic model promised none (it can
            // be off across a change of the closest segment); the damping then grows.
            let rho = if predicted > 0.0 {
                (ne.cost - new_cost) / predicted
            } else {
                0.0
            };
            let decrease = (ne.cost - new_cost) / ne.cost.max(f64::MIN_POSITIVE);
            params.copy_from_slice(&trial);
            report.accepted += 1;
            mu = (mu * (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3))).max(MIN_DAMPING);
            nu = 2.0;
            ne = trial_ne;
            if small_step {
                report.termination = Termination::StepTolerance;
                break;
            }
            if decrease < options.cost_tolerance {
                report.termination = Termination::CostTolerance;
                break;
            }
        } else {
            if small_step {
                report.termination = Termination::StepTolerance;
                break;
            }
            mu *= nu;
            nu *= 2.0;
            if mu > 1e20 {
                report.termination = Termination::NoProgress;
                break;
            }
        }
    }
    report.final_cost = ne.cost;
    report.damping = mu;
    report
}

/// Solves `(H + μ D) δ = −g − H δ_fixed` on the `open` positions, with the other
/// components held at `fixed` (zero for parameters on an active bound, the distance to
/// the bound for those a previous round clamped). `None` when the damped matrix is not
/// positive definite.
fn damped_step<M: NormalMatrix>(
    ne: &NormalEquations<M>,
    diagonal: &[f64],
    open: &[bool],
    fixed: &DVector<f64>,
    mu: f64,
    min_diagonal: f64,
) -> Option<DVector<f64>> {
    let max_diag = (0..diagonal.len())
        .filter(|&k| open[k])
        .map(|k| diagonal[k])
        .fold(0.0, f64::max);
    let floor = (max_diag * min_diagonal).max(f64::MIN_POSITIVE);
    let rhs = -(&ne.gradient + ne.hessian.mul_vector(fixed));
    let damping: Vec<f64> = diagonal.iter().map(|d| mu * d.max(floor)).collect();
    let x = ne.hessian.solve_damped(open, &damping, &rhs)?;
    if x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut step = fixed.clone();
    for (k, &o) in open.iter().enumerate() {
        if o {
            step[k] = x[k];
        }
    }
    Some(step)
}

/// Marginal standard deviations of the free parameters at a solution: the square roots
/// of the diagonal of `σ² H⁻¹` for residuals of variance `sigma2`. Parameters the data
/// do not determine get large (or infinite) values.
pub fn marginal_std(ne: &NormalEquations, sigma2: f64) -> Vec<f64> {
    let n = ne.gradient.len();
    // Symmetric eigen-decomposition: robust to (near-)singular H.
    let eig = ne.hessian.clone().symmetric_eigen();
    let max_ev = eig.eigenvalues.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    (0..n)
        .map(|k| {
            let mut var = 0.0;
            for (j, &ev) in eig.eigenvalues.iter().enumerate() {
                let v = eig.eigenvectors[(k, j)];
                if ev <= max_ev * 1e-14 {
                    if v * v > 1e-12 {
                        return f64::INFINITY;
                    }
                    continue;
                }
                var += v * v / ev;
            }
            (var * sigma2).sqrt()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as least squares: r = (10 (y − x²), 1 − x).
    struct Rosenbrock;

    impl Problem for Rosenbrock {
        type Matrix = DMatrix<f64>;
        fn normal_equations(&mut self, p: &[f64], free: &[usize]) -> NormalEquations {
            let r = [10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]];
            let j = [[-20.0 * p[0], 10.0], [-1.0, 0.0]];
            let n = free.len();
            let mut h = DMatrix::zeros(n, n);
            let mut g = DVector::zeros(n);
            for (a, &i) in free.iter().enumerate() {
                for row in 0..2 {
                    g[a] += j[row][i] * r[row];
                    for (b, &k) in free.iter().enumerate() {
                        h[(a, b)] += j[row][i] * j[row][k];
                    }
                }
            }
            NormalEquations {
                hessian: h,
                gradient: g,
                cost: 0.5 * (r[0] * r[0] + r[1] * r[1]),
            }
        }
    }

    /// `solve` over both parameters, without bounds.
    fn solve_free<P: Problem>(problem: &mut P, p: &mut [f64; 2], options: &LmOptions) -> Report {
        let (lo, hi) = ([f64::NEG_INFINITY; 2], [f64::INFINITY; 2]);
        solve(problem, p, &[0, 1], &lo, &hi, options)
    }

    #[test]
    fn finds_the_rosenbrock_minimum() {
        let mut p = [-1.2, 1.0];
        let report = solve_free(&mut Rosenbrock, &mut p, &LmOptions::default());
        assert!(report.termination.converged(), "{report:?}");
        assert!(
            (p[0] - 1.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6,
            "{p:?}"
        );
        assert!(report.final_cost < 1e-12);
    }

    /// Rosenbrock whose cost is NaN (a model evaluated where it is undefined) beyond
    /// x = 0.5, with the minimum (1, 1) inside that region.
    struct Undefined;

    impl Problem for Undefined {
        type Matrix = DMatrix<f64>;
        fn normal_equations(&mut self, p: &[f64], free: &[usize]) -> NormalEquations {
            let mut ne = Rosenbrock.normal_equations(p, free);
            if p[0] > 0.5 {
                ne.cost = f64::NAN;
                ne.gradient.fill(f64::NAN);
                ne.hessian.fill(f64::NAN);
            }
            ne
        }
    }

    #[test]
    fn never_steps_into_a_region_where_the_cost_is_not_a_number() {
        let mut p = [-1.2, 1.0];
        let report = solve_free(
            &mut Undefined,
            &mut p,
            &LmOptions {
                max_iterations: 200,
                ..LmOptions::default()
            },
        );
        assert!(p.iter().all(|v| v.is_finite()) && p[0] <= 0.5, "{p:?}");
        assert!(report.final_cost.is_finite(), "{report:?}");
        assert!(report.final_cost < report.initial_cost, "{report:?}");
    }

    #[test]
    fn a_start_where_the_cost_is_not_a_number_is_reported_and_left_as_it_is() {
        let mut p = [0.8, 1.0];
        let report = solve_free(&mut Undefined, &mut p, &LmOptions::default());
        assert_eq!(report.termination, Termination::NonFinite);
        assert_eq!(p, [0.8, 1.0]);
    }

    #[test]
    fn respects_bounds_and_fixed_parameters() {
        // Minimum at (1, 1) is outside x ≤ 0.5: the bounded optimum has x on the bound.
        let mut p = [-1.2, 1.0];
        let report = solve(
            &mut Rosenbrock,
            &mut p,
            &[0, 1],
            &[-2.0, -2.0],
            &[0.5, 2.0],
            &LmOptions::default(),
        );
        assert_eq!(p[0], 0.5, "{report:?}");
        assert!((p[1] - 0.25).abs() < 1e-6, "{p:?}");
        // Only y free: x stays where it is.
        let mut p = [0.3, 0.0];
        solve(
            &mut Rosenbrock,
            &mut p,
            &[1],
            &[-2.0; 2],
            &[2.0; 2],
            &LmOptions::default(),
        );
        assert_eq!(p[0], 0.3);
        assert!((p[1] - 0.09).abs() < 1e-8);
    }

    #[test]
    fn same_input_same_output() {
        let run = || {
            let mut p = [-1.2, 1.0];
            solve(
                &mut Rosenbrock,
                &mut p,
                &[0, 1],
                &[-5.0; 2],
                &[5.0; 2],
                &LmOptions::default(),
            );
            p
        };
        assert_eq!(run(), run());
    }
}
