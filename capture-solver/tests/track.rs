//! Tracking, labelling and gap filling on seeded synthetic captures and on real labelled
//! takes.
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use capture_solver::reconstruct::labelled::PointFrame;
use capture_solver::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use capture_solver::synthetic::{self, Scene, SceneConfig};
use capture_solver::track::cloud::{labelled_take, PointCloudTake};
use capture_solver::track::fill::{fill_gap, FillConfig};
use capture_solver::track::label::{label, LabelConfig, LabelModel};
use capture_solver::track::link::{link, LinkConfig};
use capture_solver::track::metrics::{score, truth_by_distance};
use capture_solver::track::perturb::{perturb, PerturbConfig};
use capture_solver::track::take::{FillMethod, Gap};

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

/// Fill RMSE per method and gap length on the default scene: every marker, gaps cut one at
/// a time into the truth-labelled reconstruction at seeded positions, compared with the
/// true positions. Returns rows `(gap_secs, method, gaps filled, gaps offered, rmse_mm)`.
fn fill_table(gap_secs: &[f64], positions_per_marker: usize) -> Vec<(f64, FillMethod, usize, usize, Option<f64>)> {
    use rand::{Rng, SeedableRng};
    let cfg = SceneConfig::default();
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let frames = reconstruct(&scene, Mode::Labelled);
    let take = labelled_take(&frames, scene.info.labels.clone(), cfg.rate_hz);
    let stats = LabelModel::train(&[&take]).expect("stats");
    let config = FillConfig::default();
    let mut rows = Vec::new();
    for &secs in gap_secs {
        let len = (secs * cfg.rate_hz).round() as usize;
        for method in [FillMethod::RigidBody, FillMethod::Pattern, FillMethod::Spline] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let (mut sum2, mut n, mut filled, mut offered) = (0.0, 0usize, 0usize, 0usize);
            for m in 0..take.markers() {
                for _ in 0..positions_per_marker {
                    let first = rng.gen_range(1..take.frames - len - 1);
                    // Only gaps cut into measured stretches: the ends must be measured.
                    if (first - 1..=first + len).any(|f| take.position(m, f).is_none()) {
                        continue;
                    }
                    let mut cut = take.clone();
                    for f in first..first + len {
                        cut.clear(m, f);
                    }
                    let gap = Gap {
                        marker: m,
                        first,
                        len,
                        bounded_before: true,
                        bounded_after: true,
                    };
                    offered += 1;
                    if let Some(points) = fill_gap(&cut, &stats, gap, method, &config) {
                        filled += 1;
                        for (k, p) in points.iter().enumerate() {
                            sum2 += p.distance_squared(scene.truth_at(first + k)[m]);
                            n += 1;
                        }
                    }
                }
            }
            let rmse = (n > 0).then(|| (sum2 / n as f64).sqrt() * 1e3);
            rows.push((secs, method, filled, offered, rmse));
        }
    }
    rows
}

#[test]
fn fill_rmse_per_method_and_gap_length() {
    let rows = fill_table(&[0.05, 0.1, 0.2, 0.3, 0.5], 6);
    println!("| gap (s) | method | gaps filled / offered | RMSE (mm) |");
    println!("|---|---|---|---|");
    for (secs, method, filled, offered, rmse) in &rows {
        println!(
            "| {secs} | {} | {filled} / {offered} | {} |",
            method.name(),
            rmse.map_or("-".into(), |r| format!("{r:.2}"))
        );
    }
    for (secs, method, filled, _, rmse) in &rows {
        if *method == FillMethod::RigidBody {
            assert!(*filled > 0, "no rigid-body fill at {secs} s");
            let r = rmse.expect("filled");
            assert!(r <= 2.0, "rigid-body fill RMSE {r} mm at {secs} s");
        }
    }
    // Spline error grows with the gap.
    let spline: Vec<f64> = rows
        .iter()
        .filter(|r| r.1 == FillMethod::Spline)
        .map(|r| r.4.expect("filled"))
        .collect();
    assert!(spline.windows(2).all(|w| w[0] < w[1]), "{spline:?}");
}

#[test]
#[ignore = "diagnostic"]
fn print_rigid_donors() {
    let cfg = SceneConfig::default();
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let frames = reconstruct(&scene, Mode::Labelled);
    let take = labelled_take(&frames, scene.info.labels.clone(), cfg.rate_hz);
    let stats = LabelModel::train(&[&take]).expect("stats");
    for a in 0..take.markers() {
        let mut v: Vec<(f64, &str)> = (0..take.markers())
            .filter_map(|j| stats.pair(a, j).map(|s| (s.std_m * 1e3, take.names[j].as_str())))
            .collect();
        v.sort_by(|x, y| x.0.total_cmp(&y.0));
        println!("{} joint {}: {:?}", take.names[a], scene.markers[a].joint, &v[..4]);
    }
    let config = FillConfig::default();
    let len = 60;
    for m in 0..take.markers() {
        let (mut s2, mut n) = (0.0, 0);
        for first in [200, 400, 600, 800] {
            let mut cut = take.clone();
            for f in first..first + len {
                cut.clear(m, f);
            }
            let gap = Gap { marker: m, first, len, bounded_before: true, bounded_after: true };
            if let Some(points) = fill_gap(&cut, &stats, gap, FillMethod::RigidBody, &config) {
                for (k, p) in points.iter().enumerate() {
                    s2 += p.distance_squared(scene.truth_at(first + k)[m]);
                    n += 1;
                }
            }
        }
        if n > 0 {
            println!("{} rigid 0.5 s RMSE {:.2} mm", take.names[m], (s2 / n as f64).sqrt() * 1e3);
        }
    }
}
