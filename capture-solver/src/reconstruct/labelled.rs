//! Reconstruction of a take whose centroids carry marker labels: every label seen by enough
//! cameras in a frame becomes one 3D point.

use std::collections::BTreeMap;

use calibration::{CameraRig, Projector};
use glam::DVec3;
use rayon::prelude::*;
use serde::Serialize;

use super::triangulate::{
    triangulate_robust_with, Observation, Rejection, Triangulated, TriangulationConfig, Workspace,
};
use super::ReconstructError;
use crate::take::{CentroidFrame, TakeInfo};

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
    /// Take camera id of each observation used.
    pub obs_camera: Vec<u16>,
    /// Index of each observation's centroid within its camera's list in the frame.
    pub obs_centroid: Vec<u32>,
    /// Reprojection residual of each observation, pixels.
    pub obs_residual_px: Vec<f32>,
    /// Covariance of each point, upper triangle `xx, xy, xz, yy, yz, zz`, m².
    pub covariance_m2: Vec<[f64; 6]>,
    /// 3D residual of each point: RMS distance to its rays, metres (see
    /// [`Triangulated::residual_3d_m`]).
    pub residual_3d_m: Vec<f32>,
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

    /// C3D camera mask of point `i`: bit `c` set when take camera `c` contributed (cameras
    /// beyond 31 are not representable and are left out).
    pub fn camera_mask(&self, i: usize) -> u32 {
        let (cams, _) = self.observations(i);
        cams.iter()
            .filter(|c| **c < 32)
            .fold(0, |m, c| m | (1 << c))
    }

    /// Mean reprojection residual of point `i`, pixels.
    pub fn mean_residual_px(&self, i: usize) -> Option<f64> {
        let (_, r) = self.observations(i);
        (!r.is_empty()).then(|| r.iter().map(|x| f64::from(*x)).sum::<f64>() / r.len() as f64)
    }

    /// An empty frame.
    pub fn new(frame: u32) -> Self {
        Self {
            frame,
            obs_start: vec![0],
            ..Self::default()
        }
    }

    /// An empty frame with room for `points` points and `observations` observations.
    pub fn with_capacity(frame: u32, points: usize, observations: usize) -> Self {
        let mut obs_start = Vec::with_capacity(points + 1);
        obs_start.push(0);
        Self {
            frame,
            labels: Vec::with_capacity(points),
            positions_m: Vec::with_capacity(points),
            obs_start,
            obs_camera: Vec::with_capacity(observations),
            obs_centroid: Vec::with_capacity(observations),
            obs_residual_px: Vec::with_capacity(observations),
            covariance_m2: Vec::with_capacity(points),
            residual_3d_m: Vec::with_capacity(points),
        }
    }

    /// RMS 1-σ position uncertainty of point `i`, `sqrt(trace Σ)`, metres.
    pub fn sigma_m(&self, i: usize) -> Option<f64> {
        self.covariance_m2
            .get(i)
            .map(|c| (c[0] + c[3] + c[5]).max(0.0).sqrt())
    }

    /// Appends a triangulated point; `provenance[k]` is the (take camera id, index in that
    /// camera's centroid list) of the `k`-th observation given to the triangulation.
    pub fn push(&mut self, label: Option<u32>, t: &Triangulated, provenance: &[(usize, usize)]) {
        if self.obs_start.is_empty() {
            self.obs_start.push(0);
        }
        self.labels.push(label);
        self.positions_m.push(t.point);
        self.residual_3d_m.push(t.residual_3d_m as f32);
        for (&i, r) in t.inliers.iter().zip(&t.residuals_px) {
            let (camera, centroid) = provenance
                .get(i)
                .copied()
                .unwrap_or((usize::MAX, usize::MAX));
            self.obs_camera.push(camera as u16);
            self.obs_centroid.push(centroid as u32);
            self.obs_residual_px.push(*r as f32);
        }
        self.obs_start.push(self.obs_camera.len() as u32);
        let c = &t.covariance_m2;
        self.covariance_m2.push([
            c[(0, 0)],
            c[(0, 1)],
            c[(0, 2)],
            c[(1, 1)],
            c[(1, 2)],
            c[(2, 2)],
        ]);
    }
}

/// Why a centroid was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CentroidRejection {
    /// x or y is NaN or infinite.
    NotFinite,
    /// The centroid lies outside its camera's image rectangle.
    OutsideImage,
}

/// Checks a centroid before use: finite, and inside the image (with a half-pixel border).
pub fn check_centroid(
    p: &Projector,
    c: &crate::take::Centroid,
) -> Result<glam::DVec2, CentroidRejection> {
    let px = glam::DVec2::new(c.x_px, c.y_px);
    if !px.is_finite() {
        return Err(CentroidRejection::NotFinite);
    }
    if !p.contains_pixel(px) {
        return Err(CentroidRejection::OutsideImage);
    }
    Ok(px)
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
    /// Centroids not used at all because they are unusable, by reason.
    pub rejected_centroids: BTreeMap<CentroidRejection, usize>,
    /// Sum of per-point mean residuals (for the mean), pixels.
    pub residual_sum_px: f64,
    /// Views dropped as outliers.
    pub outlier_views: usize,
}

impl LabelledReport {
    /// Adds another report's counts.
    pub fn merge(mut self, other: Self) -> Self {
        self.frames += other.frames;
        self.points += other.points;
        self.residual_sum_px += other.residual_sum_px;
        self.outlier_views += other.outlier_views;
        for (k, v) in other.rejected_centroids {
            *self.rejected_centroids.entry(k).or_default() += v;
        }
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

/// Frames of one labelled chunk by default (see [`reconstruct_chunk`]).
pub const CHUNK_FRAMES: usize = 64;

/// Reconstructs consecutive frames, reusing one set of buffers; from the second frame on,
/// each label's point starts from its prediction — its last point, and from the third frame
/// on its constant-velocity extrapolation (see [`reconstruct_frame_with`]).
pub fn reconstruct_chunk(
    projectors: &[Projector],
    camera_of: &[usize],
    frames: &[CentroidFrame],
    config: &TriangulationConfig,
) -> (Vec<PointFrame>, LabelledReport) {
    let mut buffers = FrameBuffers::default();
    let mut points = Vec::with_capacity(frames.len());
    let mut report = LabelledReport::default();
    for f in frames {
        let (p, r) = reconstruct_frame_with(projectors, camera_of, f, config, &mut buffers);
        points.push(p);
        report = report.merge(r);
    }
    (points, report)
}

/// Buffers of [`reconstruct_frame_with`], kept from frame to frame, and the last two
/// points of each label (the prediction of the next).
#[derive(Debug, Clone, Default)]
pub struct FrameBuffers {
    all: Vec<(u32, Observation, (usize, usize))>,
    start: Vec<usize>,
    slot: Vec<usize>,
    obs: Vec<Observation>,
    idx: Vec<(usize, usize)>,
    workspace: Workspace,
    triangulated: Triangulated,
    /// Per label, the last two points reconstructed: `(frame, position)`, newest first.
    history: Vec<[Option<(u32, DVec3)>; 2]>,
}

/// The start for a label's point in `frame` from its points in the previous two frames: at
/// constant velocity from both, or the last point alone.
fn predict(history: &[[Option<(u32, DVec3)>; 2]], label: u32, frame: u32) -> Option<DVec3> {
    let h = history.get(label as usize)?;
    match *h {
        [Some((f1, p1)), Some((f2, p2))]
            if f1.checked_add(1) == Some(frame) && f2.checked_add(2) == Some(frame) =>
        {
            Some(2.0 * p1 - p2)
        }
        [Some((f1, p1)), _] if f1.checked_add(1) == Some(frame) => Some(p1),
        _ => None,
    }
}

/// Reconstructs one frame: every label seen by enough cameras becomes one point, robustly
/// triangulated (see [`super::triangulate::triangulate_robust`]).
pub fn reconstruct_frame(
    projectors: &[Projector],
    camera_of: &[usize],
    frame: &CentroidFrame,
    config: &TriangulationConfig,
) -> (PointFrame, LabelledReport) {
    reconstruct_frame_with(
        projectors,
        camera_of,
        frame,
        config,
        &mut FrameBuffers::default(),
    )
}

/// [`reconstruct_frame`] with buffers kept by the caller. A label reconstructed in the
/// previous frame (`frame.frame − 1`) with the same buffers starts Gauss–Newton from its
/// prediction — at constant velocity when it was also reconstructed the frame before, else
/// its last point — instead of from the DLT (see
/// [`super::triangulate::triangulate_robust_with`]): normally the same minimum of the
/// reprojection error is found, to within its 1e-6 m convergence tolerance, for less work.
pub fn reconstruct_frame_with(
    projectors: &[Projector],
    camera_of: &[usize],
    frame: &CentroidFrame,
    config: &TriangulationConfig,
    buffers: &mut FrameBuffers,
) -> (PointFrame, LabelledReport) {
    let FrameBuffers {
        all,
        start,
        slot,
        obs,
        idx,
        workspace,
        triangulated: t,
        history,
    } = buffers;
    // (label, observation, (take camera, index in its list)), sorted by label then camera.
    all.clear();
    let mut report = LabelledReport {
        frames: 1,
        ..LabelledReport::default()
    };
    for (take_cam, &rig_cam) in camera_of.iter().enumerate() {
        let Some(p) = projectors.get(rig_cam) else {
            continue;
        };
        for (k, c) in frame.camera(take_cam).iter().enumerate() {
            let Some(label) = c.label else {
                continue;
            };
            match check_centroid(p, c) {
                Ok(px) => all.push((
                    label,
                    Observation {
                        camera: rig_cam,
                        px,
                    },
                    (take_cam, k),
                )),
                Err(why) => *report.rejected_centroids.entry(why).or_default() += 1,
            }
        }
    }
    // Cameras are visited in order, so a stable sort by label keeps each group in camera
    // order; labels are small integers, so sort by counting.
    let max_label = all.iter().map(|a| a.0 as usize).max().map_or(0, |m| m + 1);
    start.clear();
    start.resize(max_label + 1, 0);
    for a in all.iter() {
        start[a.0 as usize + 1] += 1;
    }
    for i in 1..start.len() {
        start[i] += start[i - 1];
    }
    let groups = start.windows(2).filter(|w| w[1] > w[0]).count();
    slot.clear();
    slot.resize(all.len(), 0);
    for (k, a) in all.iter().enumerate() {
        slot[start[a.0 as usize]] = k;
        start[a.0 as usize] += 1;
    }
    let mut out = PointFrame::with_capacity(frame.frame, groups, all.len());
    for group in slot.chunk_by(|&a, &b| all[a].0 == all[b].0) {
        obs.clear();
        idx.clear();
        obs.extend(group.iter().map(|&k| all[k].1));
        idx.extend(group.iter().map(|&k| all[k].2));
        let label = all[group[0]].0;
        let start = predict(history, label, frame.frame);
        match triangulate_robust_with(projectors, obs, start, config, workspace, t) {
            Ok(()) => {
                if history.len() <= label as usize {
                    history.resize(label as usize + 1, [None; 2]);
                }
                let h = &mut history[label as usize];
                *h = [Some((frame.frame, t.point)), h[0]];
                report.points += 1;
                report.residual_sum_px +=
                    t.residuals_px.iter().sum::<f64>() / t.residuals_px.len() as f64;
                report.outlier_views += obs.len() - t.inliers.len();
                out.push(Some(label), t, idx);
            }
            Err(why) => *report.rejected.entry(why).or_default() += 1,
        }
    }
    (out, report)
}

/// Reconstructs every frame, in parallel over chunks of [`CHUNK_FRAMES`] frames (each a
/// [`reconstruct_chunk`]); the output is the same with any number of threads (chunks are
/// independent and results are collected in order).
pub fn reconstruct_labelled(
    rig: &CameraRig,
    info: &TakeInfo,
    frames: &[CentroidFrame],
    config: &TriangulationConfig,
) -> Result<(Vec<PointFrame>, LabelledReport), ReconstructError> {
    config.validate()?;
    let camera_of = camera_map(rig, info)?;
    let projectors: Vec<Projector> = rig
        .cameras
        .iter()
        .map(calibration::Camera::projector)
        .collect();
    let results: Vec<(Vec<PointFrame>, LabelledReport)> = frames
        .par_chunks(CHUNK_FRAMES)
        .map(|c| reconstruct_chunk(&projectors, &camera_of, c, config))
        .collect();
    let mut points = Vec::with_capacity(frames.len());
    let mut report = LabelledReport::default();
    for (p, r) in results {
        points.extend(p);
        report = report.merge(r);
    }
    Ok((points, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::take::Centroid;

    /// The default scene over `duration_secs`, its projectors and its camera map.
    fn default_scene(duration_secs: f64) -> (crate::synthetic::Scene, Vec<Projector>, Vec<usize>) {
        let cfg = crate::synthetic::SceneConfig {
            duration_secs,
            ..crate::synthetic::SceneConfig::default()
        };
        let s = crate::synthetic::generate(&cfg, None).expect("scene");
        let projectors = s
            .rig
            .cameras
            .iter()
            .map(calibration::Camera::projector)
            .collect();
        let camera_of = camera_map(&s.rig, &s.info).expect("cameras");
        (s, projectors, camera_of)
    }

    #[test]
    fn a_whole_take_matches_the_streaming_frame_loop() {
        let (s, _, _) = default_scene(1.0);
        let tc = TriangulationConfig::default();
        let (points, report) =
            reconstruct_labelled(&s.rig, &s.info, &s.frames, &tc).expect("reconstructs");
        let config = super::super::pipeline::ReconstructConfig {
            mode: super::super::pipeline::Mode::Labelled,
            triangulation: tc,
            ..super::super::pipeline::ReconstructConfig::default()
        }
        .with_sigma(tc.centroid_sigma_px);
        let mut streamed = Vec::new();
        let mut frames = s.frames.iter();
        let r = super::super::pipeline::reconstruct_stream(
            &s.rig,
            &s.info,
            || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
            &config,
            |_, p| {
                streamed.push(p);
                Ok(())
            },
        )
        .expect("streams");
        assert_eq!(points.len(), s.frames.len());
        assert_eq!(points, streamed);
        assert_eq!(Some(report), r.labelled);
    }

    #[test]
    fn prediction_needs_the_previous_frame() {
        let (p1, p2) = (DVec3::new(1.0, 0.0, 0.0), DVec3::new(0.9, 0.0, 0.0));
        let history = vec![
            [Some((9, p1)), Some((8, p2))],
            [Some((9, p1)), Some((7, p2))],
            [Some((8, p1)), Some((7, p2))],
            [None, None],
            [Some((u32::MAX, p1)), None],
        ];
        // Constant velocity from two consecutive frames.
        assert_eq!(predict(&history, 0, 10), Some(DVec3::new(1.1, 0.0, 0.0)));
        // A gap before the last point: the last point alone.
        assert_eq!(predict(&history, 1, 10), Some(p1));
        // Not seen in the previous frame, never seen, beyond the history, frame numbers
        // that do not follow on: no prediction.
        assert_eq!(predict(&history, 2, 10), None);
        assert_eq!(predict(&history, 3, 10), None);
        assert_eq!(predict(&history, 7, 10), None);
        assert_eq!(predict(&history, 0, 9), None);
        assert_eq!(predict(&history, 4, 0), None);
    }

    #[test]
    fn predicted_starts_change_points_only_within_the_convergence_tolerance() {
        let (s, projectors, camera_of) = default_scene(1.0);
        let tc = TriangulationConfig::default();
        let (chunk, chunk_report) = reconstruct_chunk(&projectors, &camera_of, &s.frames, &tc);
        let mut cold_report = LabelledReport::default();
        let mut worst = 0.0f64;
        for (f, predicted) in s.frames.iter().zip(&chunk) {
            let (cold, r) = reconstruct_frame(&projectors, &camera_of, f, &tc);
            cold_report = cold_report.merge(r);
            assert_eq!(predicted.labels, cold.labels, "frame {}", f.frame);
            assert_eq!(predicted.obs_camera, cold.obs_camera, "frame {}", f.frame);
            for (a, b) in predicted.positions_m.iter().zip(&cold.positions_m) {
                worst = worst.max(a.distance(*b));
            }
            for (a, b) in predicted.obs_residual_px.iter().zip(&cold.obs_residual_px) {
                assert!((a - b).abs() < 1e-3, "frame {}: {a} vs {b}", f.frame);
            }
        }
        assert!(worst < 2e-6, "largest difference {worst} m");
        assert_eq!(chunk_report.points, cold_report.points);
        assert_eq!(chunk_report.rejected, cold_report.rejected);
        // Predictions were used: the chunk's points differ from the cold ones somewhere.
        assert!(worst > 0.0);
    }

    #[test]
    fn nan_and_out_of_image_centroids_are_counted_not_used() {
        let (s, projectors, camera_of) = default_scene(0.05);
        let mut frame = s.frames[0].clone();
        let clean = reconstruct_frame(
            &projectors,
            &camera_of,
            &frame,
            &TriangulationConfig::default(),
        );
        let labelled: Vec<usize> = (0..frame.centroids.len())
            .filter(|&i| frame.centroids[i].label.is_some())
            .collect();
        frame.centroids[labelled[0]].x_px = f64::NAN;
        frame.centroids[labelled[1]].y_px = f64::INFINITY;
        frame.centroids[labelled[2]] = Centroid {
            x_px: -50.0,
            ..frame.centroids[labelled[2]]
        };
        let (points, report) = reconstruct_frame(
            &projectors,
            &camera_of,
            &frame,
            &TriangulationConfig::default(),
        );
        assert_eq!(
            report.rejected_centroids.get(&CentroidRejection::NotFinite),
            Some(&2)
        );
        assert_eq!(
            report
                .rejected_centroids
                .get(&CentroidRejection::OutsideImage),
            Some(&1)
        );
        assert!(points.positions_m.iter().all(|p| p.is_finite()));
        assert!(points.len() + 1 >= clean.0.len());
        // The unlabelled path ignores them too.
        let geo = super::super::unlabelled::RigGeometry::new(projectors.clone());
        let (u, _, r) = super::super::unlabelled::reconstruct_frame(
            &geo,
            &camera_of,
            &frame,
            None,
            &super::super::unlabelled::UnlabelledConfig::default(),
        );
        assert!(u.positions_m.iter().all(|p| p.is_finite()));
        assert!(r.unused_centroids >= 3);
    }
}
