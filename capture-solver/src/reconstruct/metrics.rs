//! Accuracy of reconstructed points against ground truth, with the Cramér–Rao bound over
//! the same samples.
//!
//! A true sample is a (frame, marker) pair that at least two cameras truly saw: cameras that
//! reported a centroid carrying that marker's label (the synthetic source knows). A
//! reconstructed point is matched to a marker by its provenance — the label most of its
//! centroids carry — and must lie within `match_distance_m` of the truth; otherwise, or if
//! the marker was already matched in that frame, it is a ghost. Labelled points (whose label
//! the reconstruction was given) match by that label.
//!
//! `rmse_mm` and `crlb_mm` are computed over exactly the matched samples, so their ratio
//! compares like with like; `crlb_all_mm` is the bound over every true sample, and a sample
//! that was not reconstructed counts against `recall`.

use calibration::Projector;
use glam::DVec3;
use serde::Serialize;

use super::crlb::{point_bound_m2, CrlbAccumulator};
use super::labelled::PointFrame;
use crate::take::CentroidFrame;

/// Accuracy figures of one take.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Accuracy {
    /// True samples: (frame, marker) pairs seen by at least two cameras.
    pub samples: usize,
    /// Of those, how many were reconstructed (matched by a point).
    pub reconstructed: usize,
    /// Points that matched no true sample.
    pub ghosts: usize,
    /// Points in all.
    pub points: usize,
    /// RMS 3D error over matched samples, millimetres.
    pub rmse_mm: Option<f64>,
    /// Cramér–Rao bound of the RMS error over the matched samples, millimetres.
    pub crlb_mm: Option<f64>,
    /// Cramér–Rao bound over every true sample, millimetres.
    pub crlb_all_mm: Option<f64>,
    /// `reconstructed / samples`.
    pub recall: Option<f64>,
    /// `ghosts / points`.
    pub ghost_rate: Option<f64>,
}

/// Streams frames into accuracy figures.
#[derive(Debug, Clone)]
pub struct AccuracyAccumulator {
    projectors: Vec<Projector>,
    camera_of: Vec<usize>,
    sigma_px: f64,
    match_distance_m: f64,
    crlb: CrlbAccumulator,
    crlb_all: CrlbAccumulator,
    sum2_m2: f64,
    acc: Accuracy,
}

impl AccuracyAccumulator {
    /// `camera_of` maps take camera ids to rig indices; `sigma_px` is the true centroid noise.
    pub fn new(projectors: Vec<Projector>, camera_of: Vec<usize>, sigma_px: f64) -> Self {
        Self {
            projectors,
            camera_of,
            sigma_px,
            match_distance_m: 0.01,
            crlb: CrlbAccumulator::default(),
            crlb_all: CrlbAccumulator::default(),
            sum2_m2: 0.0,
            acc: Accuracy::default(),
        }
    }

    /// Adds one frame: its centroids (with true labels), its points and the true positions.
    pub fn add(&mut self, frame: &CentroidFrame, points: &PointFrame, truth_m: &[DVec3]) {
        let mut seen: Vec<Vec<usize>> = vec![Vec::new(); truth_m.len()];
        for (take_cam, &rig_cam) in self.camera_of.iter().enumerate() {
            for c in frame.camera(take_cam) {
                if let Some(l) = c.label.and_then(|l| seen.get_mut(l as usize)) {
                    l.push(rig_cam);
                }
            }
        }
        let bounds: Vec<Option<f64>> = seen
            .iter()
            .zip(truth_m)
            .map(|(cams, x)| {
                (cams.len() >= 2)
                    .then(|| point_bound_m2(&self.projectors, cams, *x, self.sigma_px))
                    .flatten()
            })
            .collect();
        for b in bounds.iter().flatten() {
            self.acc.samples += 1;
            self.crlb_all.add(*b);
        }
        let mut matched = vec![false; truth_m.len()];
        for i in 0..points.len() {
            self.acc.points += 1;
            let m = points.labels[i].or_else(|| majority_label(frame, points, i));
            let hit = m.map(|m| m as usize).filter(|&m| {
                bounds.get(m).copied().flatten().is_some()
                    && !matched[m]
                    && (points.positions_m[i] - truth_m[m]).length() < self.match_distance_m
            });
            match hit {
                Some(m) => {
                    matched[m] = true;
                    self.acc.reconstructed += 1;
                    self.sum2_m2 += (points.positions_m[i] - truth_m[m]).length_squared();
                    if let Some(b) = bounds[m] {
                        self.crlb.add(b);
                    }
                }
                None => self.acc.ghosts += 1,
            }
        }
    }

    /// The figures so far.
    pub fn finish(&self) -> Accuracy {
        let a = &self.acc;
        Accuracy {
            rmse_mm: (a.reconstructed > 0)
                .then(|| (self.sum2_m2 / a.reconstructed as f64).sqrt() * 1e3),
            crlb_mm: self.crlb.rms_mm(),
            crlb_all_mm: self.crlb_all.rms_mm(),
            recall: (a.samples > 0).then(|| a.reconstructed as f64 / a.samples as f64),
            ghost_rate: (a.points > 0).then(|| a.ghosts as f64 / a.points as f64),
            ..a.clone()
        }
    }
}

/// The label most of point `i`'s centroids carry (`None` when most carry none).
fn majority_label(frame: &CentroidFrame, points: &PointFrame, i: usize) -> Option<u32> {
    let (cams, _) = points.observations(i);
    let a = points.obs_start.get(i).copied().unwrap_or(0) as usize;
    let mut labels: Vec<Option<u32>> = cams
        .iter()
        .enumerate()
        .map(|(k, &c)| {
            let idx = points.obs_centroid.get(a + k).copied().unwrap_or(u32::MAX) as usize;
            frame.camera(usize::from(c)).get(idx).and_then(|c| c.label)
        })
        .collect();
    labels.sort_unstable();
    let mut best: (usize, Option<u32>) = (0, None);
    for run in labels.chunk_by(|a, b| a == b) {
        if run.len() > best.0 {
            best = (run.len(), run[0]);
        }
    }
    best.1
}
