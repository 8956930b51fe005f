//! Levenberg–Marquardt for small dense least-squares problems (poses, cube poses,
//! intrinsics): Marquardt's diagonal scaling, a numerical Jacobian by central differences
//! unless the problem gives its own, and a report of how the solve ended.

use nalgebra::{DMatrix, DVector};

/// A least-squares problem: residuals r(p), minimised in Σ r².
pub trait Problem {
    fn residual_count(&self) -> usize;
    /// Writes r(p) into `out` (length `residual_count`). Returns false where `p` is outside
    /// the problem's domain (a point behind the camera); the step is then rejected.
    fn residuals(&self, params: &DVector<f64>, out: &mut DVector<f64>) -> bool;
    /// ∂r/∂p into `jac` (`residual_count` x params); central differences by default.
    fn jacobian(&self, params: &DVector<f64>, jac: &mut DMatrix<f64>) -> bool {
        let mut p = params.clone();
        let (mut lo, mut hi) = (DVector::zeros(self.residual_count()), DVector::zeros(self.residual_count()));
        for j in 0..params.len() {
            let h = 1e-6 * params[j].abs().max(1e-2);
            p[j] = params[j] + h;
            let ok_hi = self.residuals(&p, &mut hi);
            p[j] = params[j] - h;
            let ok_lo = self.residuals(&p, &mut lo);
            p[j] = params[j];
            if !(ok_hi && ok_lo) {
                return false;
            }
            jac.set_column(j, &((&hi - &lo) / (2.0 * h)));
        }
        true
    }
}

#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    pub max_iterations: usize,
    /// Stop when a step changes the cost by less than this share.
    pub relative_tolerance: f64,
    pub initial_lambda: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions { max_iterations: 100, relative_tolerance: 1e-12, initial_lambda: 1e-3 }
    }
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmReport {
    pub iterations: usize,
    pub initial_cost: f64,
    /// Σ r² at the solution.
    pub cost: f64,
    pub converged: bool,
}

/// Minimises Σ r(p)² from `params` (updated in place). `None` when the start is outside
/// the domain or the residuals are not finite there.
pub fn solve(problem: &dyn Problem, params: &mut DVector<f64>, opts: &LmOptions) -> Option<LmReport> {
    let m = problem.residual_count();
    let n = params.len();
    let mut r = DVector::zeros(m);
    if !problem.residuals(params, &mut r) || !r.iter().all(|v| v.is_finite()) {
        return None;
    }
    let mut cost = r.norm_squared();
    let initial_cost = cost;
    let mut lambda = opts.initial_lambda;
    let mut jac = DMatrix::zeros(m, n);
    let mut trial = DVector::zeros(m);
    let mut converged = false;
    let mut iterations = 0;
    while iterations < opts.max_iterations {
        iterations += 1;
        if !problem.jacobian(params, &mut jac) {
            break;
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for i in 0..n {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = &*params + &step;
            if problem.residuals(&candidate, &mut trial) && trial.iter().all(|v| v.is_finite()) {
                let c = trial.norm_squared();
                if c < cost {
                    let gain = (cost - c) / cost.max(1e-300);
                    *params = candidate;
                    std::mem::swap(&mut r, &mut trial);
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = true;
                    if gain < opts.relative_tolerance {
                        converged = true;
                    }
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved || converged || cost < 1e-24 {
            converged = true;
            break;
        }
    }
    Some(LmReport { iterations, initial_cost, cost, converged })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as residuals: (1 - x, 10 (y - x²)).
    struct Rosenbrock;
    impl Problem for Rosenbrock {
        fn residual_count(&self) -> usize {
            2
        }
        fn residuals(&self, p: &DVector<f64>, out: &mut DVector<f64>) -> bool {
            out[0] = 1.0 - p[0];
            out[1] = 10.0 * (p[1] - p[0] * p[0]);
            true
        }
    }

    #[test]
    fn finds_the_rosenbrock_minimum() {
        let mut p = DVector::from_vec(vec![-1.2, 1.0]);
        let report = solve(&Rosenbrock, &mut p, &LmOptions::default()).unwrap();
        assert!((p[0] - 1.0).abs() < 1e-8 && (p[1] - 1.0).abs() < 1e-8, "{p:?} {report:?}");
        assert!(report.converged && report.cost < 1e-16 && report.initial_cost > 1.0);
    }
}
