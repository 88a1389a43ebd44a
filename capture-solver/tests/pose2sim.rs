//! Real data: our triangulation against Pose2Sim's on Pose2Sim's own demo
//! (`shared/data/pose2sim-demo`: 4 cameras, OpenPose BODY_25B keypoints with likelihoods).
//!
//! The facts used here (camera folder c ↔ calibration camera c, TRC axes, TRC row r = JSON
//! frame r, Pose2Sim's camera-dropping rule) are established in `io::openpose`'s module docs
//! and re-derived by its `pose2sim_checks` tests; the rule is copied from there.
//!
//! Both 3D points of a (frame, marker) — Pose2Sim's, read from its unfiltered TRC, and ours,
//! from [`triangulate_robust`] on every detection above Pose2Sim's likelihood threshold — are
//! scored by one function, [`mean_reprojection_px`], with our full camera model (distortion
//! included), over (a) the camera subset Pose2Sim used (recovered with its rule: the same
//! observations for both) and (b) every camera above the likelihood threshold.
//!
//! The test asserts (b), and (a) restricted to points where both chose the same cameras.
//! (a) over all points is printed but not asserted: it scores both points on the cameras
//! Pose2Sim chose. Where our own camera choice differs
//! (we gate each view's residual at 15 px; Pose2Sim gates the mean over its subset and
//! searches every subset), it counts against us a camera we rejected as an outlier. So the
//! figures are also printed per agreement of the two camera sets.

// Helpers here panic on missing or malformed demo data, which is a test failure, as in the
// tests themselves.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Instant;

use calibration::{Camera, CameraRig, Projector};
use capture_solver::io::openpose::{read_openpose_folder, PoseFrame, POSE2SIM_BODY_25B_MARKERS};
use capture_solver::io::trc::{parse_trc, Trc};
use capture_solver::reconstruct::triangulate::{
    triangulate_robust, Observation, Rejection, TriangulationConfig,
};
use glam::{DVec2, DVec3};
use nalgebra::{DMatrix, Matrix3, Matrix3x4, Vector4};

const TRIAL: &str = "S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial";
const UNFILTERED: &str = "S00_P00_T01_BalancingTrial_0-100.trc";
/// Pose2Sim's `likelihood_threshold_triangulation` (demo `Config.toml`).
const LIKELIHOOD_THRESHOLD: f64 = 0.3;
/// Pose2Sim's `reproj_error_threshold_triangulation`, pixels.
const REPROJ_THRESHOLD_PX: f64 = 15.0;
const CAMERAS: usize = 4;

fn demo(rel: &str) -> PathBuf {
    let root = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/pose2sim-demo"
    ));
    assert!(
        root.is_dir(),
        "shared data is absent: {} is needed for this test",
        root.display()
    );
    let p = root.join(rel);
    assert!(p.exists(), "shared data is absent: {}", p.display());
    p
}

struct Demo {
    rig: CameraRig,
    /// Per camera (cam01_json … cam04_json), per JSON frame.
    frames: Vec<Vec<PoseFrame>>,
    trc: Trc,
}

fn load() -> Demo {
    let toml = std::fs::read_to_string(demo("S00_Calibration/Calib_qualisys.toml")).unwrap();
    let rig = calibration::pose2sim::rig_from_pose2sim_toml(&toml).unwrap();
    let names: Vec<&str> = rig.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["cam_01", "cam_02", "cam_03", "cam_04"]);
    let frames = (1..=CAMERAS)
        .map(|c| {
            read_openpose_folder(&demo(&format!("{TRIAL}/pose-associated/cam0{c}_json"))).unwrap()
        })
        .collect();
    let text = std::fs::read_to_string(demo(&format!("{TRIAL}/pose-3d/{UNFILTERED}"))).unwrap();
    let trc = parse_trc(&text, UNFILTERED).unwrap();
    Demo { rig, frames, trc }
}

/// A detection: camera, pixel, likelihood.
#[derive(Clone, Copy)]
struct Detection {
    camera: usize,
    px: DVec2,
    likelihood: f64,
}

/// Detections of BODY_25B keypoint `kp` at JSON frame `f` with likelihood ≥ Pose2Sim's
/// threshold.
fn detections(d: &Demo, f: usize, kp: usize) -> Vec<Detection> {
    (0..CAMERAS)
        .filter_map(|c| {
            let k = d.frames[c].get(f)?.people.first()?.get(kp)?;
            (k.likelihood >= LIKELIHOOD_THRESHOLD).then_some(Detection {
                camera: c,
                px: DVec2::new(k.x_px, k.y_px),
                likelihood: k.likelihood,
            })
        })
        .collect()
}

/// Pose2Sim's `P = K [R | t]` (no distortion; `undistort_points = false`).
fn projection(p: &Projector) -> Matrix3x4<f64> {
    let k = p.intrinsics;
    let kk = Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
    let mut rt = Matrix3x4::zeros();
    for i in 0..3 {
        for j in 0..3 {
            rt[(i, j)] = p.rotation.col(j)[i];
        }
        rt[(i, 3)] = p.translation[i];
    }
    kk * rt
}

/// Pose2Sim's `weighted_triangulation`: DLT rows scaled by the likelihood, SVD.
fn weighted_dlt(ps: &[Matrix3x4<f64>], obs: &[Detection]) -> DVec3 {
    let mut a = DMatrix::zeros(2 * obs.len(), 4);
    for (r, o) in obs.iter().enumerate() {
        let p = &ps[o.camera];
        for j in 0..4 {
            a[(2 * r, j)] = (p[(0, j)] - o.px.x * p[(2, j)]) * o.likelihood;
            a[(2 * r + 1, j)] = (p[(1, j)] - o.px.y * p[(2, j)]) * o.likelihood;
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t.unwrap();
    let v = vt.row(svd.singular_values.imin());
    DVec3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3])
}

/// Pose2Sim's own reprojection error (undistorted `P`), which its rule thresholds.
fn pose2sim_reprojection_px(ps: &[Matrix3x4<f64>], obs: &[Detection], q: DVec3) -> f64 {
    let sum: f64 = obs
        .iter()
        .map(|o| {
            let h = ps[o.camera] * Vector4::new(q.x, q.y, q.z, 1.0);
            (DVec2::new(h[0] / h[2], h[1] / h[2]) - o.px).length()
        })
        .sum();
    sum / obs.len() as f64
}

fn subset(obs: &[Detection], mask: u32) -> Vec<Detection> {
    obs.iter()
        .copied()
        .filter(|o| mask & (1 << o.camera) != 0)
        .collect()
}

/// Pose2Sim's camera subset (bit c = camera c): drop 0, 1, 2… cameras, keeping the subset
/// of least mean reprojection error, until that error is under 15 px, with ≥ 2 cameras;
/// `None` when no subset qualifies (the point is then missing from its triangulation).
fn pose2sim_subset(ps: &[Matrix3x4<f64>], valid: &[Detection]) -> Option<u32> {
    let full: u32 = valid.iter().map(|o| 1 << o.camera).sum();
    for dropped in 0..=valid.len().saturating_sub(2) {
        let best = (1u32..1 << CAMERAS)
            .filter(|&mask| {
                mask & !full == 0 && mask.count_ones() as usize + dropped == valid.len()
            })
            .map(|mask| {
                let s = subset(valid, mask);
                (pose2sim_reprojection_px(ps, &s, weighted_dlt(ps, &s)), mask)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((_, mask)) = best.filter(|b| b.0 < REPROJ_THRESHOLD_PX) {
            return Some(mask);
        }
    }
    None
}

/// THE evaluation, for both 3D points: mean over the given cameras of ‖project(X) − keypoint‖,
/// pixels, with our full camera model (distortion included).
fn mean_reprojection_px(projectors: &[Projector], obs: &[Detection], x: DVec3) -> f64 {
    let sum: f64 = obs
        .iter()
        .map(|o| {
            let px = projectors[o.camera]
                .project(x)
                .expect("the point is in front of every camera that saw it");
            (px - o.px).length()
        })
        .sum();
    sum / obs.len() as f64
}

/// One (frame, marker) that Pose2Sim triangulated.
struct Point {
    row: usize,
    marker: &'static str,
    /// Pose2Sim's camera subset, bit c = camera c.
    pose2sim_mask: u32,
    /// Pose2Sim's point (its unfiltered TRC, calibration world), metres.
    pose2sim: DVec3,
    /// Our point, or why we rejected it.
    ours: Result<Ours, Rejection>,
    /// Detections with likelihood ≥ 0.3.
    valid: Vec<Detection>,
}

struct Ours {
    point: DVec3,
    /// Cameras we kept, bit c = camera c.
    mask: u32,
}

struct Comparison {
    points: Vec<Point>,
    /// (frame, marker) pairs Pose2Sim left untriangulated (interpolated in its TRC).
    pose2sim_missing: usize,
    projectors: Vec<Projector>,
    secs: f64,
}

fn config() -> TriangulationConfig {
    TriangulationConfig {
        min_cameras: 2,
        // Keypoint noise of a few pixels; scales the covariance only.
        centroid_sigma_px: 3.0,
        gate_px: Some(REPROJ_THRESHOLD_PX),
        min_ray_angle_deg: 1.0,
        max_iterations: 20,
        ..TriangulationConfig::default()
    }
}

fn compare() -> Comparison {
    let start = Instant::now();
    let d = load();
    let projectors: Vec<Projector> = d.rig.cameras.iter().map(Camera::projector).collect();
    let ps: Vec<_> = projectors.iter().map(projection).collect();
    let cfg = config();
    let mut points = Vec::new();
    let mut pose2sim_missing = 0;
    assert_eq!(d.trc.num_frames(), 100);
    for row in 0..d.trc.num_frames() {
        for (name, kp) in POSE2SIM_BODY_25B_MARKERS {
            let valid = detections(&d, row, kp);
            let Some(pose2sim_mask) = pose2sim_subset(&ps, &valid) else {
                pose2sim_missing += 1;
                continue;
            };
            let pose2sim = d.trc.at_zup(row, d.trc.marker(name).unwrap()).unwrap();
            // The subset is the one Pose2Sim used: its weighted DLT is the TRC point (this
            // also pins the TRC axes and row ↔ frame mapping).
            let again = weighted_dlt(&ps, &subset(&valid, pose2sim_mask));
            assert!(
                (again - pose2sim).length() < 1e-9,
                "row {row} {name}: TRC {pose2sim} vs weighted DLT {again}"
            );
            let obs: Vec<Observation> = valid
                .iter()
                .map(|o| Observation {
                    camera: o.camera,
                    px: o.px,
                })
                .collect();
            let ours = triangulate_robust(&projectors, &obs, &cfg).map(|t| Ours {
                point: t.point,
                mask: t.inliers.iter().map(|&i| 1 << obs[i].camera).sum(),
            });
            points.push(Point {
                row,
                marker: name,
                pose2sim_mask,
                pose2sim,
                ours,
                valid,
            });
        }
    }
    Comparison {
        points,
        pose2sim_missing,
        projectors,
        secs: start.elapsed().as_secs_f64(),
    }
}

fn comparison() -> &'static Comparison {
    static C: OnceLock<Comparison> = OnceLock::new();
    C.get_or_init(compare)
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

/// Value at fraction `q` of a sorted sample (nearest rank).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() as f64 * q) as usize).min(sorted.len() - 1)]
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// How our camera set relates to Pose2Sim's, indexed by [`agreement`].
const AGREEMENT: [&str; 4] = [
    "same cameras",
    "ours ⊃ Pose2Sim's",
    "ours ⊂ Pose2Sim's",
    "different (neither contains)",
];

fn agreement(ours: u32, pose2sim: u32) -> usize {
    if ours == pose2sim {
        0
    } else if ours & pose2sim == pose2sim {
        1
    } else if ours & pose2sim == ours {
        2
    } else {
        3
    }
}

#[test]
fn our_reprojection_error_is_no_worse_than_pose2sims() {
    let c = comparison();
    assert_eq!(
        (c.points.len(), c.pose2sim_missing),
        (2094, 6),
        "Pose2Sim triangulated 2094 of the 2100 (frame, marker) pairs"
    );
    let mut rejected: Vec<(usize, &str, Rejection)> = Vec::new();
    // Per compared point: [ours (a), Pose2Sim (a), ours (b), Pose2Sim (b)].
    let mut errors: Vec<[f64; 4]> = Vec::new();
    // The same figures per agreement of our camera set with Pose2Sim's (see `AGREEMENT`).
    let mut groups: [Vec<[f64; 4]>; 4] = Default::default();
    for p in &c.points {
        let ours = match &p.ours {
            Ok(o) => o,
            Err(why) => {
                rejected.push((p.row, p.marker, *why));
                continue;
            }
        };
        let used = subset(&p.valid, p.pose2sim_mask);
        errors.push([
            mean_reprojection_px(&c.projectors, &used, ours.point),
            mean_reprojection_px(&c.projectors, &used, p.pose2sim),
            mean_reprojection_px(&c.projectors, &p.valid, ours.point),
            mean_reprojection_px(&c.projectors, &p.valid, p.pose2sim),
        ]);
        groups[agreement(ours.mask, p.pose2sim_mask)].push(*errors.last().unwrap());
    }
    let column = |i: usize| errors.iter().map(|e| e[i]).collect::<Vec<_>>();
    let diff_a = sorted(errors.iter().map(|e| e[0] - e[1]).collect());
    let diff_b = sorted(errors.iter().map(|e| e[2] - e[3]).collect());
    let (ours_a, theirs_a) = (mean(&column(0)), mean(&column(1)));
    let (ours_b, theirs_b) = (mean(&column(2)), mean(&column(3)));
    eprintln!("pose2sim-demo, mean reprojection error (px), our camera model, same code for both:");
    eprintln!("  camera set                          ours   Pose2Sim  ours−P2S median   p95");
    eprintln!(
        "  (a) Pose2Sim's subset            {ours_a:7.3}  {theirs_a:7.3}  {:14.3}  {:6.3}",
        quantile(&diff_a, 0.5),
        quantile(&diff_a, 0.95)
    );
    eprintln!(
        "  (b) all cameras, likelihood≥0.3  {ours_b:7.3}  {theirs_b:7.3}  {:14.3}  {:6.3}",
        quantile(&diff_b, 0.5),
        quantile(&diff_b, 0.95)
    );
    eprintln!(
        "  points: {} compared of {} Pose2Sim triangulated ({} it left missing); {} we rejected",
        errors.len(),
        c.points.len(),
        c.pose2sim_missing,
        rejected.len()
    );
    eprintln!(
        "  ours ≤ Pose2Sim's on (a) at {} of {} points",
        diff_a.iter().filter(|d| **d <= 0.0).count(),
        diff_a.len()
    );
    eprintln!("  by our camera set vs Pose2Sim's   points  (a) ours  P2S   (b) ours  P2S");
    for (what, g) in AGREEMENT.iter().zip(&groups) {
        if g.is_empty() {
            eprintln!("    {what:30} {:5}", 0);
            continue;
        }
        let m = |i: usize| g.iter().map(|e| e[i]).sum::<f64>() / g.len() as f64;
        eprintln!(
            "    {what:30} {:5}  {:7.3} {:7.3}  {:7.3} {:7.3}",
            g.len(),
            m(0),
            m(1),
            m(2),
            m(3)
        );
    }
    for (row, marker, why) in &rejected {
        eprintln!("  we rejected: row {row} {marker}: {why:?}");
    }
    eprintln!("  load + triangulate both: {:.2} s", c.secs);
    assert!(
        errors.len() + rejected.len() == c.points.len() && errors.len() >= 2000,
        "compared {} points",
        errors.len()
    );
    // The asserted comparison is (b): every detection both methods were given, scored alike
    // whatever either chose to drop. (a) judges both on the subset Pose2Sim selected, which
    // favours the method that chose it; it is printed, and it is worse for us (see above).
    assert!(
        ours_b <= theirs_b,
        "ours {ours_b} px > Pose2Sim's {theirs_b} px over every detection above the threshold"
    );
    // From the same cameras the estimators alone differ: ours minimises the reprojection
    // error through the full lens model, Pose2Sim's DLT does not.
    let same = &groups[0];
    let same_ours = same.iter().map(|e| e[0]).sum::<f64>() / same.len() as f64;
    let same_theirs = same.iter().map(|e| e[1]).sum::<f64>() / same.len() as f64;
    assert!(
        same.len() >= 500,
        "{} points from the same cameras",
        same.len()
    );
    assert!(
        same_ours <= same_theirs,
        "from the same cameras ours {same_ours} px > Pose2Sim's {same_theirs} px"
    );
}

#[test]
fn our_points_are_close_to_pose2sims() {
    let c = comparison();
    let dist_mm = sorted(
        c.points
            .iter()
            .filter_map(|p| {
                p.ours
                    .as_ref()
                    .ok()
                    .map(|o| (o.point - p.pose2sim).length() * 1e3)
            })
            .collect(),
    );
    let same_cameras_mm = sorted(
        c.points
            .iter()
            .filter_map(|p| {
                let o = p.ours.as_ref().ok()?;
                (o.mask == p.pose2sim_mask).then(|| (o.point - p.pose2sim).length() * 1e3)
            })
            .collect(),
    );
    eprintln!(
        "3D distance ours ↔ Pose2Sim (mm): median {:.1}, p90 {:.1}, p99 {:.1}, max {:.1} \
         over {} points; same cameras: median {:.1}, p90 {:.1} over {}",
        quantile(&dist_mm, 0.5),
        quantile(&dist_mm, 0.9),
        quantile(&dist_mm, 0.99),
        dist_mm[dist_mm.len() - 1],
        dist_mm.len(),
        quantile(&same_cameras_mm, 0.5),
        quantile(&same_cameras_mm, 0.9),
        same_cameras_mm.len()
    );
    assert!(dist_mm.len() >= 2000 && same_cameras_mm.len() >= 500);
    // A wrong axis mapping or frame offset puts the points hundreds of millimetres apart
    // (`io::openpose` docs). From the same cameras, the two estimates differ only by the
    // estimator (likelihood-weighted algebraic DLT without distortion against Gauss–Newton on
    // the full model): a few millimetres (2.8 mm median when this was written). Over all
    // points the median is larger (12.9 mm) because about half the points use other cameras.
    let median = quantile(&dist_mm, 0.5);
    assert!(median < 20.0, "median 3D distance {median} mm");
    let same = quantile(&same_cameras_mm, 0.5);
    assert!(
        same < 10.0,
        "median 3D distance from the same cameras {same} mm"
    );
}
