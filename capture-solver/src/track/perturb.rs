//! Seeded perturbations of a point cloud with known true classes, for measuring tracking
//! and labelling: scheduled dropouts (gaps) and 3D ghost points.

use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::cloud::PointCloudTake;
use super::take::Provenance;

/// What to do to a cloud.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerturbConfig {
    /// Seed of every draw.
    pub seed: u64,
    /// Fraction of markers given one scheduled gap.
    pub gap_marker_fraction: f64,
    /// Shortest and longest scheduled gap, seconds.
    pub gap_secs: [f64; 2],
    /// Gaps start no earlier than this, seconds (leaves a clean labelled start).
    pub gap_after_secs: f64,
    /// Ghost points as a fraction of all points after perturbation.
    pub ghost_fraction: f64,
    /// Of the ghosts, the fraction in still runs (reflections) rather than single frames.
    pub persistent_fraction: f64,
    /// Longest run of a persistent ghost, frames.
    pub max_ghost_run_frames: usize,
    /// Ghosts are drawn in the box around the true points grown by this, metres.
    pub ghost_margin_m: f64,
}

impl Default for PerturbConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            gap_marker_fraction: 0.3,
            gap_secs: [0.05, 0.5],
            gap_after_secs: 1.0,
            ghost_fraction: 0.05,
            persistent_fraction: 0.5,
            max_ghost_run_frames: 60,
            ghost_margin_m: 0.3,
        }
    }
}

/// A perturbed cloud, its true classes (`None` = ghost) and the scheduled gaps
/// `(marker, first frame, frames)`.
#[derive(Debug, Clone)]
pub struct Perturbed {
    /// The cloud.
    pub cloud: PointCloudTake,
    /// True class of each point.
    pub truth: Vec<Option<u32>>,
    /// Scheduled gaps.
    pub gaps: Vec<(u32, usize, usize)>,
}

/// Applies `config` to `cloud` whose points have true classes `truth` over `markers`
/// markers. Point labels are kept (ghosts get none).
pub fn perturb(
    cloud: &PointCloudTake,
    truth: &[Option<u32>],
    markers: usize,
    config: &PerturbConfig,
) -> Perturbed {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let frames = cloud.frames();
    let rate = cloud.rate_hz.max(1e-9);
    // Scheduled gaps on a random subset of markers.
    let mut order: Vec<usize> = (0..markers).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, rng.gen_range(0..=i));
    }
    let n_gapped = (config.gap_marker_fraction * markers as f64).ceil() as usize;
    let mut gaps = Vec::new();
    let first = (config.gap_after_secs * rate).ceil() as usize;
    for &m in order.iter().take(n_gapped.min(markers)) {
        let len = (rng.gen_range(config.gap_secs[0]..=config.gap_secs[1]) * rate)
            .round()
            .max(1.0) as usize;
        if first + len + 1 >= frames {
            continue;
        }
        let start = rng.gen_range(first..frames - len - 1);
        gaps.push((m as u32, start, len));
    }
    gaps.sort_unstable();
    let dropped = |f: usize, t: Option<u32>| {
        t.is_some_and(|m| {
            gaps.iter()
                .any(|&(g, s, l)| g == m && (s..s + l).contains(&f))
        })
    };
    // Bounding box of the true points.
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    for (p, t) in cloud.positions_m.iter().zip(truth) {
        if t.is_some() {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        lo = DVec3::ZERO;
        hi = DVec3::ONE;
    }
    lo -= DVec3::splat(config.ghost_margin_m);
    hi += DVec3::splat(config.ghost_margin_m);
    let kept: usize = (0..frames)
        .map(|f| {
            cloud
                .frame(f)
                .filter(|&i| !dropped(f, truth.get(i).copied().flatten()))
                .count()
        })
        .sum();
    let ghosts = (config.ghost_fraction / (1.0 - config.ghost_fraction).max(1e-9) * kept as f64)
        .round() as usize;
    // Ghost schedule: per frame, the ghost positions.
    let mut per_frame: Vec<Vec<DVec3>> = vec![Vec::new(); frames];
    let mut placed = 0;
    while placed < ghosts && frames > 0 {
        let p = DVec3::new(
            rng.gen_range(lo.x..=hi.x),
            rng.gen_range(lo.y..=hi.y),
            rng.gen_range(lo.z..=hi.z),
        );
        let f0 = rng.gen_range(0..frames);
        let run = if rng.gen::<f64>() < config.persistent_fraction {
            rng.gen_range(2..=config.max_ghost_run_frames.max(2))
        } else {
            1
        };
        for slot in per_frame.iter_mut().skip(f0).take(run) {
            if placed >= ghosts {
                break;
            }
            slot.push(p);
            placed += 1;
        }
    }
    let mut out = PointCloudTake::new(cloud.rate_hz);
    out.first_frame = cloud.first_frame;
    let mut out_truth = Vec::with_capacity(kept + ghosts);
    for (f, extra) in per_frame.iter().enumerate() {
        let mut pts = Vec::new();
        for i in cloud.frame(f) {
            let t = truth.get(i).copied().flatten();
            if dropped(f, t) {
                continue;
            }
            pts.push((cloud.positions_m[i], cloud.provenance[i], cloud.labels[i]));
            out_truth.push(t);
        }
        for p in extra {
            pts.push((*p, Provenance::MEASURED_UNKNOWN, None));
            out_truth.push(None);
        }
        out.push_frame(pts);
    }
    Perturbed {
        cloud: out,
        truth: out_truth,
        gaps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ghost_fraction_and_gapped_markers_are_as_configured() {
        let mut c = PointCloudTake::new(100.0);
        for f in 0..500 {
            c.push_frame((0..20).map(|m| {
                (
                    DVec3::new(m as f64 * 0.1, 0.0, f as f64 * 1e-3),
                    Provenance::MEASURED_UNKNOWN,
                    None,
                )
            }));
        }
        let truth: Vec<Option<u32>> = (0..c.len()).map(|i| Some((i % 20) as u32)).collect();
        let p = perturb(&c, &truth, 20, &PerturbConfig::default());
        assert_eq!(p.gaps.len(), 6);
        let ghosts = p.truth.iter().filter(|t| t.is_none()).count();
        let frac = ghosts as f64 / p.truth.len() as f64;
        assert!((frac - 0.05).abs() < 1e-3, "{frac}");
        assert_eq!(p.truth.len(), p.cloud.len());
        let again = perturb(&c, &truth, 20, &PerturbConfig::default());
        assert_eq!(again.cloud, p.cloud);
    }
}
