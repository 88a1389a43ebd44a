//! Fixtures shared by the integration tests: the real C3D takes of `../shared/data`.
// Fixture helpers: a failure here is a broken fixture, not a result.
#![allow(clippy::expect_used, clippy::unwrap_used, dead_code)]

use capture_solver::reconstruct::labelled::PointFrame;
use capture_solver::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use capture_solver::synthetic::{self, Scene, SceneConfig};
use capture_solver::take::CentroidFrame;
use capture_solver::track::cloud::{labelled_take, PointCloudTake};
use capture_solver::track::label::{label, LabelConfig, LabelModel, Labelling};
use capture_solver::track::link::{link, LinkConfig, LinkReport};
use capture_solver::track::metrics::{score, truth_by_distance, LabelScore};
use capture_solver::track::perturb::{perturb, PerturbConfig};
use capture_solver::track::take::MarkerTake;

/// The default reconstruction options in `mode`, at the scene's centroid noise.
pub fn config(mode: Mode, scene: &Scene) -> ReconstructConfig {
    ReconstructConfig {
        mode,
        ..ReconstructConfig::default()
    }
    .with_sigma(scene.config.noise.centroid_sigma_px)
}

/// Streams every frame of a synthetic scene through reconstruction, handing each frame and
/// its points to `sink` in frame order.
pub fn stream(
    scene: &Scene,
    config: &ReconstructConfig,
    mut sink: impl FnMut(&CentroidFrame, PointFrame),
) {
    let mut frames = scene.frames.iter();
    reconstruct_stream(
        &scene.rig,
        &scene.info,
        || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
        config,
        |f, p| {
            sink(f, p);
            Ok(())
        },
    )
    .expect("reconstructs");
}

/// Every frame of a synthetic scene reconstructed in `mode`.
pub fn reconstruct(scene: &Scene, mode: Mode) -> Vec<PointFrame> {
    let mut out = Vec::new();
    stream(scene, &config(mode, scene), |_, p| out.push(p));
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

/// A shared-data file's path below [`SHARED`], for tables.
pub fn shared_name(path: &std::path::Path) -> String {
    path.strip_prefix(SHARED)
        .unwrap_or(path)
        .display()
        .to_string()
}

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

/// Links `cloud` into trajectories and labels them with `model`, default options.
pub fn link_and_label(cloud: &PointCloudTake, model: &LabelModel) -> (Labelling, LinkReport) {
    let (tracks, report) = link(cloud, &LinkConfig::default()).expect("links");
    let out = label(cloud, &tracks, model, &LabelConfig::default()).expect("labels");
    (out, report)
}

/// The score of `labels` (one per point of `cloud`) against `truth` over the samples of
/// frames `from..`.
pub fn score_from(
    cloud: &PointCloudTake,
    truth: &[Option<u32>],
    labels: &[Option<u32>],
    from: usize,
) -> LabelScore {
    let start = cloud.frame(from.min(cloud.frames())).start;
    let mut after = PointCloudTake::new(cloud.rate_hz);
    for f in from..cloud.frames() {
        after.push_frame(
            cloud
                .frame(f)
                .map(|i| (cloud.positions_m[i], cloud.provenance[i], None)),
        );
    }
    score(&after, &truth[start..], &labels[start..])
}

/// The labelling targets on a synthetic take: accuracy ≥ 99.9 %, macro F1 ≥ 0.995 and no
/// swap left unresolved.
pub fn assert_labelled_well(s: &LabelScore) {
    let accuracy = s.accuracy.expect("samples");
    let f1 = s.macro_f1.expect("classes");
    assert!(accuracy >= 0.999, "accuracy {accuracy}");
    assert!(f1 >= 0.995, "macro F1 {f1}");
    assert_eq!(s.unresolved_swaps, 0);
}
