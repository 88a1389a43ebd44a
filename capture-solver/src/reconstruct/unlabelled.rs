//! Reconstruction from anonymous centroids: which centroids in different cameras are the
//! same marker, then robust triangulation of each group.
//!
//! Per frame:
//! 1. **Tracking** (when predictions are given): each predicted point is projected into every
//!    camera and takes the nearest unused centroid within the prediction gate
//!    ([`UnlabelledConfig::prediction_gate_used_px`]); the group is triangulated robustly,
//!    Gauss–Newton starting from the prediction ([`triangulate_robust_with`]), which drops
//!    views that fail the residual gate. Two views suffice for a tracked point.
//! 2. **Cold start** on the centroids left: for every camera pair, each centroid's epipolar
//!    line selects candidates in the other camera (within
//!    [`UnlabelledConfig::epipolar_gate_used_px`]); each candidate pair's two-view point is
//!    projected into every other camera to collect support (nearest unused centroid within
//!    twice the residual gate's radius, [`TriangulationConfig::gate_radius_px`]). The
//!    candidate with the most support wins if it has at least `min_cameras_cold` views; it is
//!    then triangulated robustly.
//!
//! Under the default χ² residual gate all three radii grow with the centroid noise σ, so the
//! same config holds from 0.2 to 2 px; with an explicit `triangulation.gate_px` they are the
//! fixed pixel values of the config.
//!
//! A centroid is used by at most one point (greedy assignment, in a fixed order, so the
//! result is deterministic). Ghost centroids (reflections) rarely find support in a third
//! camera, so ghost 3D points are rejected by the support requirement.
//!
//! Takes are processed in chunks of `chunk_frames`: the first frame of a chunk starts cold,
//! later frames track the previous frame's points with a constant-velocity prediction.
//! Chunks are independent, so they run in parallel with identical results for any thread
//! count.

use calibration::Projector;
use glam::{DVec2, DVec3};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::labelled::PointFrame;
use super::triangulate::{
    triangulate_dlt, triangulate_robust_with, Observation, Triangulated, TriangulationConfig,
    Workspace,
};
use super::ReconstructError;
use crate::take::CentroidFrame;

/// Options of unlabelled reconstruction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UnlabelledConfig {
    /// Triangulation and outlier gate (its radius, [`TriangulationConfig::gate_radius_px`],
    /// also bounds the support search of the cold start: twice it around a two-view point's
    /// projection).
    pub triangulation: TriangulationConfig,
    /// Views a point found without a prediction needs (ghost rejection).
    pub min_cameras_cold: usize,
    /// Largest distance of a match from its epipolar line, pixels; under the χ² gate (no
    /// explicit `triangulation.gate_px`) at least `√2` times the gate's radius (both
    /// centroids' noise moves the distance), see [`UnlabelledConfig::epipolar_gate_used_px`].
    pub epipolar_gate_px: f64,
    /// Search radius around a predicted point's projection, pixels; under the χ² gate at least
    /// twice the gate's radius (the prediction's own error adds to the centroid's noise), see
    /// [`UnlabelledConfig::prediction_gate_used_px`].
    pub prediction_gate_px: f64,
    /// Frames per independently processed chunk (the first of each starts cold).
    pub chunk_frames: usize,
    /// Two points closer than this are one marker seen twice; the second is dropped, metres.
    pub duplicate_distance_m: f64,
}

impl Default for UnlabelledConfig {
    fn default() -> Self {
        Self {
            triangulation: TriangulationConfig::default(),
            min_cameras_cold: 3,
            epipolar_gate_px: 1.5,
            prediction_gate_px: 8.0,
            chunk_frames: 64,
            duplicate_distance_m: 0.004,
        }
    }
}

impl UnlabelledConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), ReconstructError> {
        self.triangulation.validate()?;
        let bad = |field, what: String| Err(ReconstructError::Config { field, what });
        if self.min_cameras_cold < 2 {
            return bad(
                "min_cameras_cold",
                format!("must be at least 2, got {}", self.min_cameras_cold),
            );
        }
        for (field, v) in [
            ("epipolar_gate_px", self.epipolar_gate_px),
            ("prediction_gate_px", self.prediction_gate_px),
            ("duplicate_distance_m", self.duplicate_distance_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("must be positive, got {v}"));
            }
        }
        if self.chunk_frames == 0 {
            return bad("chunk_frames", "must be at least 1".into());
        }
        Ok(())
    }

    /// The epipolar gate applied, pixels: `epipolar_gate_px`, widened under the χ² residual
    /// gate to `√2 · σ · sqrt(χ²)` when σ is large (6.1 σ at the default 1e-4).
    pub fn epipolar_gate_used_px(&self) -> f64 {
        let t = &self.triangulation;
        if t.gate_px.is_some() {
            self.epipolar_gate_px
        } else {
            self.epipolar_gate_px
                .max(std::f64::consts::SQRT_2 * t.gate_radius_px())
        }
    }

    /// The prediction search radius applied, pixels: `prediction_gate_px`, widened under the
    /// χ² residual gate to twice the gate's radius when σ is large (8.6 σ at the default 1e-4).
    pub fn prediction_gate_used_px(&self) -> f64 {
        let t = &self.triangulation;
        if t.gate_px.is_some() {
            self.prediction_gate_px
        } else {
            self.prediction_gate_px.max(2.0 * t.gate_radius_px())
        }
    }
}

/// Rig quantities reused every frame: projectors and, per camera pair, the essential matrix.
#[derive(Debug, Clone)]
pub struct RigGeometry {
    /// Projectors, rig order.
    pub projectors: Vec<Projector>,
    /// `essential[a * n + b]` maps a normalized point of camera `a` to its epipolar line in
    /// camera `b`: `l_b = E x_a` with `E = [t]× R` of `b_from_a`.
    essential: Vec<Matrix3<f64>>,
}

impl RigGeometry {
    /// Precomputes the geometry of a rig's projectors.
    pub fn new(projectors: Vec<Projector>) -> Self {
        let n = projectors.len();
        let mut essential = Vec::with_capacity(n * n);
        for a in &projectors {
            for b in &projectors {
                // b_from_a = b_from_world ∘ world_from_a.
                let r = b.rotation * a.rotation.transpose();
                let t = b.translation - r * a.translation;
                let tx = Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0);
                essential.push(tx * calibration::convert::matrix3(r));
            }
        }
        Self {
            projectors,
            essential,
        }
    }

    fn essential(&self, a: usize, b: usize) -> &Matrix3<f64> {
        &self.essential[a * self.projectors.len() + b]
    }
}

/// Buckets of one camera's centroids on a coarse image grid, for radius queries.
struct ImageGrid {
    cell_px: f64,
    cols: usize,
    rows: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl ImageGrid {
    fn new(points: &[DVec2], size_px: [f64; 2], cell_px: f64) -> Self {
        let cols = ((size_px[0] / cell_px).ceil() as usize).max(1);
        let rows = ((size_px[1] / cell_px).ceil() as usize).max(1);
        let cell_of = |p: &DVec2| -> usize {
            let cx = ((p.x + 0.5) / cell_px)
                .floor()
                .clamp(0.0, (cols - 1) as f64) as usize;
            let cy = ((p.y + 0.5) / cell_px)
                .floor()
                .clamp(0.0, (rows - 1) as f64) as usize;
            cy * cols + cx
        };
        let mut count = vec![0_u32; cols * rows + 1];
        for p in points {
            count[cell_of(p) + 1] += 1;
        }
        for i in 1..count.len() {
            count[i] += count[i - 1];
        }
        let mut fill = count.clone();
        let mut items = vec![0_u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = cell_of(p);
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self {
            cell_px,
            cols,
            rows,
            start: count,
            items,
        }
    }

    /// The nearest point within `radius_px` of `q` that `usable` accepts.
    fn nearest(
        &self,
        points: &[DVec2],
        q: DVec2,
        radius_px: f64,
        usable: impl Fn(usize) -> bool,
    ) -> Option<(usize, f64)> {
        let lo_x = (((q.x + 0.5 - radius_px) / self.cell_px).floor().max(0.0)) as usize;
        let lo_y = (((q.y + 0.5 - radius_px) / self.cell_px).floor().max(0.0)) as usize;
        let hi_x = ((((q.x + 0.5 + radius_px) / self.cell_px).floor()).max(0.0) as usize)
            .min(self.cols - 1);
        let hi_y = ((((q.y + 0.5 + radius_px) / self.cell_px).floor()).max(0.0) as usize)
            .min(self.rows - 1);
        let mut best: Option<(usize, f64)> = None;
        let r2 = radius_px * radius_px;
        for cy in lo_y..=hi_y {
            for cx in lo_x..=hi_x {
                let c = cy * self.cols + cx;
                for &i in &self.items[self.start[c] as usize..self.start[c + 1] as usize] {
                    let i = i as usize;
                    let d2 = (points[i] - q).length_squared();
                    if d2 <= r2 && usable(i) && best.is_none_or(|(_, b)| d2 < b) {
                        best = Some((i, d2));
                    }
                }
            }
        }
        best.map(|(i, d2)| (i, d2.sqrt()))
    }
}

/// One camera's centroids, prepared for matching.
struct CameraCentroids {
    px: Vec<DVec2>,
    normalized: Vec<Option<DVec2>>,
    used: Vec<bool>,
    grid: ImageGrid,
}

/// Counts of unlabelled reconstruction.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct UnlabelledReport {
    /// Frames processed.
    pub frames: usize,
    /// Points found by tracking a prediction.
    pub tracked_points: usize,
    /// Points found from scratch.
    pub cold_points: usize,
    /// Predictions that found no point.
    pub lost_predictions: usize,
    /// Candidate points dropped as duplicates of an accepted one.
    pub duplicates: usize,
    /// Centroids used by no point.
    pub unused_centroids: usize,
    /// Centroids in all.
    pub centroids: usize,
    /// Sum of per-point mean residuals, pixels.
    pub residual_sum_px: f64,
}

impl UnlabelledReport {
    /// Adds another report's counts.
    pub fn merge(mut self, o: &Self) -> Self {
        self.frames += o.frames;
        self.tracked_points += o.tracked_points;
        self.cold_points += o.cold_points;
        self.lost_predictions += o.lost_predictions;
        self.duplicates += o.duplicates;
        self.unused_centroids += o.unused_centroids;
        self.centroids += o.centroids;
        self.residual_sum_px += o.residual_sum_px;
        self
    }

    /// Points in all.
    pub fn points(&self) -> usize {
        self.tracked_points + self.cold_points
    }

    /// Mean over points of the mean reprojection residual, pixels.
    pub fn mean_residual_px(&self) -> Option<f64> {
        (self.points() > 0).then(|| self.residual_sum_px / self.points() as f64)
    }
}

/// A point carried to the next frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Position, metres.
    pub position_m: DVec3,
    /// Displacement per frame, metres.
    pub velocity_m: DVec3,
}

impl Track {
    /// Constant-velocity prediction for the next frame.
    pub fn predict(&self) -> DVec3 {
        self.position_m + self.velocity_m
    }
}

struct FrameWork<'a> {
    geo: &'a RigGeometry,
    camera_of: &'a [usize],
    cams: Vec<CameraCentroids>,
    config: &'a UnlabelledConfig,
    out: PointFrame,
    tracks: Vec<Track>,
    report: UnlabelledReport,
    obs: Vec<Observation>,
    refs: Vec<(usize, usize)>,
    workspace: Workspace,
    triangulated: Triangulated,
}

impl FrameWork<'_> {
    /// Nearest unused centroid of take camera `tc` near world point `x`.
    fn nearest_in(&self, tc: usize, x: DVec3, radius_px: f64) -> Option<(usize, DVec2)> {
        let rc = *self.camera_of.get(tc)?;
        let p = self.geo.projectors.get(rc)?;
        let px = p.project_visible(x).ok()?;
        let cam = &self.cams[tc];
        cam.grid
            .nearest(&cam.px, px, radius_px, |i| !cam.used[i])
            .map(|(i, _)| (i, cam.px[i]))
    }

    /// Triangulates the collected group (Gauss–Newton from `start` when given, see
    /// [`triangulate_robust_with`]) and, when accepted, records it.
    fn accept(
        &mut self,
        min_views: usize,
        velocity_from: Option<DVec3>,
        start: Option<DVec3>,
    ) -> bool {
        let cfg = TriangulationConfig {
            min_cameras: min_views.max(self.config.triangulation.min_cameras),
            ..self.config.triangulation
        };
        let t = &mut self.triangulated;
        if triangulate_robust_with(
            &self.geo.projectors,
            &self.obs,
            start,
            &cfg,
            &mut self.workspace,
            t,
        )
        .is_err()
        {
            return false;
        }
        if t.inliers.len() < cfg.min_cameras {
            return false;
        }
        let dup2 = self.config.duplicate_distance_m.powi(2);
        if self
            .out
            .positions_m
            .iter()
            .any(|p| (*p - t.point).length_squared() < dup2)
        {
            self.report.duplicates += 1;
            return false;
        }
        for &k in &t.inliers {
            let (tc, i) = self.refs[k];
            self.cams[tc].used[i] = true;
        }
        self.out.push(None, t, &self.refs);
        self.report.residual_sum_px +=
            t.residuals_px.iter().sum::<f64>() / t.residuals_px.len() as f64;
        self.tracks.push(Track {
            position_m: t.point,
            velocity_m: velocity_from.map_or(DVec3::ZERO, |prev| t.point - prev),
        });
        true
    }

    fn track(&mut self, previous: &[Track]) {
        let radius_px = self.config.prediction_gate_used_px();
        for tr in previous {
            let x = tr.predict();
            self.obs.clear();
            self.refs.clear();
            for tc in 0..self.cams.len() {
                if let Some((i, px)) = self.nearest_in(tc, x, radius_px) {
                    self.obs.push(Observation {
                        camera: self.camera_of[tc],
                        px,
                    });
                    self.refs.push((tc, i));
                }
            }
            if self.obs.len() >= 2 && self.accept(2, Some(tr.position_m), Some(x)) {
                self.report.tracked_points += 1;
            } else {
                self.report.lost_predictions += 1;
            }
        }
    }

    fn cold(&mut self) {
        let n = self.cams.len();
        let gate = self.config.triangulation.gate_radius_px();
        let epipolar_gate_px = self.config.epipolar_gate_used_px();
        for a in 0..n {
            for b in a + 1..n {
                let (ra, rb) = (self.camera_of[a], self.camera_of[b]);
                let e = *self.geo.essential(ra, rb);
                let fb = self.geo.projectors[rb].intrinsics.fx;
                for i in 0..self.cams[a].px.len() {
                    if self.cams[a].used[i] {
                        continue;
                    }
                    let Some(xa) = self.cams[a].normalized[i] else {
                        continue;
                    };
                    let l = e * Vector3::new(xa.x, xa.y, 1.0);
                    let norm = (l.x * l.x + l.y * l.y).sqrt();
                    if norm <= 0.0 {
                        continue;
                    }
                    let mut best: Option<(usize, Vec<(usize, usize)>)> = None;
                    for j in 0..self.cams[b].px.len() {
                        if self.cams[b].used[j] {
                            continue;
                        }
                        let Some(xb) = self.cams[b].normalized[j] else {
                            continue;
                        };
                        let d_px = (l.x * xb.x + l.y * xb.y + l.z).abs() / norm * fb;
                        if d_px > epipolar_gate_px {
                            continue;
                        }
                        let pair = [
                            Observation {
                                camera: ra,
                                px: self.cams[a].px[i],
                            },
                            Observation {
                                camera: rb,
                                px: self.cams[b].px[j],
                            },
                        ];
                        let Ok(x) = triangulate_dlt(&self.geo.projectors, &pair) else {
                            continue;
                        };
                        let mut support = vec![(a, i), (b, j)];
                        for c in 0..n {
                            if c == a || c == b {
                                continue;
                            }
                            if let Some((k, _)) = self.nearest_in(c, x, gate * 2.0) {
                                support.push((c, k));
                            }
                        }
                        if support.len() >= self.config.min_cameras_cold
                            && best.as_ref().is_none_or(|(s, _)| support.len() > *s)
                        {
                            best = Some((support.len(), support));
                        }
                    }
                    if let Some((_, support)) = best {
                        self.obs.clear();
                        self.refs.clear();
                        for (c, k) in support {
                            self.obs.push(Observation {
                                camera: self.camera_of[c],
                                px: self.cams[c].px[k],
                            });
                            self.refs.push((c, k));
                        }
                        if self.accept(self.config.min_cameras_cold, None, None) {
                            self.report.cold_points += 1;
                        }
                    }
                }
            }
        }
    }
}

/// Reconstructs one frame from anonymous centroids (labels are ignored). `previous` are the
/// tracks of the frame before, when tracking. Returns the points (provenance: take camera
/// ids and centroid indices), the tracks to carry on, and counts.
pub fn reconstruct_frame(
    geo: &RigGeometry,
    camera_of: &[usize],
    frame: &CentroidFrame,
    previous: Option<&[Track]>,
    config: &UnlabelledConfig,
) -> (PointFrame, Vec<Track>, UnlabelledReport) {
    let cams: Vec<CameraCentroids> = camera_of
        .iter()
        .enumerate()
        .map(|(tc, &rc)| {
            let p = &geo.projectors[rc];
            let px: Vec<DVec2> = frame
                .camera(tc)
                .iter()
                .map(|c| DVec2::new(c.x_px, c.y_px))
                .collect();
            // Unusable centroids (not finite, outside the image) are marked used so that no
            // point takes them; they are counted among the unused centroids.
            let usable: Vec<bool> = frame
                .camera(tc)
                .iter()
                .map(|c| super::labelled::check_centroid(p, c).is_ok())
                .collect();
            let px: Vec<DVec2> = px
                .iter()
                .zip(&usable)
                .map(|(q, ok)| if *ok { *q } else { DVec2::new(-1e9, -1e9) })
                .collect();
            let normalized = px
                .iter()
                .zip(&usable)
                .map(|(q, ok)| if *ok { p.undistort(*q) } else { None })
                .collect();
            let grid = ImageGrid::new(&px, p.image_size_px, 32.0);
            CameraCentroids {
                used: usable.iter().map(|ok| !ok).collect(),
                px,
                normalized,
                grid,
            }
        })
        .collect();
    let mut work = FrameWork {
        geo,
        camera_of,
        cams,
        config,
        out: PointFrame::new(frame.frame),
        tracks: Vec::new(),
        report: UnlabelledReport {
            frames: 1,
            centroids: frame.centroids.len(),
            ..UnlabelledReport::default()
        },
        obs: Vec::new(),
        refs: Vec::new(),
        workspace: Workspace::default(),
        triangulated: Triangulated::default(),
    };
    if let Some(prev) = previous {
        work.track(prev);
    }
    work.cold();
    work.report.unused_centroids = work
        .cams
        .iter()
        .map(|c| c.used.iter().filter(|u| !**u).count())
        .sum();
    (work.out, work.tracks, work.report)
}

/// Reconstructs a run of consecutive frames: cold start on the first, tracking after.
pub fn reconstruct_chunk(
    geo: &RigGeometry,
    camera_of: &[usize],
    frames: &[CentroidFrame],
    config: &UnlabelledConfig,
) -> (Vec<PointFrame>, UnlabelledReport) {
    let mut out = Vec::with_capacity(frames.len());
    let mut report = UnlabelledReport::default();
    let mut tracks: Option<Vec<Track>> = None;
    for f in frames {
        let (points, next, r) = reconstruct_frame(geo, camera_of, f, tracks.as_deref(), config);
        report = report.merge(&r);
        out.push(points);
        tracks = Some(next);
    }
    (out, report)
}
