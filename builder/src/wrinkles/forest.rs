//! A compact random forest for per-texel classification: features quantised to
//! quantile bins, Gini splits over a random feature subset per node, class-weighted
//! counts, depth and leaf-size limits, one seeded RNG per tree, trees in parallel.
//! Bootstraps draw whole scans (groups), so every training scan has out-of-bag trees
//! whose predictions are honest estimates for choosing the threshold.

use faceage_formats::details::{WrinkleNode, WrinkleTree};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;

use crate::phantom::fields::mix64;

/// Forest hyper-parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct ForestOptions {
    pub trees: usize,
    pub max_depth: usize,
    pub min_leaf: usize,
    /// Features tried per split (0: √features).
    pub features_per_split: usize,
    /// Quantile bins per feature (at most 256).
    pub bins: usize,
    pub seed: u64,
}

impl Default for ForestOptions {
    fn default() -> Self {
        Self { trees: 32, max_depth: 16, min_leaf: 4, features_per_split: 0, bins: 48, seed: 1 }
    }
}

/// Training samples: row-major feature rows, labels, and the group (scan) of each row.
pub struct Samples {
    pub features: usize,
    pub rows: Vec<f32>,
    pub labels: Vec<u8>,
    pub groups: Vec<u32>,
}

/// A trained forest and, per tree, which groups it never saw.
pub struct Trained {
    pub trees: Vec<WrinkleTree>,
    pub out_of_bag: Vec<Vec<bool>>,
}

struct Binned {
    /// Per feature, ascending bin edges (bin b holds x with edges[b-1] < x ≤ edges[b]).
    edges: Vec<Vec<f32>>,
    /// Row-major bin indices.
    bins: Vec<u8>,
}

fn quantise(s: &Samples, bins: usize) -> Binned {
    let n = s.labels.len();
    let f = s.features;
    let edges: Vec<Vec<f32>> = (0..f)
        .into_par_iter()
        .map(|j| {
            let mut col: Vec<f32> = (0..n).map(|i| s.rows[i * f + j]).collect();
            col.sort_by(f32::total_cmp);
            let mut e: Vec<f32> = (1..bins).map(|b| col[(b * n / bins).min(n - 1)]).collect();
            e.dedup();
            e
        })
        .collect();
    let mut out = vec![0u8; n * f];
    out.par_chunks_mut(f).enumerate().for_each(|(i, row)| {
        for (j, o) in row.iter_mut().enumerate() {
            let x = s.rows[i * f + j];
            *o = edges[j].partition_point(|&e| e < x) as u8;
        }
    });
    Binned { edges, bins: out }
}

struct Grower<'a> {
    binned: &'a Binned,
    labels: &'a [u8],
    features: usize,
    /// Class weights (negative, positive).
    weight: [f64; 2],
    options: &'a ForestOptions,
    mtry: usize,
    nodes: Vec<WrinkleNode>,
}

impl Grower<'_> {
    fn leaf(&mut self, idx: &[u32]) -> u32 {
        let (mut neg, mut pos) = (0.0, 0.0);
        for &i in idx {
            if self.labels[i as usize] == 1 {
                pos += self.weight[1];
            } else {
                neg += self.weight[0];
            }
        }
        let p = if pos + neg > 0.0 { pos / (pos + neg) } else { 0.0 };
        self.nodes.push(WrinkleNode { feature: WrinkleNode::LEAF, value: p as f32, left: 0, right: 0 });
        (self.nodes.len() - 1) as u32
    }

    fn grow(&mut self, idx: &mut [u32], depth: usize, rng: &mut Pcg64) -> u32 {
        let positives = idx.iter().filter(|&&i| self.labels[i as usize] == 1).count();
        if depth >= self.options.max_depth
            || idx.len() < 2 * self.options.min_leaf
            || positives == 0
            || positives == idx.len()
        {
            return self.leaf(idx);
        }
        let Some((feature, bin)) = self.best_split(idx, rng) else {
            return self.leaf(idx);
        };
        let f = self.features;
        let goes_left = |i: u32| self.binned.bins[i as usize * f + feature] as usize <= bin;
        // In-place partition.
        let mut k = 0;
        for j in 0..idx.len() {
            if goes_left(idx[j]) {
                idx.swap(j, k);
                k += 1;
            }
        }
        let me = self.nodes.len();
        let value = self.binned.edges[feature][bin];
        self.nodes.push(WrinkleNode { feature: feature as u16, value, left: 0, right: 0 });
        let (l, r) = idx.split_at_mut(k);
        let left = self.grow(l, depth + 1, rng);
        let right = self.grow(r, depth + 1, rng);
        self.nodes[me].left = left;
        self.nodes[me].right = right;
        me as u32
    }

    /// The (feature, bin) of the best weighted-Gini split among `mtry` random features.
    fn best_split(&self, idx: &[u32], rng: &mut Pcg64) -> Option<(usize, usize)> {
        let f = self.features;
        let mut candidates: Vec<usize> = (0..f).collect();
        let mut best: Option<(f64, usize, usize)> = None;
        let [w0, w1] = self.weight;
        let mut total = [0usize; 2];
        for &i in idx {
            total[self.labels[i as usize] as usize] += 1;
        }
        let gini = |n0: f64, n1: f64| {
            let t = n0 + n1;
            if t > 0.0 {
                t - (n0 * n0 + n1 * n1) / t
            } else {
                0.0
            }
        };
        let parent = gini(total[0] as f64 * w0, total[1] as f64 * w1);
        for c in 0..self.mtry.min(f) {
            let pick = rng.random_range(c..f);
            candidates.swap(c, pick);
            let feature = candidates[c];
            let nb = self.binned.edges[feature].len() + 1;
            let mut hist = vec![[0usize; 2]; nb];
            for &i in idx {
                let b = self.binned.bins[i as usize * f + feature] as usize;
                hist[b][self.labels[i as usize] as usize] += 1;
            }
            let mut left = [0usize; 2];
            for (b, h) in hist.iter().enumerate().take(nb - 1) {
                left[0] += h[0];
                left[1] += h[1];
                let (nl, nr) = (left[0] + left[1], idx.len() - left[0] - left[1]);
                if nl < self.options.min_leaf || nr < self.options.min_leaf {
                    continue;
                }
                let score = gini(left[0] as f64 * w0, left[1] as f64 * w1)
                    + gini((total[0] - left[0]) as f64 * w0, (total[1] - left[1]) as f64 * w1);
                if score < parent - 1e-9 && best.is_none_or(|(s, _, _)| score < s) {
                    best = Some((score, feature, b));
                }
            }
        }
        best.map(|(_, f, b)| (f, b))
    }
}

/// Trains the forest; `groups` is the number of distinct groups in `samples.groups`.
pub fn train(samples: &Samples, groups: usize, options: &ForestOptions) -> Trained {
    let binned = quantise(samples, options.bins.clamp(2, 256));
    let f = samples.features;
    let mtry =
        if options.features_per_split == 0 { (f as f64).sqrt().ceil() as usize } else { options.features_per_split };
    let pos = samples.labels.iter().filter(|&&l| l == 1).count().max(1) as f64;
    let neg = (samples.labels.len() as f64 - pos).max(1.0);
    // Balanced classes overall: each class carries half the weight.
    let weight = [0.5 * samples.labels.len() as f64 / neg, 0.5 * samples.labels.len() as f64 / pos];
    let mut by_group: Vec<Vec<u32>> = vec![Vec::new(); groups];
    for (i, &g) in samples.groups.iter().enumerate() {
        by_group[g as usize].push(i as u32);
    }
    let results: Vec<(WrinkleTree, Vec<bool>)> = (0..options.trees)
        .into_par_iter()
        .map(|t| {
            let mut rng = Pcg64::seed_from_u64(mix64(options.seed ^ mix64(0x7472_6565 + t as u64)));
            let mut seen = vec![false; groups];
            let mut idx = Vec::new();
            for _ in 0..groups {
                let g = rng.random_range(0..groups);
                seen[g] = true;
                idx.extend_from_slice(&by_group[g]);
            }
            let mut grower = Grower {
                binned: &binned,
                labels: &samples.labels,
                features: f,
                weight,
                options,
                mtry,
                nodes: Vec::new(),
            };
            if idx.is_empty() {
                grower.leaf(&[]);
            } else {
                grower.grow(&mut idx, 0, &mut rng);
            }
            (WrinkleTree { nodes: grower.nodes }, seen.into_iter().map(|s| !s).collect())
        })
        .collect();
    let (trees, out_of_bag) = results.into_iter().unzip();
    Trained { trees, out_of_bag }
}

/// The probability one tree gives a feature vector.
pub fn predict_tree(tree: &WrinkleTree, x: &[f32]) -> f32 {
    let mut k = 0usize;
    loop {
        let Some(n) = tree.nodes.get(k) else { return 0.0 };
        if n.feature == WrinkleNode::LEAF {
            return n.value;
        }
        let v = x.get(n.feature as usize).copied().unwrap_or(0.0);
        k = if v <= n.value { n.left } else { n.right } as usize;
    }
}

/// Mean probability over `trees` (all trees when `use_tree` is `None`).
pub fn predict(trees: &[WrinkleTree], x: &[f32], use_tree: Option<&dyn Fn(usize) -> bool>) -> Option<f32> {
    let (mut sum, mut n) = (0.0f32, 0usize);
    for (t, tree) in trees.iter().enumerate() {
        if use_tree.is_none_or(|u| u(t)) {
            sum += predict_tree(tree, x);
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_a_two_feature_rule_and_is_deterministic() {
        let mut rng = Pcg64::seed_from_u64(3);
        let n = 4000;
        let mut rows = Vec::new();
        let mut labels = Vec::new();
        for _ in 0..n {
            let (a, b, c): (f32, f32, f32) = (rng.random(), rng.random(), rng.random());
            rows.extend([a, b, c]);
            labels.push(u8::from(a > 0.6 && b < 0.3));
        }
        let groups = (0..n as u32).map(|i| i % 10).collect();
        let s = Samples { features: 3, rows, labels, groups };
        let o = ForestOptions { trees: 8, ..ForestOptions::default() };
        let t = train(&s, 10, &o);
        let hit = |x: [f32; 3]| predict(&t.trees, &x, None).unwrap_or(0.0);
        assert!(hit([0.9, 0.1, 0.5]) > 0.8);
        assert!(hit([0.3, 0.1, 0.5]) < 0.2);
        assert!(hit([0.9, 0.8, 0.5]) < 0.2);
        assert_eq!(train(&s, 10, &o).trees, t.trees);
    }
}
