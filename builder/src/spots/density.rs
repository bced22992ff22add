//! Spot densities on the surface (eq 7.1): a sum of Gaussian kernels at the spot
//! centres with the surface metric approximated by 3D distance between points of the
//! reference head, integrated over the cells of a UV grid; and sampling of spot
//! positions from a density (a Poisson process given the count).

use crate::error::BuildError;
use crate::phantom::texels::TexelMap;
use faceage_formats::model::ReferenceMesh;
use rand::Rng;

/// A UV grid over the reference head, evaluated on a texel raster of the head.
#[derive(Clone, Debug)]
pub struct DensityGrid {
    pub size: u32,
    /// Per covered raster texel: its head point (cm), area (cm²) and grid cell.
    positions: Vec<[f32; 3]>,
    areas: Vec<f32>,
    cells: Vec<u32>,
    /// Surface area of every grid cell (cm²).
    pub cell_area: Vec<f32>,
}

impl DensityGrid {
    /// A `size²` grid over the head of `mesh`/`positions` (cm), sampled on a
    /// `raster²` texel raster.
    pub fn new(mesh: &ReferenceMesh, positions: &[[f32; 3]], size: u32, raster: u32) -> Result<Self, BuildError> {
        if size == 0 || raster < size {
            return Err(BuildError::Invalid(format!(
                "spot density grid {size} needs a raster ≥ its size, got {raster}"
            )));
        }
        let map = TexelMap::new(mesh, positions, raster, raster)?;
        Ok(Self::from_map(&map, size))
    }

    /// The grid sampled on the texels of `map`.
    pub fn from_map(map: &TexelMap, size: u32) -> Self {
        let (w, h) = (map.width as usize, map.height as usize);
        let s = size as usize;
        let mut cell_area = vec![0.0f32; s * s];
        let mut out = Self { size, positions: Vec::new(), areas: Vec::new(), cells: Vec::new(), cell_area: Vec::new() };
        for &i in &map.covered {
            let i = i as usize;
            let (x, y) = (i % w, i / w);
            let cell = ((y * s / h).min(s - 1) * s + (x * s / w).min(s - 1)) as u32;
            let area = map.cm_per_texel[i].powi(2);
            out.positions.push(map.position[i]);
            out.areas.push(area);
            out.cells.push(cell);
            cell_area[cell as usize] += area;
        }
        out.cell_area = cell_area;
        out
    }

    pub fn cells(&self) -> usize {
        (self.size * self.size) as usize
    }

    /// Eq 7.1 integrated over each cell: the expected number of spots per cell. Each
    /// kernel is normalised over the surface, so the cells sum to `centres.len()`.
    pub fn density(&self, centres: &[[f32; 3]], sigma_cm: f32) -> Vec<f32> {
        let mut density = vec![0.0f64; self.cells()];
        let inv = 1.0 / (2.0 * sigma_cm as f64 * sigma_cm as f64);
        let reach2 = (3.5 * sigma_cm).powi(2);
        let mut weights: Vec<(u32, f64)> = Vec::new();
        for c in centres {
            weights.clear();
            let mut total = 0.0f64;
            for ((p, &a), &cell) in self.positions.iter().zip(&self.areas).zip(&self.cells) {
                let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
                if d2 < reach2 {
                    let k = (-(d2 as f64) * inv).exp() * a as f64;
                    total += k;
                    weights.push((cell, k));
                }
            }
            if total > 0.0 {
                for &(cell, k) in &weights {
                    density[cell as usize] += k / total;
                }
            }
        }
        density.into_iter().map(|d| d as f32).collect()
    }

    /// `count` head points drawn independently with probability ∝ `density` per
    /// cell, uniform over the cell's area (the points of a Poisson process given its count).
    pub fn sample(&self, density: &[f32], count: usize, rng: &mut impl Rng) -> Vec<[f32; 3]> {
        let mut cdf = Vec::with_capacity(self.positions.len());
        let mut acc = 0.0f64;
        for (&a, &cell) in self.areas.iter().zip(&self.cells) {
            let (d, ca) = (density[cell as usize].max(0.0) as f64, self.cell_area[cell as usize] as f64);
            if ca > 0.0 {
                acc += d * a as f64 / ca;
            }
            cdf.push(acc);
        }
        if acc <= 0.0 || count == 0 {
            return Vec::new();
        }
        (0..count)
            .map(|_| {
                let u = rng.random::<f64>() * acc;
                let t = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
                self.positions[t]
            })
            .collect()
    }
}

/// Pearson correlation of two equally long vectors over the entries where `keep` holds.
pub fn correlation(a: &[f32], b: &[f32], keep: impl Fn(usize) -> bool) -> f64 {
    let idx: Vec<usize> = (0..a.len().min(b.len())).filter(|&i| keep(i)).collect();
    let n = idx.len() as f64;
    if n < 2.0 {
        return f64::NAN;
    }
    let ma = idx.iter().map(|&i| a[i] as f64).sum::<f64>() / n;
    let mb = idx.iter().map(|&i| b[i] as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for &i in &idx {
        let (x, y) = (a[i] as f64 - ma, b[i] as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    sab / (saa * sbb).sqrt()
}
