//! Accuracy of reconstructed points against ground truth, with the Cramér–Rao bound over
//! the same samples.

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
    /// Of those, how many were reconstructed under the right label.
    pub reconstructed: usize,
    /// RMS 3D error over reconstructed samples, millimetres.
    pub rmse_mm: Option<f64>,
    /// Cramér–Rao bound of the RMS error over the same samples, millimetres.
    pub crlb_mm: Option<f64>,
    /// `reconstructed / samples`.
    pub recall: Option<f64>,
}

/// Compares labelled points with the truth. The cameras that truly see a marker are those
/// that reported a centroid labelled with it; `camera_of` maps take camera ids to rig
/// indices; `truth_m(frame)` gives the true marker positions of a frame.
pub fn labelled_accuracy<'a>(
    projectors: &[Projector],
    camera_of: &[usize],
    frames: &[CentroidFrame],
    points: &[PointFrame],
    truth_m: impl Fn(usize) -> &'a [DVec3],
    sigma_px: f64,
) -> Accuracy {
    let mut crlb = CrlbAccumulator::default();
    let (mut sum2, mut reconstructed, mut samples) = (0.0, 0usize, 0usize);
    for (frame, pts) in frames.iter().zip(points) {
        let truth = truth_m(frame.frame as usize);
        let mut seen: Vec<Vec<usize>> = vec![Vec::new(); truth.len()];
        for (take_cam, &rig_cam) in camera_of.iter().enumerate() {
            for c in frame.camera(take_cam) {
                if let Some(l) = c.label.and_then(|l| seen.get_mut(l as usize)) {
                    l.push(rig_cam);
                }
            }
        }
        for (m, cams) in seen.iter().enumerate() {
            if cams.len() < 2 {
                continue;
            }
            let Some(bound) = point_bound_m2(projectors, cams, truth[m], sigma_px) else {
                continue;
            };
            samples += 1;
            crlb.add(bound);
            if let Some(i) = pts.labels.iter().position(|l| *l == Some(m as u32)) {
                reconstructed += 1;
                sum2 += (pts.positions_m[i] - truth[m]).length_squared();
            }
        }
    }
    Accuracy {
        samples,
        reconstructed,
        rmse_mm: (reconstructed > 0).then(|| (sum2 / reconstructed as f64).sqrt() * 1e3),
        crlb_mm: crlb.rms_mm(),
        recall: (samples > 0).then(|| reconstructed as f64 / samples as f64),
    }
}
