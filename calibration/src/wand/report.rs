//! The calibration report (`capture-solver/calibration-report/v1`) and the checks that fill
//! its verdicts.

use std::fmt::Write as _;

use glam::{DQuat, DVec2, DVec3};
use serde::Serialize;

use super::{gauge, WandConfig, WandSpec};
use crate::bundle::{self, BundleReport, Termination, WandObservation, WandPose};
use crate::camera::Projector;
use crate::rig::CameraRig;
use crate::triangulate::triangulate;

/// Schema tag of the report.
pub const REPORT_SCHEMA: &str = "capture-solver/calibration-report/v1";

/// A verdict: usable, usable with caveats, or not usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Usable.
    Ok,
    /// Usable, read the reasons.
    Warning,
    /// Not usable.
    Failed,
}

/// Counts of the wand's identification over all camera-frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct IdentificationReport {
    /// Camera-frames in the take.
    pub camera_frames: usize,
    /// Camera-frames with at least as many blobs as the wand has markers.
    pub enough_blobs: usize,
    /// Camera-frames where the wand was identified.
    pub identified: usize,
    /// Camera-frames with two different matching blob sets (dropped).
    pub ambiguous: usize,
    /// Camera-frames with enough collinear blobs whose spacing did not match the spec.
    pub collinear_mismatched: usize,
    /// Median blobs per camera-frame.
    pub median_blobs: usize,
}

/// The solver's outcome.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolverReport {
    /// `converged`, `max_iterations`, `stalled`, `no_observations` or `not_run`.
    pub termination: String,
    /// Iterations.
    pub iterations: usize,
    /// Robust cost at the start, px².
    pub initial_cost: Option<f64>,
    /// Robust cost at the end, px².
    pub final_cost: Option<f64>,
    /// Camera-frame observations used.
    pub observations: usize,
    /// Wand frames estimated.
    pub frames: usize,
}

impl Default for SolverReport {
    fn default() -> Self {
        Self {
            termination: "not_run".into(),
            iterations: 0,
            initial_cost: None,
            final_cost: None,
            observations: 0,
            frames: 0,
        }
    }
}

impl From<&BundleReport> for SolverReport {
    fn from(r: &BundleReport) -> Self {
        let termination = match r.termination {
            Termination::Converged => "converged",
            Termination::MaxIterations => "max_iterations",
            Termination::Stalled => "stalled",
            Termination::NoObservations => "no_observations",
        };
        Self {
            termination: termination.into(),
            iterations: r.iterations,
            initial_cost: Some(r.initial_cost),
            final_cost: Some(r.final_cost),
            observations: r.observations,
            frames: r.frames,
        }
    }
}

/// A camera's pose change between the first and the second half of its wand samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BumpReport {
    /// Rotation between the halves' poses, milliradians.
    pub rotation_mrad: f64,
    /// Distance between the halves' camera centres, millimetres.
    pub center_mm: f64,
    /// Mahalanobis distance² of the change under the halves' covariances (6 dof).
    pub significance: f64,
    /// The first frame of the second half.
    pub split_frame: u32,
    /// Whether the change is judged a bump.
    pub bumped: bool,
}

/// One camera's part of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraReport {
    /// Camera name.
    pub name: String,
    /// `ok`, `warning` or `failed`.
    pub verdict: Verdict,
    /// Why, when not `ok`.
    pub reasons: Vec<String>,
    /// Frames in which the wand was identified in this camera.
    pub wand_samples: usize,
    /// RMS reprojection error per axis, pixels.
    pub image_error_px: Option<f64>,
    /// RMS per axis over the first half of the samples, pixels.
    pub image_error_first_half_px: Option<f64>,
    /// RMS per axis over the second half, pixels.
    pub image_error_second_half_px: Option<f64>,
    /// Fraction of an 8 × 6 grid over the image holding wand samples.
    pub coverage: f64,
    /// Pose change between the halves.
    pub bump: Option<BumpReport>,
    /// Camera-centre error against the true rig after rigid alignment, millimetres.
    pub world_error_mm: Option<f64>,
    /// Rotation error against the true rig after rigid alignment, microradians.
    pub rotation_error_urad: Option<f64>,
}

impl CameraReport {
    /// Marks the camera failed.
    pub fn fail(&mut self, reason: String) {
        self.verdict = Verdict::Failed;
        self.reasons.push(reason);
    }

    /// Adds a warning.
    pub fn warn(&mut self, reason: String) {
        self.verdict = self.verdict.max(Verdict::Warning);
        self.reasons.push(reason);
    }
}

/// Errors against a true rig.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TruthComparison {
    /// How the calibrated rig was aligned before the primary errors: `rigid` — rotation =
    /// the normalized mean of the per-camera rotation differences, translation = the mean
    /// centre difference after that rotation (no scale: the wand fixed it).
    pub alignment: &'static str,
    /// RMS over cameras of the rotation error after rigid alignment, microradians.
    pub rotation_error_urad: f64,
    /// RMS over cameras of the centre error after rigid alignment, millimetres.
    pub center_error_mm: f64,
    /// RMS rotation error as calibrated (in the gauge's world), microradians.
    pub as_calibrated_rotation_error_urad: f64,
    /// RMS centre error as calibrated, millimetres.
    pub as_calibrated_center_error_mm: f64,
    /// Scale of the best similarity between the rigs minus one (from camera centres).
    pub scale_error: f64,
    /// Cameras compared (calibrated ones present in both rigs).
    pub cameras: usize,
}

/// The calibration report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationReport {
    /// Always `capture-solver/calibration-report/v1`.
    pub schema: &'static str,
    /// Overall verdict.
    pub verdict: Verdict,
    /// Why, when not `ok` (camera-level reasons are summarised here too).
    pub reasons: Vec<String>,
    /// Frames in the wand take.
    pub frames: usize,
    /// `lframe`, `floor`, `floor_single_placement`, `approximate` or `none`.
    pub gauge: String,
    /// RMS distance of the L-frame's triangulated markers from its spec after the fit,
    /// millimetres.
    pub lframe_fit_mm: Option<f64>,
    /// RMS reprojection error per axis over all cameras, pixels.
    pub reprojection_rms_px: Option<f64>,
    /// Mean free-triangulated distance between the wand's end markers minus the spec's,
    /// millimetres.
    pub wand_length_error_mm: Option<f64>,
    /// RMS over frames of that length error, millimetres.
    pub wand_length_rms_mm: Option<f64>,
    /// Angle that contains the wand's directions (from the spread of `u uᵀ`), degrees.
    pub orientation_spread_deg: Option<f64>,
    /// Identification counts.
    pub identification: IdentificationReport,
    /// Bundle adjustment.
    pub solver: SolverReport,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Per camera, in rig order.
    pub cameras: Vec<CameraReport>,
    /// Errors against a true rig, when one is given.
    pub truth: Option<TruthComparison>,
}

impl CalibrationReport {
    pub(crate) fn new(rig: &CameraRig, frames: usize) -> Self {
        Self {
            schema: REPORT_SCHEMA,
            verdict: Verdict::Ok,
            reasons: Vec::new(),
            frames,
            gauge: "none".into(),
            lframe_fit_mm: None,
            reprojection_rms_px: None,
            wand_length_error_mm: None,
            wand_length_rms_mm: None,
            orientation_spread_deg: None,
            identification: IdentificationReport::default(),
            solver: SolverReport::default(),
            seconds: 0.0,
            cameras: rig
                .cameras
                .iter()
                .map(|c| CameraReport {
                    name: c.name.clone(),
                    verdict: Verdict::Ok,
                    reasons: Vec::new(),
                    wand_samples: 0,
                    image_error_px: None,
                    image_error_first_half_px: None,
                    image_error_second_half_px: None,
                    coverage: 0.0,
                    bump: None,
                    world_error_mm: None,
                    rotation_error_urad: None,
                })
                .collect(),
            truth: None,
        }
    }

    /// Marks the calibration failed.
    pub fn fail(&mut self, reason: String) {
        self.verdict = Verdict::Failed;
        self.reasons.push(reason);
    }

    /// Adds a warning.
    pub fn warn(&mut self, reason: String) {
        self.verdict = self.verdict.max(Verdict::Warning);
        self.reasons.push(reason);
    }

    pub(crate) fn finish(&mut self, seconds: f64) {
        self.seconds = seconds;
        let failed: Vec<String> = self
            .cameras
            .iter()
            .filter(|c| c.verdict == Verdict::Failed)
            .map(|c| c.name.clone())
            .collect();
        let warned: Vec<String> = self
            .cameras
            .iter()
            .filter(|c| c.verdict == Verdict::Warning)
            .map(|c| c.name.clone())
            .collect();
        if !failed.is_empty() {
            self.fail(format!("camera(s) failed: {}", failed.join(", ")));
        }
        if !warned.is_empty() {
            self.warn(format!("camera(s) with warnings: {}", warned.join(", ")));
        }
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}

pub(crate) fn check_identification(
    report: &mut CalibrationReport,
    spec: &WandSpec,
    id: &IdentificationReport,
) {
    let k = spec.markers_m.len();
    if id.identified * 10 < id.enough_blobs || id.identified < 20 {
        let mut why = format!(
            "the wand spec does not match the blobs: the {k}-marker wand was identified in \
             {} of {} camera-frames with ≥ {k} blobs",
            id.identified, id.enough_blobs
        );
        if id.enough_blobs * 2 < id.camera_frames {
            let _ = write!(
                why,
                "; most camera-frames have fewer than {k} blobs (median {}): does the wand have \
                 {k} markers?",
                id.median_blobs
            );
        } else if id.collinear_mismatched * 2 > id.enough_blobs.saturating_sub(id.identified) {
            let _ = write!(
                why,
                "; {} camera-frames hold {k} collinear blobs whose spacing does not match \
                 markers_m",
                id.collinear_mismatched
            );
        }
        report.fail(why);
    }
    for cam in &mut report.cameras {
        if cam.wand_samples == 0 {
            cam.fail("no wand samples: the wand was never identified in this camera".into());
        }
    }
}

/// Orientation spread and motion of the wave, from the solved wand poses.
pub(crate) fn check_wave_geometry(report: &mut CalibrationReport, wand: &[Option<WandPose>]) {
    let poses: Vec<&WandPose> = wand.iter().flatten().collect();
    if poses.len() < 2 {
        return;
    }
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for p in &poses {
        let u = crate::convert::vector3(p.direction);
        m += u * u.transpose();
    }
    m /= poses.len() as f64;
    let eig = m.symmetric_eigenvalues();
    let largest = eig.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let spread = (1.0 - largest).max(0.0).sqrt().asin().to_degrees();
    report.orientation_spread_deg = Some(spread);
    if spread < 5.0 {
        report.fail(format!(
            "degenerate wave: the wand was never rotated (its directions stay within {spread:.1}° \
             of one axis): its length constrains the scale along that direction only, and \
             refined intrinsics would be unconstrained; wave it through all orientations"
        ));
    }
    let mean = poses.iter().map(|p| p.center_m).sum::<DVec3>() / poses.len() as f64;
    let travel = (poses
        .iter()
        .map(|p| (p.center_m - mean).length_squared())
        .sum::<f64>()
        / poses.len() as f64)
        .sqrt();
    if travel < 0.1 {
        report.fail(format!(
            "degenerate wave: the wand hardly moved ({:.0} mm RMS about its mean)",
            travel * 1e3
        ));
    }
}

fn rms(sum2: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| (sum2 / n as f64).sqrt())
}

/// The pose change of one camera between the first and second half of its observations
/// (each half resected with the wand poses fixed), and the second half's pose.
pub(crate) fn bump_check(
    camera: &Projector,
    spec: &WandSpec,
    cam_obs: &[WandObservation],
    points_px: &[DVec2],
    wand: &[Option<WandPose>],
    config: &WandConfig,
) -> Option<(BumpReport, Projector)> {
    if cam_obs.len() < 2 * config.min_samples {
        return None;
    }
    let (first, second) = cam_obs.split_at(cam_obs.len() / 2);
    let (pa, ia, _) = bundle::resect(camera, &spec.markers_m, first, points_px, wand)?;
    let (pb, ib, _) = bundle::resect(camera, &spec.markers_m, second, points_px, wand)?;
    let ra = DQuat::from_mat3(&pa.rotation);
    let rb = DQuat::from_mat3(&pb.rotation);
    let mut d = (rb * ra.conjugate()).normalize();
    if d.w < 0.0 {
        d = -d;
    }
    let omega = d.to_scaled_axis();
    let r = glam::DMat3::from_quat(DQuat::from_scaled_axis(omega));
    let dt = pb.translation - r * pa.translation;
    let delta = nalgebra::Vector6::new(omega.x, omega.y, omega.z, dt.x, dt.y, dt.z);
    let cov = ia.try_inverse().zip(ib.try_inverse()).map(|(x, y)| x + y);
    let significance = cov
        .and_then(nalgebra::Matrix::try_inverse)
        .map_or(f64::INFINITY, |info| {
            (delta.transpose() * info * delta)[(0, 0)]
        });
    let rotation_mrad = omega.length() * 1e3;
    let center_mm = (pb.center_in_world() - pa.center_in_world()).length() * 1e3;
    let bumped = significance > 100.0 && (rotation_mrad > 0.1 || center_mm > 0.5);
    Some((
        BumpReport {
            rotation_mrad,
            center_mm,
            significance,
            split_frame: second.first().map_or(0, |o| o.frame),
            bumped,
        },
        pb,
    ))
}

/// Per-camera residuals, coverage and sample-count verdicts.
pub(crate) fn camera_statistics(
    report: &mut CalibrationReport,
    cameras: &[Projector],
    active: &[bool],
    spec: &WandSpec,
    obs: &[WandObservation],
    points_px: &[DVec2],
    wand: &[Option<WandPose>],
    config: &WandConfig,
) {
    let d = bundle::centred_markers(&spec.markers_m);
    let sigma = config.expected_sigma_px.max(1e-6);
    let (mut all2, mut alln) = (0.0, 0usize);
    for (c, camera) in cameras.iter().enumerate() {
        if !active.get(c).copied().unwrap_or(false) {
            continue;
        }
        let cam_obs: Vec<WandObservation> = obs
            .iter()
            .copied()
            .filter(|o| {
                o.camera as usize == c && wand.get(o.frame as usize).copied().flatten().is_some()
            })
            .collect();
        let Some(rep) = report.cameras.get_mut(c) else {
            continue;
        };
        let split = cam_obs.len() / 2;
        let (mut s2, mut n) = ([0.0; 2], [0usize; 2]);
        let [w, h] = camera.image_size_px;
        let mut grid = [false; 48];
        let mut behind = 0usize;
        for (i, o) in cam_obs.iter().enumerate() {
            let Some(pose) = wand.get(o.frame as usize).copied().flatten() else {
                continue;
            };
            let half = usize::from(i >= split);
            if let Some(res) = bundle::observation_residuals(camera, &d, o, points_px, &pose) {
                for r in res {
                    s2[half] += r.length_squared();
                    n[half] += 2;
                }
            } else {
                behind += 1;
            }
            for k in 0..d.len() {
                if let Some(p) = points_px.get(o.start as usize + k) {
                    let gx = ((p.x / w) * 8.0).clamp(0.0, 7.0) as usize;
                    let gy = ((p.y / h) * 6.0).clamp(0.0, 5.0) as usize;
                    grid[gy * 8 + gx] = true;
                }
            }
        }
        all2 += s2[0] + s2[1];
        alln += n[0] + n[1];
        rep.image_error_px = rms(s2[0] + s2[1], n[0] + n[1]);
        rep.image_error_first_half_px = rms(s2[0], n[0]);
        rep.image_error_second_half_px = rms(s2[1], n[1]);
        rep.coverage = grid.iter().filter(|g| **g).count() as f64 / 48.0;
        let samples = cam_obs.len();
        if samples < config.min_samples {
            rep.fail(format!(
                "too few samples: the wand was used in {samples} frames (need ≥ {})",
                config.min_samples
            ));
        } else if samples < config.warn_samples {
            rep.warn(format!(
                "few samples: the wand was used in {samples} frames (≥ {} advised)",
                config.warn_samples
            ));
        }
        if behind > 0 {
            rep.fail(format!(
                "implausible geometry: the wand lies behind the camera in {behind} of its samples"
            ));
        }
        if rep.coverage < config.min_coverage {
            rep.warn(format!(
                "poor coverage of the image: samples in {:.0} % of an 8 × 6 grid",
                rep.coverage * 100.0
            ));
        }
        if let Some(e) = rep.image_error_px {
            if e > 5.0 * sigma {
                rep.fail(format!(
                    "residual too high: {e:.3} px RMS (expected ≈ {sigma} px)"
                ));
            } else if e > 2.0 * sigma {
                rep.warn(format!(
                    "residual high: {e:.3} px RMS (expected ≈ {sigma} px)"
                ));
            }
        }
    }
    report.reprojection_rms_px = rms(all2, alln);
}

/// Geometry checks on the final rig: camera separation, cheirality, scale from free
/// triangulation of the wand's ends.
pub(crate) fn check_rig_geometry(
    report: &mut CalibrationReport,
    rig: &CameraRig,
    active: &[bool],
    spec: &WandSpec,
    obs: &[WandObservation],
    points_px: &[DVec2],
) {
    let k = spec.markers_m.len();
    let proj: Vec<Projector> = rig.cameras.iter().map(crate::Camera::projector).collect();
    let idx: Vec<usize> = (0..rig.cameras.len()).filter(|c| active[*c]).collect();
    for (i, &a) in idx.iter().enumerate() {
        for &b in &idx[i + 1..] {
            let gap = (proj[a].center_in_world() - proj[b].center_in_world()).length();
            if gap < 0.1 {
                let why = format!(
                    "implausible geometry: {} and {} are {:.0} mm apart",
                    rig.cameras[a].name,
                    rig.cameras[b].name,
                    gap * 1e3
                );
                if let Some(r) = report.cameras.get_mut(b) {
                    r.fail(why);
                }
            }
        }
    }
    let mut lengths = Vec::new();
    for range in gauge::multi_view_frames(obs) {
        let views_of = |m: usize| -> Vec<(Projector, DVec2)> {
            obs[range.clone()]
                .iter()
                .filter_map(|o| {
                    Some((
                        *proj.get(o.camera as usize)?,
                        *points_px.get(o.start as usize + m)?,
                    ))
                })
                .collect()
        };
        if let (Some(a), Some(b)) = (triangulate(&views_of(0)), triangulate(&views_of(k - 1))) {
            lengths.push((b - a).length());
        }
    }
    if !lengths.is_empty() {
        let l = spec.length_m();
        let n = lengths.len() as f64;
        let mean = lengths.iter().sum::<f64>() / n - l;
        let rmsv = (lengths.iter().map(|x| (x - l).powi(2)).sum::<f64>() / n).sqrt();
        report.wand_length_error_mm = Some(mean * 1e3);
        report.wand_length_rms_mm = Some(rmsv * 1e3);
        if mean.abs() > 0.01 * l {
            report.fail(format!(
                "scale off: the wand triangulates {:.1} mm long on average, its spec says {:.1} mm",
                (mean + l) * 1e3,
                l * 1e3
            ));
        }
    }
}

/// Compares a calibrated rig with the true one (cameras matched by name; failed cameras
/// left out) and fills `report.truth` and the per-camera errors.
pub fn compare_with_truth(report: &mut CalibrationReport, rig: &CameraRig, truth: &CameraRig) {
    let pairs: Vec<(usize, usize)> = rig
        .cameras
        .iter()
        .enumerate()
        .filter(|(i, _)| {
            report
                .cameras
                .get(*i)
                .is_some_and(|c| c.verdict != Verdict::Failed)
        })
        .filter_map(|(i, c)| truth.camera_index(&c.name).map(|j| (i, j)))
        .collect();
    if pairs.is_empty() {
        return;
    }
    let q = |c: &crate::Camera| c.world_from_camera.rotation_xyzw;
    let centre = |c: &crate::Camera| c.world_from_camera.translation_m;
    // Rotation: normalized mean of truth · est⁻¹ (hemisphere-aligned).
    let mut sum = glam::DVec4::ZERO;
    let mut first: Option<DQuat> = None;
    for (i, j) in &pairs {
        let d = q(&truth.cameras[*j]) * q(&rig.cameras[*i]).conjugate();
        let d = match first {
            Some(f) if f.dot(d) < 0.0 => -d,
            None => {
                first = Some(d);
                d
            }
            _ => d,
        };
        sum += glam::DVec4::from(d);
    }
    let align = DQuat::from_vec4(sum).normalize();
    let n = pairs.len() as f64;
    let shift = pairs
        .iter()
        .map(|(i, j)| centre(&truth.cameras[*j]) - align * centre(&rig.cameras[*i]))
        .sum::<DVec3>()
        / n;
    let (mut r2, mut c2, mut r2a, mut c2a) = (0.0, 0.0, 0.0, 0.0);
    for (i, j) in &pairs {
        let (est, tru) = (&rig.cameras[*i], &truth.cameras[*j]);
        let rot_err = |a: DQuat| (q(tru) * (a * q(est)).conjugate()).normalize();
        let angle = |e: DQuat| 2.0 * e.xyz().length().atan2(e.w.abs());
        let ra = angle(rot_err(align));
        let ca = (align * centre(est) + shift - centre(tru)).length();
        r2 += ra * ra;
        c2 += ca * ca;
        let rr = angle(rot_err(DQuat::IDENTITY));
        let cc = (centre(est) - centre(tru)).length();
        r2a += rr * rr;
        c2a += cc * cc;
        if let Some(r) = report.cameras.get_mut(*i) {
            r.rotation_error_urad = Some(ra * 1e6);
            r.world_error_mm = Some(ca * 1e3);
        }
    }
    // Scale from the spread of camera centres about their means.
    let me = pairs
        .iter()
        .map(|(i, _)| centre(&rig.cameras[*i]))
        .sum::<DVec3>()
        / n;
    let mt = pairs
        .iter()
        .map(|(_, j)| centre(&truth.cameras[*j]))
        .sum::<DVec3>()
        / n;
    let se: f64 = pairs
        .iter()
        .map(|(i, _)| (centre(&rig.cameras[*i]) - me).length())
        .sum();
    let st: f64 = pairs
        .iter()
        .map(|(_, j)| (centre(&truth.cameras[*j]) - mt).length())
        .sum();
    report.truth = Some(TruthComparison {
        alignment: "rigid",
        rotation_error_urad: (r2 / n).sqrt() * 1e6,
        center_error_mm: (c2 / n).sqrt() * 1e3,
        as_calibrated_rotation_error_urad: (r2a / n).sqrt() * 1e6,
        as_calibrated_center_error_mm: (c2a / n).sqrt() * 1e3,
        scale_error: if se > 0.0 { st / se - 1.0 } else { 0.0 },
        cameras: pairs.len(),
    });
}
