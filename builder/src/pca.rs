//! PCA of aligned scans (eq 3.1–3.2) for n samples ≪ dim.
//!
//! Instead of the dim × dim covariance we decompose the n × n Gram matrix
//! G = X Xᵀ of the centred data X (n × dim): G = V Σ² Vᵀ, so X = V Σ Uᵀ with the
//! components Uᵀ = Σ⁻¹ Vᵀ X. Everything that sums over dim (the Gram matrix, the
//! components, the projections) runs over column blocks of X in parallel with an f64
//! gemm per block, so memory stays at the f32 data plus O(n · block) scratch per thread.
//!
//! Output follows the model convention: x = mean + Σ c_i · std_i · U_i with
//! std_i = σ_i / √(n − 1), i.e. coefficients in units of standard deviations.

use crate::BuildError;
use faceage_formats::model::LinearModel;
use nalgebra::{DMatrix, DMatrixView};
use nalgebra_lapack::SymmetricEigen;
use rayon::prelude::*;

/// Dimensions per block of the blocked products (a block of 150 samples is 1.2 MB in f64).
const BLOCK: usize = 1024;

/// n samples of length dim, stored row-major in f32 (one sample per row).
#[derive(Clone, Debug, PartialEq)]
pub struct DataMatrix {
    n: usize,
    dim: usize,
    data: Vec<f32>,
}

impl DataMatrix {
    /// `data.len()` must be `n × dim`; all values must be finite.
    pub fn new(n: usize, dim: usize, data: Vec<f32>) -> Result<Self, BuildError> {
        if n.checked_mul(dim) != Some(data.len()) {
            return Err(BuildError::Invalid(format!(
                "data matrix: {} values do not make {n} samples of {dim}",
                data.len()
            )));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(BuildError::Invalid(format!(
                "data matrix: sample {} has a non-finite value at index {}",
                i / dim.max(1),
                i % dim.max(1)
            )));
        }
        Ok(Self { n, dim, data })
    }

    /// Stacks equally long rows.
    pub fn from_rows(rows: &[Vec<f32>]) -> Result<Self, BuildError> {
        let dim = rows.first().map_or(0, Vec::len);
        if let Some(i) = rows.iter().position(|r| r.len() != dim) {
            return Err(BuildError::Invalid(format!(
                "data matrix: sample {i} has {} values, sample 0 has {dim}",
                rows[i].len()
            )));
        }
        Self::new(rows.len(), dim, rows.concat())
    }

    pub fn n(&self) -> usize {
        self.n
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

/// What to keep.
#[derive(Clone, Debug, PartialEq)]
pub struct PcaOptions {
    /// Keep the fewest leading components that explain this fraction of the variance.
    pub variance_fraction: f64,
    /// Upper bound on the number of components (always also ≤ n − 1).
    pub max_components: Option<usize>,
}

impl Default for PcaOptions {
    fn default() -> Self {
        Self { variance_fraction: 0.999, max_components: None }
    }
}

/// A fitted PCA.
#[derive(Clone, Debug)]
pub struct Pca {
    pub model: LinearModel,
    /// Coefficients of every training sample (n × k), in standard deviations.
    pub coefficients: DMatrix<f64>,
    /// All covariance eigenvalues (descending, n of them), kept or not.
    pub eigenvalues: Vec<f64>,
    /// Fraction of the total variance the kept components explain.
    pub explained_variance: f64,
    /// max |U Uᵀ − I| of the stored (f32) components.
    pub orthonormality_error: f64,
}

/// Row-major f32 rows with an optional mean subtracted on the fly.
#[derive(Clone, Copy)]
struct Rows<'a> {
    data: &'a [f32],
    rows: usize,
    dim: usize,
    mean: Option<&'a [f32]>,
}

impl Rows<'_> {
    /// Dims `d0..d1` of every row as a column-major (d1 − d0) × rows f64 matrix buffer:
    /// column r is row r's slice, so it is a contiguous copy.
    fn block(&self, d0: usize, d1: usize) -> Vec<f64> {
        let len = d1 - d0;
        let mut out = vec![0.0; len * self.rows];
        for (r, col) in out.chunks_exact_mut(len).enumerate() {
            let src = &self.data[r * self.dim + d0..r * self.dim + d1];
            match self.mean {
                Some(m) => {
                    for ((o, &x), &mu) in col.iter_mut().zip(src).zip(&m[d0..d1]) {
                        *o = x as f64 - mu as f64;
                    }
                }
                None => {
                    for (o, &x) in col.iter_mut().zip(src) {
                        *o = x as f64;
                    }
                }
            }
        }
        out
    }
}

fn blocks(dim: usize) -> impl IndexedParallelIterator<Item = (usize, usize)> {
    (0..dim.div_ceil(BLOCK)).into_par_iter().map(move |b| (b * BLOCK, ((b + 1) * BLOCK).min(dim)))
}

/// Partial sums of [`cross_products`]: blocks are summed in this many fixed groups.
const CROSS_GROUPS: usize = 64;

/// A Bᵀ summed over dims (A: p × dim, B: q × dim), in f64: p × q. The grouping of the
/// blocks depends on `dim` only and the groups are added in order, so the sum is
/// byte-reproducible (rayon's fold/reduce splits by work stealing, which changed the
/// floating-point summation order from run to run).
fn cross_products(a: Rows, b: Rows) -> DMatrix<f64> {
    let (p, q) = (a.rows, b.rows);
    let n_blocks = a.dim.div_ceil(BLOCK);
    let per_group = n_blocks.div_ceil(CROSS_GROUPS).max(1);
    let partials: Vec<DMatrix<f64>> = (0..n_blocks.div_ceil(per_group))
        .into_par_iter()
        .map(|g| {
            let mut acc = DMatrix::<f64>::zeros(p, q);
            for blk in g * per_group..((g + 1) * per_group).min(n_blocks) {
                let (d0, d1) = (blk * BLOCK, ((blk + 1) * BLOCK).min(a.dim));
                let len = d1 - d0;
                let ab = a.block(d0, d1);
                let bb = b.block(d0, d1);
                // Both buffers are column-major len × rows, i.e. the blocks' transposes:
                // acc += (Aᵀ)ᵀ Bᵀ with contiguous views only.
                let a_t = DMatrixView::from_slice(&ab, len, p);
                let b_view = DMatrixView::from_slice(&bb, len, q);
                acc.gemm_tr(1.0, &a_t, &b_view, 1.0);
            }
            acc
        })
        .collect();
    partials.into_iter().fold(DMatrix::zeros(p, q), |x, y| x + y)
}

/// C · X for C (k × rows) and X (rows × dim): k × dim, row-major f32.
fn left_multiply(c: &DMatrix<f64>, x: Rows) -> Vec<f32> {
    let k = c.nrows();
    let ct = c.transpose();
    let parts: Vec<(usize, usize, Vec<f64>)> = blocks(x.dim)
        .map(|(d0, d1)| {
            let len = d1 - d0;
            let xb = x.block(d0, d1);
            // (len × rows) · (rows × k) = len × k, column i = component i's block.
            let r = DMatrixView::from_slice(&xb, len, x.rows) * &ct;
            (d0, d1, r.as_slice().to_vec())
        })
        .collect();
    let mut out = vec![0.0f32; k * x.dim];
    for (d0, d1, r) in parts {
        let len = d1 - d0;
        for i in 0..k {
            for (o, &v) in out[i * x.dim + d0..i * x.dim + d1].iter_mut().zip(&r[i * len..(i + 1) * len]) {
                *o = v as f32;
            }
        }
    }
    out
}

/// Per-dimension mean, accumulated in f64.
fn mean(data: &DataMatrix) -> Vec<f32> {
    let mut mean = vec![0.0f32; data.dim];
    let inv_n = 1.0 / data.n.max(1) as f64;
    mean.par_chunks_mut(BLOCK).enumerate().for_each(|(b, out)| {
        let d0 = b * BLOCK;
        let mut acc = vec![0.0f64; out.len()];
        for r in 0..data.n {
            let row = &data.data[r * data.dim + d0..r * data.dim + d0 + out.len()];
            for (a, &x) in acc.iter_mut().zip(row) {
                *a += x as f64;
            }
        }
        for (o, a) in out.iter_mut().zip(acc) {
            *o = (a * inv_n) as f32;
        }
    });
    mean
}

/// Eigenpairs of a symmetric matrix, sorted by descending eigenvalue.
fn sorted_eigen(m: DMatrix<f64>, stage: &'static str) -> Result<(Vec<f64>, DMatrix<f64>), BuildError> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(BuildError::Numerical { stage, message: "matrix has non-finite entries".into() });
    }
    let eig = SymmetricEigen::try_new(m)
        .ok_or_else(|| BuildError::Numerical { stage, message: "eigendecomposition did not converge".into() })?;
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let values = order.iter().map(|&i| eig.eigenvalues[i]).collect();
    let vectors = DMatrix::from_fn(eig.eigenvectors.nrows(), order.len(), |r, c| eig.eigenvectors[(r, order[c])]);
    Ok((values, vectors))
}

/// Number of components to keep: the variance fraction, capped by max and by the
/// numerically non-zero eigenvalues (relative floor 1e-10; the centred data has rank ≤ n − 1).
fn choose_count(eigenvalues: &[f64], options: &PcaOptions) -> usize {
    let total: f64 = eigenvalues.iter().filter(|&&e| e > 0.0).sum();
    let largest = eigenvalues.first().copied().unwrap_or(0.0);
    let nonzero = eigenvalues.iter().take_while(|&&e| e > 1e-10 * largest && e > 0.0).count();
    let cap = options.max_components.unwrap_or(usize::MAX).min(nonzero).min(eigenvalues.len().saturating_sub(1));
    let target = options.variance_fraction.clamp(0.0, 1.0) * total;
    let mut cumulative = 0.0;
    let mut k = 0;
    while k < cap && cumulative < target * (1.0 - 1e-12) {
        cumulative += eigenvalues[k];
        k += 1;
    }
    k
}

/// Fits a PCA to `data`. `stage` names the build stage in error messages.
pub fn fit(data: &DataMatrix, options: &PcaOptions, stage: &'static str) -> Result<Pca, BuildError> {
    let n = data.n;
    if n < 2 || data.dim == 0 {
        return Err(BuildError::Invalid(format!("{stage}: PCA needs at least 2 samples of non-zero length")));
    }
    let mean = mean(data);
    let x = Rows { data: &data.data, rows: n, dim: data.dim, mean: Some(&mean) };
    let gram = cross_products(x, x);
    let (gram_values, v) = sorted_eigen(gram, stage)?;
    // Eigenvalues of X Xᵀ are σ²; the covariance eigenvalues are σ² / (n − 1).
    let eigenvalues: Vec<f64> = gram_values.iter().map(|&g| g.max(0.0) / (n - 1) as f64).collect();
    let k = choose_count(&eigenvalues, options);
    if k == 0 {
        return Err(BuildError::Invalid(format!("{stage}: the samples do not vary (all equal)")));
    }
    let sigma: Vec<f64> = gram_values[..k].iter().map(|g| g.sqrt()).collect();
    // Uᵀ = Σ⁻¹ Vᵀ X.
    let a = DMatrix::from_fn(k, n, |i, j| v[(j, i)] / sigma[i]);
    let mut components = left_multiply(&a, x);
    let mut orthonormality_error = orthonormality(&components, k, data.dim);
    if orthonormality_error > 1e-5 {
        // Small σ amplify rounding in Σ⁻¹ Vᵀ X; Löwdin's symmetric orthonormalisation
        // (U U ᵀ)^(-1/2) U moves each component the least.
        components = lowdin(&components, k, data.dim, stage)?;
        orthonormality_error = orthonormality(&components, k, data.dim);
    }
    // Project through the stored components, exactly as the runtime will.
    let std_dev: Vec<f64> = sigma.iter().map(|s| s / ((n - 1) as f64).sqrt()).collect();
    let u = Rows { data: &components, rows: k, dim: data.dim, mean: None };
    let projections = cross_products(x, u); // n × k
    let coefficients = DMatrix::from_fn(n, k, |j, i| projections[(j, i)] / std_dev[i]);
    let total: f64 = eigenvalues.iter().sum();
    let explained_variance = eigenvalues[..k].iter().sum::<f64>() / total;
    Ok(Pca {
        model: LinearModel {
            dim: data.dim as u32,
            mean,
            components,
            std_dev: std_dev.iter().map(|&s| s as f32).collect(),
        },
        coefficients,
        eigenvalues,
        explained_variance,
        orthonormality_error,
    })
}

/// max |U Uᵀ − I| for k row-major components of length dim.
fn orthonormality(components: &[f32], k: usize, dim: usize) -> f64 {
    let u = Rows { data: components, rows: k, dim, mean: None };
    let g = cross_products(u, u);
    let mut err: f64 = 0.0;
    for i in 0..k {
        for j in 0..k {
            let target = if i == j { 1.0 } else { 0.0 };
            err = err.max((g[(i, j)] - target).abs());
        }
    }
    err
}

fn lowdin(components: &[f32], k: usize, dim: usize, stage: &'static str) -> Result<Vec<f32>, BuildError> {
    let u = Rows { data: components, rows: k, dim, mean: None };
    let (values, vectors) = sorted_eigen(cross_products(u, u), stage)?;
    if values.iter().any(|&e| e.is_nan() || e <= 1e-12) {
        return Err(BuildError::Numerical { stage, message: "PCA components are linearly dependent".into() });
    }
    let inv_sqrt = DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(k, values.iter().map(|e| 1.0 / e.sqrt())));
    let m = &vectors * inv_sqrt * vectors.transpose();
    Ok(left_multiply(&m, u))
}

/// Coefficients (in standard deviations) of an arbitrary sample.
pub fn project(model: &LinearModel, sample: &[f32]) -> Vec<f64> {
    let dim = model.dim as usize;
    model
        .std_dev
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let row = &model.components[i * dim..(i + 1) * dim];
            let dot: f64 =
                row.iter().zip(sample).zip(&model.mean).map(|((&u, &x), &m)| u as f64 * (x as f64 - m as f64)).sum();
            dot / s as f64
        })
        .collect()
}

/// mean + Σ c_i std_i U_i.
pub fn reconstruct(model: &LinearModel, coefficients: &[f64]) -> Vec<f32> {
    let dim = model.dim as usize;
    let mut out: Vec<f64> = model.mean.iter().map(|&m| m as f64).collect();
    for (i, (&c, &s)) in coefficients.iter().zip(&model.std_dev).enumerate() {
        let w = c * s as f64;
        for (o, &u) in out.iter_mut().zip(&model.components[i * dim..(i + 1) * dim]) {
            *o += w * u as f64;
        }
    }
    out.into_iter().map(|v| v as f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    use rand_pcg::Pcg64;

    fn gaussian(rng: &mut Pcg64) -> f64 {
        StandardNormal.sample(rng)
    }

    /// Orthonormal random basis of `r` vectors in `dim` (Gram–Schmidt).
    fn basis(rng: &mut Pcg64, r: usize, dim: usize) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = Vec::new();
        while out.len() < r {
            let mut v: Vec<f64> = (0..dim).map(|_| gaussian(rng)).collect();
            for b in &out {
                let d: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
                v.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            out.push(v.into_iter().map(|x| x / norm).collect());
        }
        out
    }

    /// n samples: offset + Σ_r z·scale_r·b_r + noise.
    fn planted(rng: &mut Pcg64, n: usize, dim: usize, scales: &[f64], noise: f64) -> (DataMatrix, Vec<Vec<f64>>) {
        let b = basis(rng, scales.len(), dim);
        let offset: Vec<f64> = (0..dim).map(|_| 3.0 * gaussian(rng)).collect();
        let mut data = Vec::with_capacity(n * dim);
        for _ in 0..n {
            let z: Vec<f64> = scales.iter().map(|s| s * gaussian(rng)).collect();
            for d in 0..dim {
                let mut x = offset[d] + noise * gaussian(rng);
                for (zr, br) in z.iter().zip(&b) {
                    x += zr * br[d];
                }
                data.push(x as f32);
            }
        }
        (DataMatrix::new(n, dim, data).unwrap(), b)
    }

    #[test]
    fn recovers_the_planted_subspace() {
        let mut rng = Pcg64::seed_from_u64(1);
        // dim spans several blocks, with a partial last block.
        let (data, b) = planted(&mut rng, 60, 2500, &[10.0, 6.0, 3.0], 0.01);
        let pca = fit(&data, &PcaOptions { variance_fraction: 0.99, max_components: None }, "test").unwrap();
        assert_eq!(pca.model.std_dev.len(), 3);
        let dim = data.dim();
        for planted in &b {
            // Norm of the planted vector's projection onto the recovered span.
            let captured: f64 = (0..3)
                .map(|i| {
                    let u = &pca.model.components[i * dim..(i + 1) * dim];
                    u.iter().zip(planted).map(|(&a, &b)| a as f64 * b).sum::<f64>().powi(2)
                })
                .sum::<f64>()
                .sqrt();
            assert!(captured > 0.999, "captured {captured}");
        }
        assert!(pca.orthonormality_error < 1e-5);
        // The leading std dev matches the planted scale within sampling error.
        assert!((pca.model.std_dev[0] as f64 / 10.0 - 1.0).abs() < 0.3);
    }

    #[test]
    fn all_components_reconstruct_training_samples_exactly() {
        let mut rng = Pcg64::seed_from_u64(2);
        let (data, _) = planted(&mut rng, 25, 1500, &[5.0, 4.0, 3.0, 2.0], 1.0);
        let pca = fit(&data, &PcaOptions { variance_fraction: 1.0, max_components: None }, "test").unwrap();
        let k = pca.model.std_dev.len();
        assert_eq!(k, 24, "n − 1 components for generic data");
        assert!(pca.orthonormality_error < 1e-5, "{}", pca.orthonormality_error);
        for j in 0..data.n() {
            let c: Vec<f64> = pca.coefficients.row(j).iter().copied().collect();
            let x = reconstruct(&pca.model, &c);
            let err = x.iter().zip(data.row(j)).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            assert!(err < 1e-3, "sample {j}: max error {err}");
            // Projection of the sample agrees with the stored training coefficients.
            let p = project(&pca.model, data.row(j));
            for (a, b) in p.iter().zip(&c) {
                assert!((a - b).abs() < 1e-3);
            }
        }
        // Training coefficients are standardised: zero mean, unit variance per component.
        for i in 0..k {
            let col = pca.coefficients.column(i);
            let m = col.mean();
            let var = col.iter().map(|c| (c - m).powi(2)).sum::<f64>() / (data.n() - 1) as f64;
            assert!(m.abs() < 1e-4 && (var - 1.0).abs() < 1e-3, "component {i}: mean {m}, var {var}");
        }
    }

    #[test]
    fn max_components_caps_and_identical_samples_are_an_error() {
        let mut rng = Pcg64::seed_from_u64(3);
        let (data, _) = planted(&mut rng, 20, 300, &[5.0, 4.0, 3.0], 0.1);
        let pca = fit(&data, &PcaOptions { variance_fraction: 1.0, max_components: Some(2) }, "test").unwrap();
        assert_eq!(pca.model.std_dev.len(), 2);
        assert_eq!(pca.model.components.len(), 2 * 300);
        let same = DataMatrix::from_rows(&vec![vec![1.0f32; 10]; 5]).unwrap();
        assert!(fit(&same, &PcaOptions::default(), "test").is_err());
        assert!(DataMatrix::new(2, 3, vec![0.0; 5]).is_err());
        assert!(DataMatrix::new(1, 2, vec![0.0, f32::NAN]).is_err());
    }
}
