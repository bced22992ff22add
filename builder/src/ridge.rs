//! Ridge regression of age on model coefficients (eq 3.4–3.6) with λ chosen by
//! leave-one-out mean absolute error.
//!
//! The intercept is not penalised: ages and coefficients are centred, and
//! ω̂ = (W_cᵀ W_c + λI)⁻¹ W_cᵀ α_c. With the thin SVD W_c = U S Vᵀ every λ costs O(n·r):
//! fitted values are U diag(s²/(s²+λ)) Uᵀ α_c and the hat-matrix diagonal is
//! h_i = 1/n + Σ_j U_ij² s_j²/(s_j²+λ) (the 1/n is the intercept). For penalised least
//! squares the leave-one-out residual is exactly (α_i − α̂_i)/(1 − h_i), so the whole
//! LOO curve needs no refits.
//!
//! λ grid: `grid_len` values log-spaced over `10^-decades … 10^+decades` times the mean
//! non-zero eigenvalue of W_cᵀW_c (= trace / rank). That scale is where the shrinkage
//! s²/(s²+λ) of a typical direction is ½, so the grid runs from "no regularisation" to
//! "everything shrunk to the mean age" whatever the units of the coefficients. (For PCA
//! coefficients in standard deviations every eigenvalue is n − 1.)

use crate::BuildError;
use faceage_formats::model::AgeDirection;
use nalgebra::{DMatrix, DVector};
use nalgebra_lapack::SVD;

/// The λ sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct RidgeOptions {
    pub grid_len: usize,
    /// The grid spans ±`decades` powers of ten around the data's eigenvalue scale.
    pub decades: f64,
}

impl Default for RidgeOptions {
    fn default() -> Self {
        Self { grid_len: 40, decades: 4.0 }
    }
}

/// A fitted age direction and how the choice of λ went.
#[derive(Clone, Debug)]
pub struct RidgeFit {
    pub direction: AgeDirection,
    /// False when the best λ is the first or last grid value (the optimum may lie outside).
    pub lambda_inside_range: bool,
    /// The eigenvalue scale the grid is relative to.
    pub lambda_scale: f64,
}

/// Centred data and the thin SVD of the centred coefficients.
struct Decomposition {
    n: usize,
    age_mean: f64,
    coefficient_mean: DVector<f64>,
    /// n × r
    u: DMatrix<f64>,
    s: Vec<f64>,
    /// k × r
    v: DMatrix<f64>,
    /// Uᵀ α_c
    u_t_age: DVector<f64>,
    age_centred: DVector<f64>,
}

fn decompose(w: &DMatrix<f64>, ages: &[f64]) -> Result<Decomposition, BuildError> {
    let (n, k) = w.shape();
    if ages.len() != n {
        return Err(BuildError::Invalid(format!("ridge regression: {n} coefficient rows but {} ages", ages.len())));
    }
    if n < 3 || k == 0 {
        return Err(BuildError::Invalid(format!(
            "ridge regression needs at least 3 samples and 1 coefficient, got {n} × {k}"
        )));
    }
    if !w.iter().chain(ages).all(|v| v.is_finite()) {
        return Err(BuildError::Invalid("ridge regression: non-finite coefficient or age".into()));
    }
    let age_mean = ages.iter().sum::<f64>() / n as f64;
    let age_centred = DVector::from_iterator(n, ages.iter().map(|a| a - age_mean));
    let coefficient_mean = DVector::from_iterator(k, w.column_iter().map(|c| c.mean()));
    let mut wc = w.clone();
    for (mut col, m) in wc.column_iter_mut().zip(coefficient_mean.iter()) {
        col.add_scalar_mut(-m);
    }
    let svd = SVD::new(wc).ok_or_else(|| BuildError::Numerical {
        stage: "ridge regression",
        message: "SVD of the coefficient matrix did not converge".into(),
    })?;
    let r = n.min(k);
    let u = svd.u.columns(0, r).into_owned();
    let v = svd.vt.rows(0, r).transpose();
    let s: Vec<f64> = svd.singular_values.iter().copied().take(r).collect();
    let u_t_age = u.transpose() * &age_centred;
    Ok(Decomposition { n, age_mean, coefficient_mean, u, s, v, u_t_age, age_centred })
}

impl Decomposition {
    /// Mean non-zero eigenvalue of W_cᵀ W_c.
    fn scale(&self) -> f64 {
        let largest = self.s.first().copied().unwrap_or(0.0);
        let nonzero: Vec<f64> = self.s.iter().filter(|&&s| s > 1e-12 * largest).map(|s| s * s).collect();
        nonzero.iter().sum::<f64>() / nonzero.len().max(1) as f64
    }

    /// Leave-one-out MAE at λ (∞ when some sample is interpolated exactly, h_i = 1).
    fn loo_mae(&self, lambda: f64) -> f64 {
        let shrink: Vec<f64> = self.s.iter().map(|s| s * s / (s * s + lambda)).collect();
        let mut total = 0.0;
        for i in 0..self.n {
            let mut fitted = 0.0;
            let mut h = 1.0 / self.n as f64;
            for (j, f) in shrink.iter().enumerate() {
                let uij = self.u[(i, j)];
                fitted += uij * f * self.u_t_age[j];
                h += uij * uij * f;
            }
            let denominator = 1.0 - h;
            if denominator < 1e-12 {
                return f64::INFINITY;
            }
            total += ((self.age_centred[i] - fitted) / denominator).abs();
        }
        total / self.n as f64
    }

    /// (ω, intercept) at λ.
    fn solve(&self, lambda: f64) -> (DVector<f64>, f64) {
        let gains = DVector::from_iterator(
            self.s.len(),
            self.s.iter().zip(self.u_t_age.iter()).map(|(s, a)| s / (s * s + lambda) * a),
        );
        let omega = &self.v * gains;
        let intercept = self.age_mean - self.coefficient_mean.dot(&omega);
        (omega, intercept)
    }
}

/// ω and intercept of the ridge regression at a fixed λ (predicted age = ω·c + intercept).
pub fn fit_fixed(w: &DMatrix<f64>, ages: &[f64], lambda: f64) -> Result<(Vec<f64>, f64), BuildError> {
    let d = decompose(w, ages)?;
    let (omega, intercept) = d.solve(lambda);
    Ok((omega.iter().copied().collect(), intercept))
}

/// Closed-form leave-one-out MAE for each λ.
pub fn loo_mae(w: &DMatrix<f64>, ages: &[f64], lambdas: &[f64]) -> Result<Vec<f64>, BuildError> {
    let d = decompose(w, ages)?;
    Ok(lambdas.iter().map(|&l| d.loo_mae(l)).collect())
}

/// The λ grid for `w` (see the module notes).
pub fn lambda_grid(scale: f64, options: &RidgeOptions) -> Vec<f64> {
    let g = options.grid_len.max(2);
    (0..g).map(|i| scale * 10f64.powf(-options.decades + 2.0 * options.decades * i as f64 / (g - 1) as f64)).collect()
}

/// Regresses `ages` on the rows of `w` (n × k), sweeping λ and keeping the one with the
/// smallest leave-one-out MAE.
pub fn fit(w: &DMatrix<f64>, ages: &[f64], options: &RidgeOptions) -> Result<RidgeFit, BuildError> {
    let d = decompose(w, ages)?;
    let scale = d.scale();
    if scale.is_nan() || scale <= 0.0 {
        return Err(BuildError::Invalid("ridge regression: the coefficients do not vary".into()));
    }
    let grid = lambda_grid(scale, options);
    let curve: Vec<(f64, f64)> = grid.iter().map(|&l| (l, d.loo_mae(l))).collect();
    let (best, &(lambda, mae)) = curve
        .iter()
        .enumerate()
        .filter(|(_, (_, m))| m.is_finite())
        .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
        .ok_or_else(|| BuildError::Numerical {
            stage: "ridge regression",
            message: "leave-one-out error is undefined for every λ".into(),
        })?;
    let (omega, intercept) = d.solve(lambda);
    Ok(RidgeFit {
        direction: AgeDirection {
            omega: omega.iter().map(|&v| v as f32).collect(),
            intercept: intercept as f32,
            lambda,
            loo_mae: mae,
            loo_curve: curve,
        },
        lambda_inside_range: best > 0 && best + 1 < grid.len(),
        lambda_scale: scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    use rand_pcg::Pcg64;

    /// n × k coefficients with unequal column scales and ages = 40 + W ω + noise.
    fn problem(seed: u64, n: usize, k: usize, noise: f64) -> (DMatrix<f64>, Vec<f64>, Vec<f64>) {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut g = || -> f64 { StandardNormal.sample(&mut rng) };
        let w = DMatrix::from_fn(n, k, |_, j| (1.0 + j as f64 * 0.5) * g() + 0.3);
        let omega: Vec<f64> = (0..k).map(|_| g()).collect();
        let ages: Vec<f64> =
            (0..n).map(|i| 40.0 + (0..k).map(|j| w[(i, j)] * omega[j]).sum::<f64>() + noise * g()).collect();
        (w, ages, omega)
    }

    fn cosine(a: &[f64], b: &[f64]) -> f64 {
        let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        dot / (a.iter().map(|x| x * x).sum::<f64>().sqrt() * b.iter().map(|x| x * x).sum::<f64>().sqrt())
    }

    #[test]
    fn recovers_the_direction_at_low_noise() {
        let (w, ages, truth) = problem(1, 150, 12, 0.05);
        let fit = fit(&w, &ages, &RidgeOptions::default()).unwrap();
        let omega: Vec<f64> = fit.direction.omega.iter().map(|&v| v as f64).collect();
        assert!(cosine(&omega, &truth) > 0.99, "cosine {}", cosine(&omega, &truth));
        assert!(fit.direction.loo_mae < 0.1, "mae {}", fit.direction.loo_mae);
        assert_eq!(fit.direction.loo_curve.len(), 40);
    }

    #[test]
    fn closed_form_loo_equals_brute_force() {
        let (w, ages, _) = problem(2, 14, 5, 1.0);
        let lambdas = [1e-3, 0.1, 1.0, 10.0, 300.0];
        let closed = loo_mae(&w, &ages, &lambdas).unwrap();
        for (&lambda, &closed) in lambdas.iter().zip(&closed) {
            let mut total = 0.0;
            for i in 0..w.nrows() {
                let keep: Vec<usize> = (0..w.nrows()).filter(|&j| j != i).collect();
                let wi = w.select_rows(&keep);
                let ai: Vec<f64> = keep.iter().map(|&j| ages[j]).collect();
                let (omega, intercept) = fit_fixed(&wi, &ai, lambda).unwrap();
                let predicted = intercept + w.row(i).iter().zip(&omega).map(|(c, o)| c * o).sum::<f64>();
                total += (ages[i] - predicted).abs();
            }
            let brute = total / w.nrows() as f64;
            assert!((closed - brute).abs() < 1e-6, "λ {lambda}: closed {closed}, brute {brute}");
        }
    }

    #[test]
    fn chosen_lambda_grows_with_noise() {
        // Averaged over seeds: the LOO choice of one draw is itself noisy.
        let mean_log_lambda = |noise: f64| -> f64 {
            (0..5)
                .map(|seed| {
                    let (w, ages, _) = problem(10 + seed, 60, 20, noise);
                    let f = fit(&w, &ages, &RidgeOptions::default()).unwrap();
                    (f.direction.lambda / f.lambda_scale).log10()
                })
                .sum::<f64>()
                / 5.0
        };
        let low = mean_log_lambda(0.1);
        let mid = mean_log_lambda(3.0);
        let high = mean_log_lambda(30.0);
        assert!(low < mid && mid < high, "log10 λ/scale: {low} {mid} {high}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let w = DMatrix::from_element(2, 3, 1.0);
        assert!(fit(&w, &[1.0, 2.0], &RidgeOptions::default()).is_err());
        let (w, mut ages, _) = problem(3, 10, 2, 1.0);
        ages[3] = f64::NAN;
        assert!(fit(&w, &ages, &RidgeOptions::default()).is_err());
        let same = DMatrix::from_element(10, 2, 1.0);
        assert!(fit(&same, &[1.0; 10], &RidgeOptions::default()).is_err());
    }
}
