//! The age trend of the face's fine-detail contrast (`faceage::details::contrast`),
//! fitted on training photos within subjects: each photo's band energies and age less its
//! subject's means, so that who a subject is and how their photos were taken cancel, and
//! the surround's energy (hair, background: how sharp the print is) as a second regressor,
//! so that a subject's later, sharper prints do not count as ageing.

use faceage::details::contrast::{BandEnergies, CONTRAST_BANDS, FINEST_SIGMA_SHARE};
use faceage_formats::details::DetailContrast;
use nalgebra::{Matrix2, Vector2};

/// One training photo's measurement.
#[derive(Clone, Copy)]
pub struct ContrastSample<'a> {
    /// Index of the photo's subject.
    pub subject: usize,
    pub age: f64,
    pub energies: &'a BandEnergies,
}

/// Fewest photos (of subjects seen at least twice) a trend is fitted on.
const MIN_PHOTOS: usize = 10;

/// The per-band trend; `None` with fewer than `MIN_PHOTOS` usable photos or when their
/// ages do not vary within subjects.
pub fn fit(samples: &[ContrastSample]) -> Option<DetailContrast> {
    let usable: Vec<&ContrastSample> = samples
        .iter()
        .filter(|s| {
            s.energies.face.len() == CONTRAST_BANDS
                && s.energies.surround.as_ref().is_some_and(|v| v.len() == CONTRAST_BANDS)
        })
        .collect();
    // Subjects with two or more usable photos: only they show a change.
    let mut by_subject: std::collections::BTreeMap<usize, Vec<&ContrastSample>> = Default::default();
    for s in usable {
        by_subject.entry(s.subject).or_default().push(s);
    }
    by_subject.retain(|_, photos| photos.len() >= 2);
    let photos: usize = by_subject.values().map(Vec::len).sum();
    if photos < MIN_PHOTOS {
        return None;
    }
    let within = |value: &dyn Fn(&ContrastSample) -> f64| -> Vec<f64> {
        by_subject
            .values()
            .flat_map(|group| {
                let mean = group.iter().map(|s| value(s)).sum::<f64>() / group.len() as f64;
                group.iter().map(move |s| value(s) - mean).collect::<Vec<_>>()
            })
            .collect()
    };
    let age = within(&|s| s.age);
    let age_var: f64 = age.iter().map(|a| a * a).sum();
    if age_var <= 1e-9 {
        return None;
    }
    let (mut trend, mut error, mut surround_trend) = (Vec::new(), Vec::new(), Vec::new());
    for band in 0..CONTRAST_BANDS {
        let face = within(&|s| s.energies.face[band] as f64);
        let surround = within(&|s| s.energies.surround.as_ref().map_or(0.0, |v| v[band] as f64));
        surround_trend.push((dot(&age, &surround) / age_var) as f32);
        // Least squares face ~ age + surround (no intercept: every series is centred).
        let xtx = Matrix2::new(age_var, dot(&age, &surround), dot(&age, &surround), dot(&surround, &surround));
        let xty = Vector2::new(dot(&age, &face), dot(&surround, &face));
        let (slope, se) = match xtx.try_inverse() {
            Some(inverse) => {
                let beta = inverse * xty;
                let residual: f64 = face
                    .iter()
                    .zip(&age)
                    .zip(&surround)
                    .map(|((f, a), s)| (f - beta[0] * a - beta[1] * s).powi(2))
                    .sum();
                // Each subject's mean took one degree of freedom.
                let dof = (photos - by_subject.len()).saturating_sub(2).max(1) as f64;
                (beta[0], (residual / dof * inverse[(0, 0)]).sqrt())
            }
            None => (dot(&age, &face) / age_var, f64::NAN),
        };
        trend.push(slope as f32);
        error.push(se as f32);
    }
    Some(DetailContrast {
        finest_sigma_share: FINEST_SIGMA_SHARE,
        log_energy_per_year: trend,
        standard_error_per_year: error,
        surround_per_year: surround_trend,
        photos: photos as u32,
        subjects: by_subject.len() as u32,
    })
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Four subjects, five photos each: the face's band energy rises by `per_year`, the
    /// surround's varies with each photo's sharpness, and the face follows it by half.
    #[test]
    fn recovers_the_within_subject_trend_with_the_print_held() {
        let per_year = [0.03f32, 0.02, 0.01, 0.0];
        let mut energies = Vec::new();
        let mut meta = Vec::new();
        for subject in 0..4 {
            for k in 0..5 {
                let age = 20.0 + 8.0 * subject as f32 + 6.0 * k as f32;
                // Later photos are sharper prints, a confound the surround carries.
                let sharpness = 0.04 * age + [0.3, -0.2, 0.1, -0.4, 0.25][k];
                let offset = 1.5 * subject as f32;
                let face = (0..4).map(|b| offset - 6.0 + per_year[b] * age + 0.5 * sharpness).collect();
                let surround = Some((0..4).map(|_| sharpness - 3.0).collect());
                energies.push(BandEnergies { face, surround });
                meta.push((subject, age as f64));
            }
        }
        let samples: Vec<ContrastSample> = meta
            .iter()
            .zip(&energies)
            .map(|(&(subject, age), energies)| ContrastSample { subject, age, energies })
            .collect();
        let fitted = fit(&samples).expect("a trend");
        assert_eq!((fitted.photos, fitted.subjects), (20, 4));
        for (band, (&got, &want)) in fitted.log_energy_per_year.iter().zip(&per_year).enumerate() {
            assert!((got - want).abs() < 1e-4, "band {band}: {got} against {want}");
        }
        // The prints sharpen with age here (0.04 per year less the jitter's share), which a
        // fit without the surround would have counted as ageing.
        assert!(fitted.surround_per_year.iter().all(|&s| s > 0.03), "{:?}", fitted.surround_per_year);
        // One photo per subject shows no change.
        assert!(fit(&samples.iter().step_by(5).copied().collect::<Vec<_>>()).is_none());
    }
}
