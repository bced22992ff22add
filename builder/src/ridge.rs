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
//! When the samples come in groups (several photos of one person), a sample's own group
//! still in the training set lets a weakly regularised fit recognise the person rather
//! than read the age, and leave-one-out then picks too small a λ. [`fit_leaving_out`]
//! leaves each group out instead: its residuals are exactly (I − H_GG)⁻¹ (α_G − α̂_G),
//! with H_GG the group's block of the hat matrix, again without refits.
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
    /// The best λ is the grid's largest: the coefficients predict age no better than the
    /// mean age does, and eq 3.6's step, 1/‖ω‖ per year, grows with λ without bound.
    pub no_age_signal: bool,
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

    /// Leave-one-group-out MAE at λ, per sample, for `groups` (each a list of rows; ∞ when
    /// some group determines its own fit, I − H_GG singular).
    fn group_out_mae(&self, lambda: f64, groups: &[Vec<usize>]) -> f64 {
        let shrink: Vec<f64> = self.s.iter().map(|s| s * s / (s * s + lambda)).collect();
        let hat = |i: usize, k: usize| -> f64 {
            1.0 / self.n as f64
                + shrink.iter().enumerate().map(|(j, f)| self.u[(i, j)] * self.u[(k, j)] * f).sum::<f64>()
        };
        let mut total = 0.0;
        for group in groups {
            let m = group.len();
            let block = DMatrix::from_fn(m, m, |p, q| f64::from(u8::from(p == q)) - hat(group[p], group[q]));
            let residuals = DVector::from_iterator(
                m,
                group.iter().map(|&i| {
                    let fitted: f64 =
                        shrink.iter().enumerate().map(|(j, f)| self.u[(i, j)] * f * self.u_t_age[j]).sum();
                    self.age_centred[i] - fitted
                }),
            );
            let lu = block.lu();
            let smallest_pivot = lu.u().diagonal().iter().fold(f64::INFINITY, |a, &v| a.min(v.abs()));
            match lu.solve(&residuals) {
                Some(left_out) if smallest_pivot > 1e-12 => total += left_out.iter().map(|e| e.abs()).sum::<f64>(),
                _ => return f64::INFINITY,
            }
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

/// Closed-form leave-one-group-out MAE for each λ; `groups[i]` is row i's group.
pub fn group_out_mae(
    w: &DMatrix<f64>,
    ages: &[f64],
    groups: &[usize],
    lambdas: &[f64],
) -> Result<Vec<f64>, BuildError> {
    let d = decompose(w, ages)?;
    let rows = rows_by_group(groups, w.nrows())?;
    Ok(lambdas.iter().map(|&l| d.group_out_mae(l, &rows)).collect())
}

/// The rows of each group, in order of first appearance.
fn rows_by_group(groups: &[usize], n: usize) -> Result<Vec<Vec<usize>>, BuildError> {
    if groups.len() != n {
        return Err(BuildError::Invalid(format!("ridge regression: {n} coefficient rows but {} groups", groups.len())));
    }
    let mut rows: Vec<Vec<usize>> = Vec::new();
    let mut slot = std::collections::HashMap::new();
    for (i, &g) in groups.iter().enumerate() {
        let k = *slot.entry(g).or_insert_with(|| {
            rows.push(Vec::new());
            rows.len() - 1
        });
        rows[k].push(i);
    }
    if rows.len() < 3 {
        return Err(BuildError::Invalid(format!(
            "ridge regression: leaving one group out needs at least 3 groups, got {}",
            rows.len()
        )));
    }
    Ok(rows)
}

/// Regresses `ages` on the rows of `w` (n × k), sweeping λ and keeping the one with the
/// smallest leave-one-out MAE.
pub fn fit(w: &DMatrix<f64>, ages: &[f64], options: &RidgeOptions) -> Result<RidgeFit, BuildError> {
    fit_choosing_lambda(w, ages, None, options)
}

/// [`fit`] with λ chosen by leaving out each group (`groups[i]` is row i's, e.g. the
/// person a photo shows) instead of each row; `loo_mae` and `loo_curve` are then that
/// error. With every row its own group this is [`fit`].
pub fn fit_leaving_out(
    w: &DMatrix<f64>,
    ages: &[f64],
    groups: &[usize],
    options: &RidgeOptions,
) -> Result<RidgeFit, BuildError> {
    fit_choosing_lambda(w, ages, Some(rows_by_group(groups, w.nrows())?), options)
}

fn fit_choosing_lambda(
    w: &DMatrix<f64>,
    ages: &[f64],
    groups: Option<Vec<Vec<usize>>>,
    options: &RidgeOptions,
) -> Result<RidgeFit, BuildError> {
    let d = decompose(w, ages)?;
    let scale = d.scale();
    if scale.is_nan() || scale <= 0.0 {
        return Err(BuildError::Invalid("ridge regression: the coefficients do not vary".into()));
    }
    let grid = lambda_grid(scale, options);
    let error = |l: f64| groups.as_ref().map_or_else(|| d.loo_mae(l), |g| d.group_out_mae(l, g));
    let curve: Vec<(f64, f64)> = grid.iter().map(|&l| (l, error(l))).collect();
    let (best, &(lambda, mae)) = curve
        .iter()
        .enumerate()
        .filter(|(_, (_, m))| m.is_finite())
        .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
        .ok_or_else(|| BuildError::Numerical {
            stage: "ridge regression",
            message: "the left-out error is undefined for every λ".into(),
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
        no_age_signal: best + 1 == grid.len(),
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
    fn closed_form_group_out_equals_brute_force_and_singletons_are_loo() {
        let (w, ages, _) = problem(4, 18, 5, 1.0);
        let groups: Vec<usize> = (0..18).map(|i| [0, 0, 1, 2, 2, 2][i % 6] + 3 * (i / 6)).collect();
        let lambdas = [1e-3, 0.1, 1.0, 10.0, 300.0];
        let closed = group_out_mae(&w, &ages, &groups, &lambdas).unwrap();
        for (&lambda, &closed) in lambdas.iter().zip(&closed) {
            let mut total = 0.0;
            for g in 0..9 {
                let keep: Vec<usize> = (0..w.nrows()).filter(|&j| groups[j] != g).collect();
                let (omega, intercept) =
                    fit_fixed(&w.select_rows(&keep), &keep.iter().map(|&j| ages[j]).collect::<Vec<_>>(), lambda)
                        .unwrap();
                for i in (0..w.nrows()).filter(|&i| groups[i] == g) {
                    let predicted = intercept + w.row(i).iter().zip(&omega).map(|(c, o)| c * o).sum::<f64>();
                    total += (ages[i] - predicted).abs();
                }
            }
            let brute = total / w.nrows() as f64;
            assert!((closed - brute).abs() < 1e-6, "λ {lambda}: closed {closed}, brute {brute}");
        }
        let singletons: Vec<usize> = (0..18).collect();
        let by_group = group_out_mae(&w, &ages, &singletons, &lambdas).unwrap();
        let by_row = loo_mae(&w, &ages, &lambdas).unwrap();
        for (a, b) in by_group.iter().zip(&by_row) {
            assert!((a - b).abs() < 1e-9, "{a} against {b}");
        }
    }

    /// Several photos of each person: a large identity part (the person's face) and a small
    /// age part along `truth`; each person's photos span a few years around their own age.
    fn people(seed: u64, persons: usize, photos: usize, k: usize) -> (DMatrix<f64>, Vec<f64>, Vec<usize>, Vec<f64>) {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut g = || -> f64 { StandardNormal.sample(&mut rng) };
        let truth: Vec<f64> = (0..k).map(|j| if j < 3 { 1.0 } else { 0.0 }).collect();
        let mut rows = Vec::new();
        let (mut ages, mut groups) = (Vec::new(), Vec::new());
        for person in 0..persons {
            let identity: Vec<f64> = (0..k).map(|_| g()).collect();
            let own_age = 20.0 + 40.0 * (person as f64 + 0.5) / persons as f64;
            for _ in 0..photos {
                let age = own_age + 4.0 * g();
                rows.extend((0..k).map(|j| identity[j] + 0.05 * (age - 40.0) * truth[j] + 0.1 * g()));
                ages.push(age);
                groups.push(person);
            }
        }
        (DMatrix::from_row_slice(persons * photos, k, &rows), ages, groups, truth)
    }

    /// How far eq 3.6's step per year goes along `truth` (unit length), as a ratio to
    /// `per_year`, the true change per year along it.
    fn step_along(fit: &RidgeFit, truth: &[f64], per_year: f64) -> f64 {
        let omega: Vec<f64> = fit.direction.omega.iter().map(|&v| v as f64).collect();
        let norm2: f64 = omega.iter().map(|x| x * x).sum();
        omega.iter().zip(truth).map(|(o, t)| o * t).sum::<f64>() / norm2 / per_year
    }

    #[test]
    fn leaving_people_out_steps_as_far_as_people_age() {
        // Leave-one-out keeps a person's other photos and predicts their age from the face
        // (MAE ~1.4 years where the age is barely in the data), so it picks a tiny λ whose
        // step goes half as far as the faces age; leaving people out does not.
        let (mut by_photo_error, mut by_person_error) = (0.0, 0.0);
        for seed in 0..5 {
            let (w, ages, groups, truth) = people(20 + seed, 30, 6, 60);
            let unit: Vec<f64> = truth.iter().map(|t| t / 3f64.sqrt()).collect();
            let per_year = 0.05 * 3f64.sqrt();
            let by_photo = fit(&w, &ages, &RidgeOptions::default()).unwrap();
            let by_person = fit_leaving_out(&w, &ages, &groups, &RidgeOptions::default()).unwrap();
            assert!(by_person.direction.lambda > by_photo.direction.lambda);
            assert!(by_photo.direction.loo_mae < 0.5 * by_person.direction.loo_mae);
            by_photo_error += step_along(&by_photo, &unit, per_year).ln().abs() / 5.0;
            by_person_error += step_along(&by_person, &unit, per_year).ln().abs() / 5.0;
        }
        assert!(
            by_person_error < 0.3 && by_photo_error > 0.5,
            "|ln step / truth| {by_person_error} against {by_photo_error}"
        );
    }

    #[test]
    fn ages_the_coefficients_do_not_hold_are_no_age_signal() {
        let (w, ages, groups, _) = people(30, 30, 6, 60);
        assert!(!fit_leaving_out(&w, &ages, &groups, &RidgeOptions::default()).unwrap().no_age_signal);
        // The same faces with the ages of other people's photos.
        let shuffled: Vec<f64> = (0..ages.len()).map(|i| ages[(i * 37 + 11) % ages.len()]).collect();
        let fit = fit_leaving_out(&w, &shuffled, &groups, &RidgeOptions::default()).unwrap();
        assert!(fit.no_age_signal, "λ {} of scale {}", fit.direction.lambda, fit.lambda_scale);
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
