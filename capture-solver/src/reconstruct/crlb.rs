//! The Cramér–Rao lower bound of 3D marker error for a rig, true points and centroid noise.
//!
//! For a true point `X` seen by cameras `C`, with i.i.d. Gaussian centroid noise of standard
//! deviation σ on each pixel axis, the Fisher information of `X` is
//! `F = Σ_{c∈C} J_cᵀ J_c / σ²`, `J_c = ∂π_c/∂X` (2×3, distortion included). Any unbiased
//! estimator has covariance ⪰ `F⁻¹`, so its mean squared 3D error is at least `trace(F⁻¹)`.
//! Over many samples the bound on the RMS error is `sqrt(mean trace(F⁻¹))`.

use calibration::Projector;
use glam::DVec3;
use nalgebra::Matrix3;

/// `trace(F⁻¹)` for one point, m², or `None` when the information is singular (fewer than
/// two independent views) or the point is behind a camera.
pub fn point_bound_m2(
    projectors: &[Projector],
    cameras: &[usize],
    point: DVec3,
    sigma_px: f64,
) -> Option<f64> {
    let mut fisher = Matrix3::<f64>::zeros();
    for &c in cameras {
        let (_, j) = projectors.get(c)?.project_with_point_jacobian(point)?;
        fisher += j.transpose() * j;
    }
    let inv = fisher.try_inverse()?;
    let trace = inv.trace() * sigma_px * sigma_px;
    (trace.is_finite() && trace > 0.0 && inv.diagonal().iter().all(|d| *d > 0.0)).then_some(trace)
}

/// Accumulates the bound over samples.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CrlbAccumulator {
    /// Sum of `trace(F⁻¹)`, m².
    pub sum_m2: f64,
    /// Number of samples.
    pub samples: usize,
}

impl CrlbAccumulator {
    /// Adds one sample's bound.
    pub fn add(&mut self, bound_m2: f64) {
        self.sum_m2 += bound_m2;
        self.samples += 1;
    }

    /// Merges another accumulator.
    pub fn merge(&mut self, other: Self) {
        self.sum_m2 += other.sum_m2;
        self.samples += other.samples;
    }

    /// The RMS bound, millimetres (`None` without samples).
    pub fn rms_mm(&self) -> Option<f64> {
        (self.samples > 0).then(|| (self.sum_m2 / self.samples as f64).sqrt() * 1e3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reconstruct::triangulate::{triangulate_robust, Observation, TriangulationConfig};
    use crate::synthetic::rig::{generate_rig, RigConfig};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn bound_matches_a_monte_carlo_estimate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let rig = generate_rig(
            &RigConfig {
                cameras: 4,
                ..RigConfig::default()
            },
            &mut rng,
        );
        let cams: Vec<Projector> = rig
            .cameras
            .iter()
            .map(calibration::Camera::projector)
            .collect();
        let sigma = 0.5;
        let noise = Normal::new(0.0, sigma).expect("normal");
        for point in [DVec3::new(0.3, -0.2, 1.2), DVec3::new(-1.0, 0.8, 0.3)] {
            let seen: Vec<usize> = (0..cams.len())
                .filter(|&c| cams[c].project_visible(point).is_ok())
                .collect();
            assert!(seen.len() >= 3);
            let bound = point_bound_m2(&cams, &seen, point, sigma).expect("bound");
            let trials = 4000;
            let mut sum2 = 0.0;
            for _ in 0..trials {
                let obs: Vec<Observation> = seen
                    .iter()
                    .map(|&c| {
                        let px = cams[c].project(point).expect("front");
                        Observation {
                            camera: c,
                            px: px
                                + glam::DVec2::new(noise.sample(&mut rng), noise.sample(&mut rng)),
                        }
                    })
                    .collect();
                let cfg = TriangulationConfig {
                    centroid_sigma_px: sigma,
                    gate_px: Some(100.0),
                    ..TriangulationConfig::default()
                };
                let t = triangulate_robust(&cams, &obs, &cfg).expect("triangulates");
                sum2 += (t.point - point).length_squared();
            }
            let mse = sum2 / f64::from(trials);
            // 4000 trials of a 3-dof χ²-like error: relative standard error ≈ 1.3 %.
            let r = mse / bound;
            assert!((0.94..1.06).contains(&r), "Monte-Carlo MSE / bound = {r}");
        }
    }
}
