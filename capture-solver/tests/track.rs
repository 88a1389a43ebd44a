//! Tracking, labelling and gap filling on seeded synthetic captures and on real labelled
//! takes.
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use capture_solver::reconstruct::labelled::PointFrame;
use capture_solver::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use capture_solver::synthetic::{self, Scene, SceneConfig};
use capture_solver::track::cloud::{labelled_take, PointCloudTake};
use capture_solver::track::label::{label, LabelConfig, LabelModel};
use capture_solver::track::link::{link, LinkConfig};
use capture_solver::track::metrics::{score, truth_by_distance};
use capture_solver::track::perturb::{perturb, PerturbConfig};

fn reconstruct(scene: &Scene, mode: Mode) -> Vec<PointFrame> {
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
fn trained_model(duration_secs: f64) -> LabelModel {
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

#[test]
fn labels_default_scene_with_ghosts_and_gaps() {
    let cfg = SceneConfig::default();
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let frames = reconstruct(&scene, Mode::Unlabelled);
    let cloud = PointCloudTake::from_point_frames(&frames, cfg.rate_hz);
    let truth = truth_by_distance(&cloud, |f| scene.truth_at(f), 0.01);
    let p = perturb(&cloud, &truth, scene.markers.len(), &PerturbConfig::default());
    let gapped: std::collections::BTreeSet<u32> = p.gaps.iter().map(|g| g.0).collect();
    assert!(gapped.len() * 10 >= scene.markers.len() * 3, "{} gapped", gapped.len());
    // Seed labels: the true classes of the first frame only.
    let mut cloud = p.cloud.clone();
    for i in 0..cloud.len() {
        cloud.labels[i] = if i < cloud.frame(0).end { p.truth[i] } else { None };
    }
    let model = trained_model(3.0);
    let (tracks, link_report) = link(&cloud, &LinkConfig::default()).expect("links");
    let out = label(&cloud, &tracks, &model, &LabelConfig::default()).expect("labels");
    let s = score(&cloud, &p.truth, &out.point_labels);
    println!("link {link_report:?}");
    println!("label {:?}", out.report);
    println!("score {s:?}");
    let accuracy = s.accuracy.expect("samples");
    let f1 = s.macro_f1.expect("classes");
    assert!(accuracy >= 0.999, "accuracy {accuracy}");
    assert!(f1 >= 0.995, "macro F1 {f1}");
    assert_eq!(s.unresolved_swaps, 0);
}
