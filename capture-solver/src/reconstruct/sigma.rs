//! The centroid noise σ estimated from a take's own reprojection residuals.
//!
//! For a point triangulated by least squares from `n ≥ 3` views, view `c`'s residual
//! `r_c = π_c(X̂) − u_c` has, to first order, covariance `σ² (I − H_c)` with
//! `H_c = J_c (JᵀJ)⁻¹ J_cᵀ` its leverage (the fit absorbs 3 of the `2n` noise components, so
//! `Σ|r|² ≈ (2n − 3) σ²`). The leverage-corrected statistic `d_c² = r_cᵀ (I − H_c)⁻¹ r_c` is
//! then `σ² χ²(2)`, whose median is `2 ln 2 · σ²`. The estimate is
//!
//! `σ̂² = median_c(d_c²) / (2 ln 2)`
//!
//! over every view of every point with at least [`MIN_VIEWS`] views: a median, so outlier
//! views that survive the gate (fewer than half) barely move it. Two-view points are left out
//! (their residual has one degree of freedom, spread over both views).
//!
//! The residuals depend on which views the gate let in, and the gate on σ: the
//! reconstruction of a leading window is therefore repeated, each time at the last
//! estimate, until a round's estimate is within [`SigmaEstimateConfig::tolerance`] of the σ
//! it ran at, which is then the estimate (see [`super::pipeline::reconstruct_stream`]). From above, a gate that is too wide lets in some
//! outliers, which the median ignores; from below, a gate that is too narrow cuts the
//! distribution's tail and the estimate comes out between the start and the truth, so it
//! climbs back in a few rounds.

use calibration::Projector;
use glam::{DVec2, DVec3};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

use super::labelled::PointFrame;
use super::triangulate::leverage_corrected_residual2;
use super::ReconstructError;
use crate::take::CentroidFrame;

/// Fewest views of a point whose residuals enter the estimate.
pub const MIN_VIEWS: usize = 3;

/// The median of χ²(2), `2 ln 2`.
const CHI2_2_MEDIAN: f64 = 2.0 * std::f64::consts::LN_2;

/// How σ is estimated when it is not given.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SigmaEstimateConfig {
    /// Leading span of the take the estimate is made on, seconds, rounded up to whole chunks
    /// of the frame loop (the frames are held in memory meanwhile).
    pub window_secs: f64,
    /// When the window has fewer than `min_residuals` residuals (an empty volume at the start
    /// of a take), it is doubled up to this span, seconds.
    pub max_window_secs: f64,
    /// Residuals the estimate needs (its relative standard error is about `0.72 / sqrt(N)`:
    /// 5 % at 200).
    pub min_residuals: usize,
    /// σ of the first round, pixels.
    pub initial_sigma_px: f64,
    /// Rounds at most.
    pub max_iterations: usize,
    /// Stop once a round's estimate is within this fraction of the σ the round ran at.
    pub tolerance: f64,
    /// σ used when the estimate cannot be made (too few residuals in the longest window),
    /// pixels.
    pub fallback_sigma_px: f64,
}

impl Default for SigmaEstimateConfig {
    fn default() -> Self {
        Self {
            window_secs: 1.0,
            max_window_secs: 16.0,
            min_residuals: 200,
            initial_sigma_px: 1.0,
            max_iterations: 12,
            tolerance: 0.002,
            fallback_sigma_px: 0.2,
        }
    }
}

impl SigmaEstimateConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), ReconstructError> {
        let bad = |field, what: String| Err(ReconstructError::Config { field, what });
        for (field, v) in [
            ("sigma_estimate.window_secs", self.window_secs),
            ("sigma_estimate.max_window_secs", self.max_window_secs),
            ("sigma_estimate.initial_sigma_px", self.initial_sigma_px),
            ("sigma_estimate.tolerance", self.tolerance),
            ("sigma_estimate.fallback_sigma_px", self.fallback_sigma_px),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("must be positive, got {v}"));
            }
        }
        if self.max_window_secs < self.window_secs {
            return bad(
                "sigma_estimate.max_window_secs",
                format!(
                    "must be at least window_secs ({}), got {}",
                    self.window_secs, self.max_window_secs
                ),
            );
        }
        if self.max_iterations == 0 {
            return bad("sigma_estimate.max_iterations", "must be at least 1".into());
        }
        if self.min_residuals == 0 {
            return bad("sigma_estimate.min_residuals", "must be at least 1".into());
        }
        Ok(())
    }

    /// Frames of a span at `rate_hz` (120 Hz when the rate is unknown), at least one.
    pub fn frames(secs: f64, rate_hz: f64) -> usize {
        let rate = if rate_hz.is_finite() && rate_hz > 0.0 {
            rate_hz
        } else {
            120.0
        };
        ((secs * rate).ceil() as usize).max(1)
    }
}

/// The outcome of an estimate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SigmaEstimate {
    /// The estimate, pixels; `None` when the window had fewer than `min_residuals` residuals
    /// (then the fallback was used).
    pub sigma_px: Option<f64>,
    /// Leading frames the estimate was made on.
    pub frames: usize,
    /// Residuals (views of points with at least [`MIN_VIEWS`] views) in the last round.
    pub residuals: usize,
    /// Rounds of reconstruction of the window.
    pub iterations: usize,
}

/// Appends the leverage-corrected squared residual `d²` (px², see the module doc) of every
/// view of every point of `points` that has at least [`MIN_VIEWS`] views, reading the
/// centroids from `frame`; `camera_of` maps take camera ids to indices of `projectors`.
/// Views whose residual covariance is singular (a view that alone pins a direction) are left
/// out, and so are points behind a camera.
pub fn leverage_corrected_residuals(
    projectors: &[Projector],
    camera_of: &[usize],
    frame: &CentroidFrame,
    points: &PointFrame,
    out: &mut Vec<f64>,
) {
    let mut views: Vec<(DVec2, DVec3, DVec3)> = Vec::new();
    for i in 0..points.len() {
        let (Some(&a), Some(&b)) = (points.obs_start.get(i), points.obs_start.get(i + 1)) else {
            continue;
        };
        let (a, b) = (a as usize, b as usize);
        if b < a + MIN_VIEWS {
            continue;
        }
        let x = points.positions_m[i];
        views.clear();
        let mut jtj = Matrix3::<f64>::zeros();
        let mut ok = true;
        for k in a..b {
            let (Some(&tc), Some(&idx)) = (points.obs_camera.get(k), points.obs_centroid.get(k))
            else {
                ok = false;
                break;
            };
            let tc = usize::from(tc);
            let centroid = frame.camera(tc).get(idx as usize);
            let projector = camera_of.get(tc).and_then(|&rc| projectors.get(rc));
            let (Some(c), Some(p)) = (centroid, projector) else {
                ok = false;
                break;
            };
            let Some((px, j)) = p.project_with_point_jacobian(x) else {
                ok = false;
                break;
            };
            jtj += j.transpose() * j;
            views.push((
                px - DVec2::new(c.x_px, c.y_px),
                DVec3::new(j[(0, 0)], j[(0, 1)], j[(0, 2)]),
                DVec3::new(j[(1, 0)], j[(1, 1)], j[(1, 2)]),
            ));
        }
        let Some(m) = jtj.try_inverse().filter(|_| ok) else {
            continue;
        };
        for &(r, ju, jv) in &views {
            let (d2, well_conditioned) = leverage_corrected_residual2(r, ju, jv, &m, true);
            if well_conditioned && d2.is_finite() {
                out.push(d2);
            }
        }
    }
}

/// σ from leverage-corrected squared residuals (see the module doc), pixels: `None` when
/// there are none. Reorders `d2`; the result does not depend on its order.
pub fn sigma_from_residuals(d2: &mut [f64]) -> Option<f64> {
    if d2.is_empty() {
        return None;
    }
    let mid = d2.len() / 2;
    let (_, &mut upper, _) = d2.select_nth_unstable_by(mid, f64::total_cmp);
    let median = if d2.len() % 2 == 1 {
        upper
    } else {
        // The largest of the lower half (all ≤ `upper` after the selection).
        let lower = d2[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    };
    let sigma = (median / CHI2_2_MEDIAN).sqrt();
    (sigma.is_finite() && sigma > 0.0).then_some(sigma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn the_median_of_sigma_squared_chi2_two_gives_sigma() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let sigma = 0.7;
        let n = Normal::new(0.0, sigma).expect("normal");
        let mut d2: Vec<f64> = (0..20_000)
            .map(|_| {
                let (a, b): (f64, f64) = (n.sample(&mut rng), n.sample(&mut rng));
                a * a + b * b
            })
            .collect();
        // A tenth of gross outliers moves the median to the 55th percentile: σ 7 % high.
        d2.extend((0..2000).map(|k| 100.0 + f64::from(k)));
        let s = sigma_from_residuals(&mut d2).expect("estimate");
        assert!((s / sigma - 1.0).abs() < 0.10, "{s}");
        let mut clean: Vec<f64> = d2.iter().copied().filter(|v| *v < 100.0).collect();
        let s = sigma_from_residuals(&mut clean).expect("estimate");
        assert!((s / sigma - 1.0).abs() < 0.02, "{s}");
        assert_eq!(sigma_from_residuals(&mut []), None);
        assert_eq!(sigma_from_residuals(&mut [0.0]), None);
    }

    #[test]
    fn window_spans_become_whole_frames() {
        assert_eq!(SigmaEstimateConfig::frames(2.0, 120.0), 240);
        assert_eq!(SigmaEstimateConfig::frames(0.001, 100.0), 1);
        assert_eq!(SigmaEstimateConfig::frames(1.0, f64::NAN), 120);
        assert!(SigmaEstimateConfig::default().validate().is_ok());
        let bad = SigmaEstimateConfig {
            window_secs: 2.0,
            max_window_secs: 1.0,
            ..SigmaEstimateConfig::default()
        };
        assert!(bad.validate().is_err());
    }
}
