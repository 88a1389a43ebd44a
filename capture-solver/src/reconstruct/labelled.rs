//! Reconstruction of a take whose centroids carry marker labels: every label seen by enough
//! cameras in a frame becomes one 3D point.

use std::collections::BTreeMap;

use calibration::{CameraRig, Projector};
use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use super::triangulate::{residuals_px, triangulate_dlt, Observation, Rejection};
use super::ReconstructError;
use crate::take::{CentroidFrame, TakeInfo};

/// Options of labelled reconstruction.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LabelledConfig {
    /// Fewest cameras a point needs.
    pub min_cameras: usize,
}

impl Default for LabelledConfig {
    fn default() -> Self {
        Self { min_cameras: 2 }
    }
}

impl LabelledConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), ReconstructError> {
        if self.min_cameras < 2 {
            return Err(ReconstructError::Config {
                field: "min_cameras",
                what: format!("must be at least 2, got {}", self.min_cameras),
            });
        }
        Ok(())
    }
}

/// The 3D points of one frame, structure-of-arrays; point `i`'s observations are
/// `obs_start[i]..obs_start[i + 1]` of the `obs_*` arrays.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointFrame {
    /// Frame index.
    pub frame: u32,
    /// Marker label of each point (`None` for unlabelled points).
    pub labels: Vec<Option<u32>>,
    /// Positions, metres, world.
    pub positions_m: Vec<DVec3>,
    /// Offsets into the observation arrays; length points + 1.
    pub obs_start: Vec<u32>,
    /// Camera of each observation used.
    pub obs_camera: Vec<u16>,
    /// Reprojection residual of each observation, pixels.
    pub obs_residual_px: Vec<f32>,
}

impl PointFrame {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions_m.len()
    }

    /// Whether the frame has no points.
    pub fn is_empty(&self) -> bool {
        self.positions_m.is_empty()
    }

    /// Cameras and residuals of point `i`.
    pub fn observations(&self, i: usize) -> (&[u16], &[f32]) {
        let (Some(&a), Some(&b)) = (self.obs_start.get(i), self.obs_start.get(i + 1)) else {
            return (&[], &[]);
        };
        let r = a as usize..b as usize;
        (
            self.obs_camera.get(r.clone()).unwrap_or(&[]),
            self.obs_residual_px.get(r).unwrap_or(&[]),
        )
    }

    /// Mean reprojection residual of point `i`, pixels.
    pub fn mean_residual_px(&self, i: usize) -> Option<f64> {
        let (_, r) = self.observations(i);
        (!r.is_empty()).then(|| r.iter().map(|x| f64::from(*x)).sum::<f64>() / r.len() as f64)
    }

    fn push(
        &mut self,
        label: Option<u32>,
        position_m: DVec3,
        cameras: &[usize],
        residuals: &[f64],
    ) {
        if self.obs_start.is_empty() {
            self.obs_start.push(0);
        }
        self.labels.push(label);
        self.positions_m.push(position_m);
        self.obs_camera.extend(cameras.iter().map(|c| *c as u16));
        self.obs_residual_px
            .extend(residuals.iter().map(|r| *r as f32));
        self.obs_start.push(self.obs_camera.len() as u32);
    }
}

/// Counts of one run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LabelledReport {
    /// Frames processed.
    pub frames: usize,
    /// Points reconstructed.
    pub points: usize,
    /// Labels seen in a frame but not reconstructed, by reason.
    pub rejected: BTreeMap<Rejection, usize>,
    /// Sum of per-point mean residuals (for the mean), pixels.
    pub residual_sum_px: f64,
}

impl LabelledReport {
    fn merge(mut self, other: Self) -> Self {
        self.frames += other.frames;
        self.points += other.points;
        self.residual_sum_px += other.residual_sum_px;
        for (k, v) in other.rejected {
            *self.rejected.entry(k).or_default() += v;
        }
        self
    }

    /// Mean over points of the mean reprojection residual, pixels.
    pub fn mean_residual_px(&self) -> Option<f64> {
        (self.points > 0).then(|| self.residual_sum_px / self.points as f64)
    }
}

/// Maps take camera ids to rig camera indices by name.
pub fn camera_map(rig: &CameraRig, info: &TakeInfo) -> Result<Vec<usize>, ReconstructError> {
    info.cameras
        .iter()
        .map(|name| {
            rig.camera_index(name)
                .ok_or_else(|| ReconstructError::UnknownCamera { name: name.clone() })
        })
        .collect()
}

/// Reconstructs one frame.
pub fn reconstruct_frame(
    projectors: &[Projector],
    camera_of: &[usize],
    frame: &CentroidFrame,
    config: &LabelledConfig,
) -> (PointFrame, LabelledReport) {
    let mut by_label: BTreeMap<u32, Vec<Observation>> = BTreeMap::new();
    for (take_cam, &rig_cam) in camera_of.iter().enumerate() {
        for c in frame.camera(take_cam) {
            if let Some(label) = c.label {
                by_label.entry(label).or_default().push(Observation {
                    camera: rig_cam,
                    px: glam::DVec2::new(c.x_px, c.y_px),
                });
            }
        }
    }
    let mut out = PointFrame {
        frame: frame.frame,
        obs_start: vec![0],
        ..PointFrame::default()
    };
    let mut report = LabelledReport {
        frames: 1,
        ..LabelledReport::default()
    };
    for (label, obs) in by_label {
        let result = if obs.len() < config.min_cameras {
            Err(Rejection::TooFewViews)
        } else {
            triangulate_dlt(projectors, &obs)
        };
        match result {
            Ok(point) => {
                let res: Vec<f64> = residuals_px(projectors, &obs, point)
                    .into_iter()
                    .map(|r| r.unwrap_or(f64::NAN))
                    .collect();
                let cams: Vec<usize> = obs.iter().map(|o| o.camera).collect();
                out.push(Some(label), point, &cams, &res);
                report.points += 1;
                report.residual_sum_px += res.iter().sum::<f64>() / res.len() as f64;
            }
            Err(why) => *report.rejected.entry(why).or_default() += 1,
        }
    }
    (out, report)
}

/// Reconstructs every frame, in parallel over frames; the output is the same with any
/// number of threads (frames are independent and results are collected in order).
pub fn reconstruct_labelled(
    rig: &CameraRig,
    info: &TakeInfo,
    frames: &[CentroidFrame],
    config: &LabelledConfig,
) -> Result<(Vec<PointFrame>, LabelledReport), ReconstructError> {
    config.validate()?;
    let camera_of = camera_map(rig, info)?;
    let projectors: Vec<Projector> = rig
        .cameras
        .iter()
        .map(calibration::Camera::projector)
        .collect();
    let results: Vec<(PointFrame, LabelledReport)> = frames
        .par_iter()
        .map(|f| reconstruct_frame(&projectors, &camera_of, f, config))
        .collect();
    let mut points = Vec::with_capacity(results.len());
    let mut report = LabelledReport::default();
    for (p, r) in results {
        points.push(p);
        report = report.merge(r);
    }
    Ok((points, report))
}
