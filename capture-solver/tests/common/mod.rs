//! Fixtures shared by the integration tests: the real C3D takes of `../shared/data`.
// Fixture helpers: a failure here is a broken fixture, not a result.
#![allow(clippy::expect_used, clippy::unwrap_used, dead_code)]

use capture_solver::reconstruct::labelled::PointFrame;
use capture_solver::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use capture_solver::synthetic::{self, Scene, SceneConfig};
use capture_solver::track::cloud::{labelled_take, PointCloudTake};
use capture_solver::track::label::LabelModel;
use capture_solver::track::metrics::truth_by_distance;
use capture_solver::track::perturb::{perturb, PerturbConfig};
use capture_solver::track::take::MarkerTake;

/// Every frame of a synthetic scene reconstructed in `mode`.
pub fn reconstruct(scene: &Scene, mode: Mode) -> Vec<PointFrame> {
    let config = ReconstructConfig {
        mode,
        ..ReconstructConfig::default()
    }
    .with_sigma(scene.config.noise.centroid_sigma_px);
    let mut out = Vec::new();
    let mut frames = scene.frames.iter();
    reconstruct_stream(
        &scene.rig,
        &scene.info,
        || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
        &config,
        |_, p| {
            out.push(p);
            Ok(())
        },
    )
    .expect("reconstructs");
    out
}

/// A labelling model trained on a separate labelled take of the same subject (a
/// different seed: other noise, ghosts and dropouts).
pub fn trained_model(duration_secs: f64) -> LabelModel {
    let cfg = SceneConfig {
        seed: 1001,
        duration_secs,
        ..SceneConfig::default()
    };
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let frames = reconstruct(&scene, Mode::Labelled);
    let take = labelled_take(&frames, scene.info.labels.clone(), cfg.rate_hz);
    LabelModel::train(&[&take]).expect("trains")
}

/// The default scene's cloud (unlabelled
/// reconstruction, 5 % ghosts, 30 % of markers gapped, true classes of the first frame as
/// seeds), the true classes and the scene.
pub fn perturbed_default_scene() -> (PointCloudTake, Vec<Option<u32>>, Scene) {
    let cfg = SceneConfig::default();
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let frames = reconstruct(&scene, Mode::Unlabelled);
    let cloud = PointCloudTake::from_point_frames(&frames, cfg.rate_hz);
    let truth = truth_by_distance(&cloud, |f| scene.truth_at(f), 0.01);
    let p = perturb(
        &cloud,
        &truth,
        scene.markers.len(),
        &PerturbConfig::default(),
    );
    let gapped: std::collections::BTreeSet<u32> = p.gaps.iter().map(|g| g.0).collect();
    assert!(
        gapped.len() * 10 >= scene.markers.len() * 3,
        "{} gapped",
        gapped.len()
    );
    let mut cloud = p.cloud.clone();
    for i in 0..cloud.len() {
        cloud.labels[i] = if i < cloud.frame(0).end {
            p.truth[i]
        } else {
            None
        };
    }
    (cloud, p.truth, scene)
}

pub const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data");

pub fn c3d_files() -> Vec<std::path::PathBuf> {
    let root = std::path::Path::new(SHARED).join("c3d-samples");
    assert!(
        root.is_dir(),
        "shared data absent: {} (see the project brief)",
        root.display()
    );
    let mut out = Vec::new();
    let mut stack = vec![root];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("readable").flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("c3d")) {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The markers of a real take: labelled points (not `*N`, not modelled angles, forces,
/// moments or powers) present in at least half the frames of the first second. `None`
/// when the file cannot be read, is shorter than 2 s or has fewer than 6 such markers.
pub fn real_take(path: &std::path::Path) -> Option<MarkerTake> {
    use capture_solver::io::c3d::{read_c3d, UpAxis};
    let file = read_c3d(path).ok()?;
    let up = UpAxis::from_parameters(&file.parameters).unwrap_or(UpAxis::Z);
    let markers = file.markers(up).ok()?;
    let all = capture_solver::cli::track::take_from_c3d(&markers).ok()?;
    let rate = all.rate_hz;
    if rate.is_nan() || rate <= 0.0 || (all.frames as f64) < 2.0 * rate {
        return None;
    }
    let mut modelled: Vec<String> = Vec::new();
    for g in [
        "ANGLES",
        "FORCES",
        "MOMENTS",
        "POWERS",
        "SCALARS",
        "REACTIONS",
    ] {
        modelled.extend(file.parameters.strings_multi("POINT", g));
    }
    let second = rate.round() as usize;
    let keep: Vec<usize> = (0..all.markers())
        .filter(|&m| {
            let n = &all.names[m];
            !n.is_empty()
                && !n.starts_with('*')
                && !modelled.iter().any(|x| x.trim() == n.trim())
                && ["Angle", "Force", "Moment", "Power"]
                    .iter()
                    .all(|w| !n.contains(w))
                && (0..second)
                    .filter(|&f| all.position(m, f).is_some_and(|p| p != glam::DVec3::ZERO))
                    .count()
                    * 2
                    >= second
        })
        .collect();
    if keep.len() < 6 {
        return None;
    }
    let mut t = MarkerTake::new(
        keep.iter().map(|&m| all.names[m].clone()).collect(),
        all.frames,
        rate,
    );
    for (k, &m) in keep.iter().enumerate() {
        for f in 0..all.frames {
            // Some old writers store a missing sample as the origin.
            if let Some(p) = all.position(m, f).filter(|p| *p != glam::DVec3::ZERO) {
                t.set(k, f, p, all.provenance(m, f));
            }
        }
    }
    Some(t)
}

pub fn leading(t: &MarkerTake, frames: usize) -> MarkerTake {
    let mut out = MarkerTake::new(t.names.clone(), frames.min(t.frames), t.rate_hz);
    for m in 0..t.markers() {
        for f in 0..out.frames {
            if let Some(p) = t.position(m, f) {
                out.set(m, f, p, t.provenance(m, f));
            }
        }
    }
    out
}
