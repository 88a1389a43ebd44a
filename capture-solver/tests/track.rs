//! Tracking, labelling and gap filling on seeded synthetic captures and on real labelled
//! takes.
// Helpers outside #[test] fns build fixtures; a failure there is a broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::{
    assert_labelled_well, c3d_files, leading, link_and_label, perturbed_default_scene, real_take,
    reconstruct, score_from, shared_name, trained_model,
};

use capture_solver::reconstruct::pipeline::Mode;
use capture_solver::skeleton::ik::IkConfig;
use capture_solver::synthetic::{self, SceneConfig};
use capture_solver::track::cloud::{labelled_take, PointCloudTake};
use capture_solver::track::fill::{fill_gap, fill_gap_with, FillConfig, SkeletonSolution};
use capture_solver::track::label::LabelModel;
use capture_solver::track::link::{link, LinkConfig};
use capture_solver::track::metrics::score;
use capture_solver::track::skeleton_label::{
    frame_labels, label_with_skeleton, SkeletonLabelConfig,
};
use capture_solver::track::take::{FillMethod, Gap};

#[test]
fn labels_default_scene_with_ghosts_and_gaps() {
    let (cloud, truth, _) = perturbed_default_scene();
    let model = trained_model(3.0);
    let (out, link_report) = link_and_label(&cloud, &model);
    let s = score(&cloud, &truth, &out.point_labels);
    println!("link {link_report:?}");
    println!("label {:?}", out.report);
    println!("score {s:?}");
    assert_labelled_well(&s);
}

#[test]
fn labels_default_scene_by_fitting_the_skeleton() {
    let (cloud, truth, scene) = perturbed_default_scene();
    // The subject's skeleton, its markers in the scene's label order (the seeds' indices).
    let skeleton = capture_solver::skeleton::default::from_motion(&scene.motion, &scene.markers)
        .expect("skeleton")
        .skeleton;
    assert!(skeleton
        .markers
        .iter()
        .zip(&scene.info.labels)
        .all(|(m, l)| &m.name == l));
    let (tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
    let config = SkeletonLabelConfig::default();
    let out = label_with_skeleton(&cloud, &tracks, &skeleton, &config, &IkConfig::default())
        .expect("labels");
    let s = score(&cloud, &truth, &out.point_labels);
    let (per_frame, solved) = frame_labels(
        &cloud,
        Some(&tracks),
        &skeleton,
        &config,
        &IkConfig::default(),
    )
    .expect("labels");
    let sf = score(&cloud, &truth, &per_frame);
    println!("label {:?}", out.report);
    println!("per-frame {sf:?}, {solved} frames solved");
    println!("score {s:?}");
    assert_labelled_well(&s);
}

/// Fill RMSE per method and gap length on the default scene: every marker, gaps cut one at
/// a time into the truth-labelled reconstruction at seeded positions, compared with the
/// true positions. The skeleton fill follows the scene subject's default skeleton, solved
/// on the cut take over the gap and `SKELETON_PAD_FRAMES` frames either side (the solve
/// never sees the cut samples). Returns rows `(gap_secs, method, gaps filled, gaps offered,
/// rmse_mm)`.
fn fill_table(
    gap_secs: &[f64],
    positions_per_marker: usize,
) -> Vec<(f64, FillMethod, usize, usize, Option<f64>)> {
    use rand::{Rng, SeedableRng};
    use rayon::prelude::*;
    const SKELETON_PAD_FRAMES: usize = 15;
    let cfg = SceneConfig::default();
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let frames = reconstruct(&scene, Mode::Labelled);
    let take = labelled_take(&frames, scene.info.labels.clone(), cfg.rate_hz);
    let stats = LabelModel::train(&[&take]).expect("stats");
    let skeleton = capture_solver::skeleton::default::from_motion(&scene.motion, &scene.markers)
        .expect("skeleton")
        .skeleton;
    let config = FillConfig::default();
    let ik = IkConfig::default();
    let mut rows = Vec::new();
    for &secs in gap_secs {
        let len = (secs * cfg.rate_hz).round() as usize;
        for method in [
            FillMethod::RigidBody,
            FillMethod::Skeleton,
            FillMethod::Pattern,
            FillMethod::Spline,
        ] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let mut gaps = Vec::new();
            for m in 0..take.markers() {
                for _ in 0..positions_per_marker {
                    let first = rng.gen_range(1..take.frames - len - 1);
                    // Only gaps cut into measured stretches: the ends must be measured.
                    if (first - 1..=first + len).any(|f| take.position(m, f).is_none()) {
                        continue;
                    }
                    gaps.push(Gap {
                        marker: m,
                        first,
                        len,
                        bounded_before: true,
                        bounded_after: true,
                    });
                }
            }
            // Per gap: squared errors of its fill, when filled.
            let errors: Vec<Option<Vec<f64>>> = gaps
                .par_iter()
                .map(|&gap| {
                    let mut cut = take.clone();
                    for f in gap.first..gap.first + gap.len {
                        cut.clear(gap.marker, f);
                    }
                    let points = if method == FillMethod::Skeleton {
                        let window = gap.first.saturating_sub(SKELETON_PAD_FRAMES)
                            ..gap.first + gap.len + SKELETON_PAD_FRAMES;
                        let sk = SkeletonSolution::solve(&skeleton, &cut, window, &ik);
                        fill_gap_with(&cut, &stats, Some(&sk), gap, method, &config)
                    } else {
                        fill_gap(&cut, &stats, gap, method, &config)
                    };
                    points.map(|points| {
                        points
                            .iter()
                            .enumerate()
                            .map(|(k, p)| {
                                p.distance_squared(scene.truth_at(gap.first + k)[gap.marker])
                            })
                            .collect()
                    })
                })
                .collect();
            let filled = errors.iter().flatten().count();
            let (sum2, n) = errors
                .iter()
                .flatten()
                .flatten()
                .fold((0.0, 0usize), |(s, n), e| (s + e, n + 1));
            let rmse = (n > 0).then(|| (sum2 / n as f64).sqrt() * 1e3);
            rows.push((secs, method, filled, gaps.len(), rmse));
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
    // The skeleton fill follows the solved subject: a few mm up to 0.5 s, on every gap.
    for (secs, method, filled, offered, rmse) in &rows {
        if *method == FillMethod::Skeleton {
            assert_eq!(filled, offered, "skeleton fill missed gaps at {secs} s");
            let r = rmse.expect("filled");
            assert!(r <= 3.0, "skeleton fill RMSE {r} mm at {secs} s");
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
fn relabels_real_takes_from_a_model_of_their_first_second() {
    let mut pooled = (0usize, 0usize);
    let mut rows = Vec::new();
    for path in c3d_files() {
        let Some(take) = real_take(&path) else {
            continue;
        };
        let second = take.rate_hz.round() as usize;
        let model = LabelModel::train(&[&leading(&take, second)]).expect("trains");
        let cloud = PointCloudTake::from_marker_take(&take, second);
        let truth: Vec<Option<u32>> = {
            let all = PointCloudTake::from_marker_take(&take, take.frames);
            all.labels
        };
        let (out, _) = link_and_label(&cloud, &model);
        // Scored over the samples whose labels were stripped.
        let s = score_from(&cloud, &truth, &out.point_labels, second);
        pooled.0 += s.correct;
        pooled.1 += s.samples;
        rows.push((
            shared_name(&path),
            take.markers(),
            take.frames,
            take.rate_hz,
            s,
        ));
    }
    println!("| file | markers | frames | rate (Hz) | accuracy | unlabelled | swaps |");
    println!("|---|---|---|---|---|---|---|");
    for (name, markers, frames, rate, s) in &rows {
        println!(
            "| {name} | {markers} | {frames} | {rate:.0} | {:.4} | {} | {} |",
            s.accuracy.unwrap_or(0.0),
            s.missed,
            s.unresolved_swaps
        );
    }
    let pooled_acc = pooled.0 as f64 / pooled.1.max(1) as f64;
    let mut per_file: Vec<f64> = rows.iter().map(|r| r.4.accuracy.unwrap_or(0.0)).collect();
    per_file.sort_by(f64::total_cmp);
    let median = per_file[per_file.len() / 2];
    println!(
        "pooled accuracy {pooled_acc:.5} over {} samples, median per file {median:.4}, {} files",
        pooled.1,
        rows.len()
    );
    assert!(rows.len() >= 10, "only {} usable takes", rows.len());
    // The typical take relabels almost perfectly; fast sports motion (golf, basketball)
    // and takes with long occlusions are known to fall short, and the pooled figure
    // guards against regressions on them.
    assert!(median >= 0.99, "median per-file accuracy {median}");
    assert!(pooled_acc >= 0.85, "pooled accuracy {pooled_acc}");
}
