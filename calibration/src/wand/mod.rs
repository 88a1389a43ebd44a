//! Camera rig calibration from a wand wave, with an L-frame (or a floor plane) for the axes.
//!
//! Entry point: [`calibrate`] (rig + report), then optionally [`compare_with_truth`].
//!
//! ## Pipeline
//! 1. **Identification** ([`identify`]): in each camera-frame the wand's markers are found among
//!    all blobs by collinearity (in undistorted normalized coordinates) and their spacing
//!    (affine ratios along the line, and cross-ratios — projective invariants — when the wand
//!    has ≥ 4 markers). Sets that are ambiguous are dropped, other blobs are rejected.
//! 2. **Initial extrinsics** ([`init`]): for every camera pair with shared wand frames an
//!    essential matrix by RANSAC over the 8-point algorithm, the scale from the wand's
//!    length, chained over the maximum spanning tree of the camera graph (edge weight = RANSAC
//!    inliers), so cameras that never see the wand together are reached through others.
//! 3. **Bundle adjustment** ([`crate::bundle`]): all camera poses (optionally focal length,
//!    principal point, distortion) and the wand's pose in every frame (centre + direction:
//!    a collinear rigid body has 5 degrees of freedom; its known marker positions fix the
//!    scale exactly), Levenberg–Marquardt with a Schur complement on the camera block and
//!    a Huber loss.
//! 4. **Gauge** ([`gauge`]): an L-frame take sets origin and axes (Z up); without one a
//!    floor take (the wand lying on the floor) sets the floor plane; without either the
//!    axes are approximate (Z from the cameras' image-up directions).
//! 5. **Verdicts**: per camera and overall, with reasons (see [`CameraReport`]).
//!
//! ## Files (read and written by `capture-solver calibrate`)
//! - **Wand spec** `wand.json` (schema `capture-solver/wand/v1`):
//!   ```json
//!   { "schema": "capture-solver/wand/v1",
//!     "markers_m": [0.0, 0.15, 0.5],
//!     "lframe_markers_m": [[0,0,0.007],[0.2,0,0.007],[0.6,0,0.007],[0,0.4,0.007]],
//!     "floor_height_m": 0.007 }
//!   ```
//!   `markers_m`: positions of the wand's markers along its axis, metres, in order, ≥ 3,
//!   strictly increasing. `lframe_markers_m` (optional): the L-frame's 4 marker centres in
//!   world coordinates (the L-frame defines the world): three of them collinear (the long
//!   arm), one off that line. `floor_height_m` (optional, default 0): height of the wand's
//!   marker centres above the floor when it lies on the floor.
//! - **Takes**: the wand wave, the L-frame take and the floor take are centroid takes
//!   (`.cst`, see `capture-solver`'s `io::centroids`); labels are ignored (the wand is
//!   identified from the blobs alone). The L-frame and floor takes hold a static object.
//! - **Intrinsics**: a `rig.json` whose cameras give names (matching the takes' camera
//!   names), image sizes, intrinsics and distortion; its poses are ignored.
//! - **Output** `rig.json` (the calibrated rig) and the report (schema
//!   `capture-solver/calibration-report/v1`, [`CalibrationReport`] serialised):
//!   `verdict` (`ok` | `warning` | `failed`), `reasons`, `gauge`, `reprojection_rms_px`,
//!   `wand_length_error_mm`, `solver` {termination, iterations, initial_cost, final_cost},
//!   `identification`, `truth` (null unless a true rig is given), and `cameras`: per camera
//!   `name`, `verdict`, `reasons`, `wand_samples`, `image_error_px`, `world_error_mm`,
//!   `rotation_error_urad`, `coverage`, `bump`.
//!
//! ## Conventions
//! Metres and radians inside; pixels for image quantities; millimetres and microradians only
//! in the report's named fields. Image errors are RMS per axis (comparable to a per-axis
//! centroid σ). Deterministic: the same input gives bitwise the same rig with any thread
//! count (RANSAC draws from a fixed-seed generator; parallel sums are reduced in a fixed
//! order).

pub mod gauge;
pub mod identify;
pub mod init;
mod report;

use glam::{DQuat, DVec2};
use serde::{Deserialize, Serialize};

use crate::bundle::{self, BundleConfig, WandObservation};
use crate::camera::{Camera, Projector, RigidTransform};
use crate::rig::CameraRig;

pub use report::{
    compare_with_truth, BumpReport, CalibrationReport, CameraReport, IdentificationReport,
    SolverReport, TruthComparison, Verdict,
};

/// The schema tag of `wand.json`.
pub const WAND_SCHEMA: &str = "capture-solver/wand/v1";

/// Errors of wand calibration: only inputs that cannot be calibrated at all (a bad spec,
/// takes that do not match the rig). Everything else is a verdict in the report.
#[derive(Debug, thiserror::Error)]
pub enum WandError {
    /// The wand spec is invalid.
    #[error("wand spec field {field}: {what}")]
    Spec {
        /// The field, as named in wand.json.
        field: &'static str,
        /// What is wrong.
        what: String,
    },
    /// A take's frames do not have one slot per rig camera.
    #[error("{take} frame {frame}: {got} camera slots, the rig has {expected} cameras")]
    Cameras {
        /// Which take.
        take: &'static str,
        /// Frame index.
        frame: usize,
        /// Camera slots in the frame.
        got: usize,
        /// Cameras in the rig.
        expected: usize,
    },
    /// The wand spec file is not valid JSON.
    #[error("line {line}, column {column}: {what}")]
    Parse {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The parser's message.
        what: String,
    },
}

/// The wand (and L-frame) spec, `wand.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WandSpec {
    /// Must be [`WAND_SCHEMA`].
    pub schema: String,
    /// Marker positions along the wand's axis, metres, strictly increasing, ≥ 3.
    pub markers_m: Vec<f64>,
    /// The L-frame's four marker centres in world coordinates, metres.
    #[serde(default)]
    pub lframe_markers_m: Option<Vec<[f64; 3]>>,
    /// Height of the wand's marker centres above the floor when it lies on it, metres.
    #[serde(default)]
    pub floor_height_m: f64,
    /// The file the spec was read from, named in the reasons that blame it (not a field of
    /// the file; `None`: "the wand spec").
    #[serde(skip)]
    pub source: Option<String>,
}

impl WandSpec {
    /// A spec of a wand with markers at `markers_m`, no L-frame.
    pub fn new(markers_m: Vec<f64>) -> Self {
        Self {
            schema: WAND_SCHEMA.to_owned(),
            markers_m,
            lframe_markers_m: None,
            floor_height_m: 0.0,
            source: None,
        }
    }

    /// How reasons name the spec: its file when known, else "the wand spec".
    pub fn name(&self) -> String {
        self.source.as_ref().map_or_else(
            || "the wand spec".to_owned(),
            |s| format!("the wand spec {s}"),
        )
    }

    /// Distance between the first and the last marker, metres.
    pub fn length_m(&self) -> f64 {
        match (self.markers_m.first(), self.markers_m.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// Checks the spec, naming the field at fault.
    pub fn validate(&self) -> Result<(), WandError> {
        let bad = |field, what: String| Err(WandError::Spec { field, what });
        if self.schema != WAND_SCHEMA {
            return bad(
                "schema",
                format!("is {:?}, expected {WAND_SCHEMA:?}", self.schema),
            );
        }
        if self.markers_m.len() < 3 || self.markers_m.len() > 8 {
            return bad(
                "markers_m",
                format!("needs 3 to 8 markers, has {}", self.markers_m.len()),
            );
        }
        if self.markers_m.iter().any(|m| !m.is_finite()) {
            return bad("markers_m", "must be finite numbers".into());
        }
        let min_gap = self
            .markers_m
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(f64::INFINITY, f64::min);
        if min_gap < 0.01 {
            return bad(
                "markers_m",
                format!("must increase by ≥ 10 mm from marker to marker, smallest gap {min_gap} m"),
            );
        }
        // The ends are told apart by the spacing's asymmetry only; a reversed wand must miss
        // the spacing by more than twice the identification's ratio tolerance.
        let r = identify::spec_ratios(&self.markers_m);
        let asymmetry = r
            .iter()
            .zip(r.iter().rev())
            .map(|(a, b)| (a - (1.0 - b)).abs())
            .fold(0.0, f64::max);
        if asymmetry < 0.15 {
            return bad(
                "markers_m",
                format!(
                    "the spacing must be asymmetric so the wand's ends can be told apart: \
                     reversed, the spacing ratios move by at most {asymmetry:.3} (need ≥ 0.15)"
                ),
            );
        }
        if !self.floor_height_m.is_finite() {
            return bad("floor_height_m", "must be finite".into());
        }
        if let Some(l) = &self.lframe_markers_m {
            if let Err(what) = gauge::LFrame::from_spec(l) {
                return bad("lframe_markers_m", what);
            }
        }
        Ok(())
    }

    /// Parses and validates `wand.json` text.
    pub fn from_json(text: &str) -> Result<Self, WandError> {
        let spec: Self = serde_json::from_str(text).map_err(|e| WandError::Parse {
            line: e.line(),
            column: e.column(),
            what: e.to_string(),
        })?;
        spec.validate()?;
        Ok(spec)
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}

/// The blobs every camera reported in one frame (structure-of-arrays with offsets: camera
/// `c`'s blobs are `blobs_px[camera_start[c]..camera_start[c + 1]]`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BlobFrame {
    /// Offsets, one per camera plus one.
    pub camera_start: Vec<u32>,
    /// Blob centroids, pixels.
    pub blobs_px: Vec<DVec2>,
}

impl BlobFrame {
    /// A frame from per-camera lists.
    pub fn from_cameras(per_camera: &[Vec<DVec2>]) -> Self {
        let mut camera_start = vec![0];
        let mut blobs_px = Vec::new();
        for list in per_camera {
            blobs_px.extend_from_slice(list);
            camera_start.push(blobs_px.len() as u32);
        }
        Self {
            camera_start,
            blobs_px,
        }
    }

    /// Number of camera slots.
    pub fn camera_count(&self) -> usize {
        self.camera_start.len().saturating_sub(1)
    }

    /// Blobs of one camera (empty for an unknown camera).
    pub fn camera(&self, camera: usize) -> &[DVec2] {
        let (Some(&a), Some(&b)) = (
            self.camera_start.get(camera),
            self.camera_start.get(camera + 1),
        ) else {
            return &[];
        };
        self.blobs_px.get(a as usize..b as usize).unwrap_or(&[])
    }
}

/// Settings of [`calibrate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WandConfig {
    /// Expected centroid noise per axis, pixels (sets the robust loss and the residual
    /// verdicts).
    pub expected_sigma_px: f64,
    /// Refine focal lengths and principal points.
    pub refine_intrinsics: bool,
    /// Refine distortion (k1, k2, p1, p2; k3 stays as given).
    pub refine_distortion: bool,
    /// Identification: largest distance of a marker from the wand's line, pixels.
    pub line_tolerance_px: f64,
    /// Identification: largest deviation of an affine spacing ratio (perspective changes it).
    pub ratio_tolerance: f64,
    /// Identification: largest relative deviation of a cross-ratio (≥ 4 markers).
    pub cross_ratio_tolerance: f64,
    /// Most Levenberg–Marquardt iterations.
    pub max_iterations: usize,
    /// A camera with fewer wand frames fails.
    pub min_samples: usize,
    /// A camera with fewer wand frames gets a warning.
    pub warn_samples: usize,
    /// A camera whose samples cover less of an 8 × 6 grid over the image gets a warning.
    pub min_coverage: f64,
    /// Seed of RANSAC.
    pub seed: u64,
}

impl Default for WandConfig {
    fn default() -> Self {
        Self {
            expected_sigma_px: 0.2,
            refine_intrinsics: false,
            refine_distortion: false,
            line_tolerance_px: 2.0,
            ratio_tolerance: 0.06,
            cross_ratio_tolerance: 0.02,
            max_iterations: 60,
            min_samples: 15,
            warn_samples: 50,
            min_coverage: 0.25,
            seed: 1,
        }
    }
}

/// A calibrated rig and its report.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The rig: every camera of the input, calibrated ones with their estimated pose (and
    /// intrinsics when refined); a camera that could not be calibrated keeps its input pose
    /// and has verdict `failed`.
    pub rig: CameraRig,
    /// What was measured and the verdicts.
    pub report: CalibrationReport,
}

/// Calibrates a rig from a wand wave.
///
/// Objective (bundle adjustment): `min Σ_obs ρ_Huber(‖π_c(x_f + d_k u_f) − z_{f,c,k}‖)` over
/// camera poses (camera 0 of the spanning tree's root fixed), optional intrinsics, and per
/// frame the wand's centre `x_f` and unit direction `u_f`; `d_k` are the spec's marker
/// positions (centred), which fix the scale. Then the gauge (L-frame / floor).
///
/// Returns `Err` only for a spec or takes that cannot be used at all (see [`WandError`]).
/// Failures of the estimate (no wand found, cameras not connected, non-convergence,
/// degenerate waves, bumped cameras) are verdicts in the report; the rig then holds the
/// input pose for every camera that could not be calibrated.
pub fn calibrate(
    initial: &CameraRig,
    spec: &WandSpec,
    wave: &[BlobFrame],
    lframe: Option<&[BlobFrame]>,
    floor: Option<&[BlobFrame]>,
    config: &WandConfig,
) -> Result<Calibration, WandError> {
    let start = std::time::Instant::now();
    spec.validate()?;
    let n_cam = initial.cameras.len();
    for (take, frames) in [("wand", Some(wave)), ("lframe", lframe), ("floor", floor)] {
        for (frame, f) in frames.unwrap_or(&[]).iter().enumerate() {
            if f.camera_count() != n_cam {
                return Err(WandError::Cameras {
                    take,
                    frame,
                    got: f.camera_count(),
                    expected: n_cam,
                });
            }
        }
    }
    let mut report = CalibrationReport::new(initial, wave.len());
    let mut rig = initial.clone();

    // 1. Identification.
    let projectors: Vec<Projector> = initial.cameras.iter().map(Camera::projector).collect();
    let ident = identify::identify_take(&projectors, spec, wave, config);
    report.identification = ident.report.clone();
    let obs = ident.observations;
    for (c, cam) in report.cameras.iter_mut().enumerate() {
        cam.wand_samples = obs.iter().filter(|o| o.camera as usize == c).count();
    }
    report::check_identification(&mut report, spec, &ident.report);

    // 2. Initial extrinsics.
    let init = init::initial_poses(&projectors, spec, &obs, &ident.points_px, config);
    for (c, reason) in &init.unreached {
        if let Some(cam) = report.cameras.get_mut(*c) {
            cam.fail(reason.clone());
        }
    }
    let Some(root) = init.root else {
        report.fail("no pair of cameras shares enough wand frames for a relative pose".into());
        report.finish(start.elapsed().as_secs_f64());
        return Ok(Calibration { rig, report });
    };

    // 3. Bundle adjustment over the cameras that were reached.
    let mut cameras: Vec<Projector> = projectors.clone();
    let mut active = vec![false; n_cam];
    for (c, pose) in init.camera_from_world.iter().enumerate() {
        if let Some((r, t)) = pose {
            cameras[c].rotation = *r;
            cameras[c].translation = *t;
            active[c] = true;
        }
    }
    let used: Vec<WandObservation> = obs
        .iter()
        .copied()
        .filter(|o| active.get(o.camera as usize).copied().unwrap_or(false))
        .collect();
    // Solve; a camera that moved mid-take is taken out and the rest solved again (up to
    // three such cameras), so its two poses are not averaged into everyone's estimate.
    let mut bumped: Vec<usize> = Vec::new();
    let mut wand;
    loop {
        let ba_active: Vec<bool> = (0..n_cam)
            .map(|c| active[c] && !bumped.contains(&c))
            .collect();
        let fixed = if ba_active[root] {
            Some(root)
        } else {
            ba_active.iter().position(|a| *a)
        };
        let bconfig = BundleConfig {
            huber_px: 3.0 * config.expected_sigma_px.max(1e-3),
            refine_intrinsics: config.refine_intrinsics,
            refine_distortion: config.refine_distortion,
            max_iterations: config.max_iterations,
            fixed_camera: fixed,
        };
        let ba_obs: Vec<WandObservation> = used
            .iter()
            .copied()
            .filter(|o| ba_active[o.camera as usize])
            .collect();
        wand = bundle::initial_wand_poses(&cameras, &spec.markers_m, &ba_obs, &ident.points_px);
        let solved = bundle::solve(
            &mut cameras,
            &ba_active,
            &spec.markers_m,
            &ba_obs,
            &ident.points_px,
            &mut wand,
            &bconfig,
        );
        report.solver = SolverReport::from(&solved);
        let mut worst: Option<(usize, f64)> = None;
        for c in (0..n_cam).filter(|c| ba_active[*c]) {
            let cam_obs: Vec<WandObservation> = ba_obs
                .iter()
                .copied()
                .filter(|o| o.camera as usize == c)
                .collect();
            let check =
                report::bump_check(&cameras[c], spec, &cam_obs, &ident.points_px, &wand, config);
            if let Some(rep) = report.cameras.get_mut(c) {
                rep.bump = check.as_ref().map(|(b, _)| b.clone());
            }
            if let Some((b, _)) = check.filter(|(b, _)| b.bumped) {
                if worst.is_none_or(|(_, s)| b.significance > s) {
                    worst = Some((c, b.significance));
                }
            }
        }
        match worst {
            Some((c, _)) if bumped.len() < 3 => bumped.push(c),
            _ => break,
        }
    }
    // A moved camera keeps its pose of the take's second half (its pose at the end).
    for &c in &bumped {
        let cam_obs: Vec<WandObservation> = used
            .iter()
            .copied()
            .filter(|o| o.camera as usize == c)
            .collect();
        if let Some((b, pose)) =
            report::bump_check(&cameras[c], spec, &cam_obs, &ident.points_px, &wand, config)
        {
            cameras[c] = pose;
            if let Some(rep) = report.cameras.get_mut(c) {
                rep.fail(format!(
                    "camera moved during the take: between its first and second half (split \
                     at frame {}) it rotated {:.2} mrad and its centre moved {:.2} mm; rig.json \
                     holds the second half's pose",
                    b.split_frame, b.rotation_mrad, b.center_mm
                ));
                rep.bump = Some(b);
            }
        }
    }
    report::check_wave_geometry(&mut report, &wand);

    // Residuals, coverage: per camera.
    report::camera_statistics(
        &mut report,
        &cameras,
        &active,
        spec,
        &used,
        &ident.points_px,
        &wand,
        config,
    );

    // 4. Gauge.
    let ba_cameras: Vec<(usize, Projector)> = (0..n_cam)
        .filter(|c| active[*c])
        .map(|c| (c, cameras[c]))
        .collect();
    let g = gauge::world_from_ba(&ba_cameras, spec, lframe, floor, &wand, config);
    report.gauge.clone_from(&g.kind);
    report.lframe_fit_mm = g.fit_rms_m.map(|m| m * 1e3);
    for r in g.warnings {
        report.warn(r);
    }
    for r in g.failures {
        report.fail(r);
    }
    let world_from_ba = g.world_from_ba;
    for (c, cam) in rig.cameras.iter_mut().enumerate() {
        if !active[c] {
            continue;
        }
        let p = &cameras[c];
        let camera_from_ba = RigidTransform {
            rotation_xyzw: DQuat::from_mat3(&p.rotation).normalize(),
            translation_m: p.translation,
        };
        let ba_from_camera = camera_from_ba.inverse();
        cam.world_from_camera = compose(world_from_ba, ba_from_camera);
        cam.intrinsics = p.intrinsics;
        cam.distortion = p.distortion;
    }
    report::check_rig_geometry(&mut report, &rig, &active, spec, &used, &ident.points_px);
    report.finish(start.elapsed().as_secs_f64());
    Ok(Calibration { rig, report })
}

/// `a_from_c = a_from_b ∘ b_from_c`.
pub fn compose(a_from_b: RigidTransform, b_from_c: RigidTransform) -> RigidTransform {
    RigidTransform {
        rotation_xyzw: (a_from_b.rotation_xyzw * b_from_c.rotation_xyzw).normalize(),
        translation_m: a_from_b.rotation_xyzw * b_from_c.translation_m + a_from_b.translation_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_rejects_symmetric_and_short_wands_naming_the_field() {
        for markers in [
            vec![0.0, 0.25, 0.5],
            vec![0.0, 0.1, 0.25, 0.4, 0.5],
            vec![0.0, 0.5],
        ] {
            let e = WandSpec::new(markers).validate().expect_err("invalid");
            assert!(e.to_string().contains("markers_m"), "{e}");
        }
        assert!(WandSpec::new(vec![0.0, 0.15, 0.5]).validate().is_ok());
        let text = WandSpec::new(vec![0.0, 0.15, 0.5]).to_json();
        assert_eq!(
            WandSpec::from_json(&text).expect("valid").markers_m,
            vec![0.0, 0.15, 0.5]
        );
        let e = WandSpec::from_json(&text.replace("0.15", "\"x\"")).expect_err("corrupt");
        assert!(matches!(e, WandError::Parse { .. }), "{e}");
    }
}
