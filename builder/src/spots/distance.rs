//! The point-pattern distance of §7.3.2: the Schuhmacher–Xia assignment metric
//! (optimal assignment by the Hungarian algorithm, distances cut off at `cutoff`)
//! with the density-weighted penalty of eq 7.2 for the unassigned points.

/// Parameters of the distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatternMetric {
    /// Cut-off c of the point distance d0 = min(|x − y|, c) (cm).
    pub cutoff_cm: f32,
    /// Radius ε of the balls that count the local density ρ_ε (cm).
    pub epsilon_cm: f32,
}

impl Default for PatternMetric {
    fn default() -> Self {
        Self { cutoff_cm: 3.0, epsilon_cm: 1.0 }
    }
}

impl PatternMetric {
    fn d0(&self, a: &[f32; 3], b: &[f32; 3]) -> f64 {
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        d.min(self.cutoff_cm) as f64
    }

    /// Sum of the assigned distances plus U(ξ, η) of eq 7.2 over the points of the
    /// larger pattern left unassigned. Symmetric; zero for equal patterns.
    pub fn distance(&self, xi: &[[f32; 3]], eta: &[[f32; 3]]) -> f64 {
        let (small, large) = if xi.len() <= eta.len() { (xi, eta) } else { (eta, xi) };
        let (n, m) = (small.len(), large.len());
        let mut cost = vec![0.0f64; n * m];
        for (i, a) in small.iter().enumerate() {
            for (j, b) in large.iter().enumerate() {
                cost[i * m + j] = self.d0(a, b);
            }
        }
        let assignment = hungarian(&cost, n, m);
        let mut assigned = vec![false; m];
        let mut total = 0.0;
        for (i, &j) in assignment.iter().enumerate() {
            assigned[j] = true;
            total += cost[i * m + j];
        }
        let e2 = self.epsilon_cm * self.epsilon_cm;
        let within = |x: &[f32; 3], set: &[[f32; 3]]| {
            set.iter().filter(|y| (x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2) <= e2).count()
                as f64
        };
        for (j, x) in large.iter().enumerate() {
            if assigned[j] {
                continue;
            }
            let nn = small.iter().map(|y| self.d0(x, y)).fold(self.cutoff_cm as f64, f64::min);
            total += nn * (within(x, large) - within(x, small)).abs();
        }
        total
    }
}

/// Minimum-cost assignment of each of `n` rows to a distinct one of `m ≥ n` columns
/// (`cost` row-major, finite); returns the column of every row. O(n² m) shortest
/// augmenting paths with potentials (Kuhn–Munkres).
pub fn hungarian(cost: &[f64], n: usize, m: usize) -> Vec<usize> {
    debug_assert!(n <= m && cost.len() == n * m);
    let inf = f64::INFINITY;
    let mut u = vec![0.0f64; n + 1];
    let mut v = vec![0.0f64; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    let mut minv = vec![inf; m + 1];
    let mut used = vec![false; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0usize;
        minv.iter_mut().for_each(|x| *x = inf);
        used.iter_mut().for_each(|x| *x = false);
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0usize;
            let row = &cost[(i0 - 1) * m..i0 * m];
            for j in 1..=m {
                if !used[j] {
                    let cur = row[j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            if j1 == 0 {
                break; // only with non-finite costs
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![0usize; n];
    for j in 1..=m {
        if p[j] != 0 {
            out[p[j] - 1] = j - 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    fn brute(cost: &[f64], n: usize, m: usize) -> f64 {
        fn go(cost: &[f64], n: usize, m: usize, i: usize, used: &mut Vec<bool>) -> f64 {
            if i == n {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..m {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[i * m + j] + go(cost, n, m, i + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        go(cost, n, m, 0, &mut vec![false; m])
    }

    #[test]
    fn hungarian_matches_brute_force() {
        let mut rng = Pcg64::seed_from_u64(5);
        for _ in 0..200 {
            let n = rng.random_range(1..=5);
            let m = rng.random_range(n..=6);
            let cost: Vec<f64> = (0..n * m).map(|_| rng.random_range(0.0..10.0)).collect();
            let a = hungarian(&cost, n, m);
            let mut seen = vec![false; m];
            for &j in &a {
                assert!(!seen[j]);
                seen[j] = true;
            }
            let got: f64 = a.iter().enumerate().map(|(i, &j)| cost[i * m + j]).sum();
            assert!((got - brute(&cost, n, m)).abs() < 1e-9);
        }
    }

    #[test]
    fn distance_is_symmetric_zero_on_equal_and_grows_with_displacement() {
        let mut rng = Pcg64::seed_from_u64(1);
        let metric = PatternMetric::default();
        let a: Vec<[f32; 3]> =
            (0..30).map(|_| [rng.random_range(0.0..10.0), rng.random_range(0.0..10.0), 0.0]).collect();
        let b: Vec<[f32; 3]> =
            (0..20).map(|_| [rng.random_range(0.0..10.0), rng.random_range(0.0..10.0), 0.0]).collect();
        assert_eq!(metric.distance(&a, &a), 0.0);
        assert!((metric.distance(&a, &b) - metric.distance(&b, &a)).abs() < 1e-9);
        let near: Vec<[f32; 3]> = a.iter().map(|p| [p[0] + 0.1, p[1], p[2]]).collect();
        let far: Vec<[f32; 3]> = a.iter().map(|p| [p[0] + 1.0, p[1], p[2]]).collect();
        assert!(metric.distance(&a, &near) < metric.distance(&a, &far));
        // Extra points in an empty region cost more than extra points among the others.
        let mut crowded = a.clone();
        crowded.extend(a.iter().take(5).map(|p| [p[0] + 0.05, p[1], p[2]]));
        let mut remote = a.clone();
        remote.extend((0..5).map(|k| [50.0 + k as f32 * 3.0, 50.0, 0.0]));
        assert!(metric.distance(&a, &crowded) < metric.distance(&a, &remote));
        assert!(metric.distance(&[], &a) > 0.0);
    }
}
