//! Accuracy targets of reconstruction on seeded synthetic captures (issue 3), and the frame
//! loop's laws: streaming, and the same output serial or parallel.

// Helpers here panic on a broken setup, which is a test failure, as in the tests themselves.
#![allow(clippy::expect_used)]

mod common;

use calibration::Camera;
use capture_solver::reconstruct::labelled::{camera_map, PointFrame};
use capture_solver::reconstruct::metrics::{Accuracy, AccuracyAccumulator};
use capture_solver::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use capture_solver::synthetic::{generate, Scene, SceneConfig};
use common::config;

fn scene(seed: u64, secs: f64, tweak: impl FnOnce(&mut SceneConfig)) -> Scene {
    let mut cfg = SceneConfig {
        seed,
        duration_secs: secs,
        ..SceneConfig::default()
    };
    tweak(&mut cfg);
    generate(&cfg, None).expect("scene generates")
}

fn run(scene: &Scene, config: &ReconstructConfig) -> (Vec<PointFrame>, Accuracy) {
    let projectors = scene.rig.cameras.iter().map(Camera::projector).collect();
    let camera_of = camera_map(&scene.rig, &scene.info).expect("cameras match");
    let mut acc =
        AccuracyAccumulator::new(projectors, camera_of, scene.config.noise.centroid_sigma_px);
    let mut out = Vec::new();
    common::stream(scene, config, |f, p| {
        acc.add(f, &p, scene.truth_at(f.frame as usize));
        out.push(p);
    });
    (out, acc.finish())
}

fn ratio(a: &Accuracy) -> f64 {
    a.rmse_mm.expect("rmse") / a.crlb_mm.expect("crlb")
}

#[test]
fn labelled_without_outliers_reaches_the_cramer_rao_bound() {
    let s = scene(21, 3.0, |_| {});
    let (_, a) = run(&s, &config(Mode::Labelled, &s));
    eprintln!("labelled clean: {a:?}, ratio {:.4}", ratio(&a));
    assert!(a.samples > 10_000);
    assert!(a.recall.expect("recall") > 0.999);
    assert!(ratio(&a) <= 1.02, "RMS / CRLB = {:.4}", ratio(&a));
    // An unbiased estimator cannot beat the bound by more than sampling noise.
    assert!(ratio(&a) >= 0.97, "RMS / CRLB = {:.4}", ratio(&a));
}

#[test]
fn labelled_with_five_percent_outliers_stays_near_the_bound() {
    let s = scene(22, 3.0, |c| c.noise.outlier_fraction = 0.05);
    let (_, a) = run(&s, &config(Mode::Labelled, &s));
    eprintln!("labelled 5% outliers: {a:?}, ratio {:.4}", ratio(&a));
    assert!(a.recall.expect("recall") > 0.995);
    assert!(ratio(&a) <= 1.10, "RMS / CRLB = {:.4}", ratio(&a));
}

#[test]
fn unlabelled_with_ghosts_finds_the_markers_and_rejects_ghosts() {
    let s = scene(23, 3.0, |c| c.noise.ghost_fraction = 0.05);
    let (_, a) = run(&s, &config(Mode::Unlabelled, &s));
    eprintln!("unlabelled 5% ghosts: {a:?}, ratio {:.4}", ratio(&a));
    assert!(a.recall.expect("recall") >= 0.995, "recall {:?}", a.recall);
    assert!(
        a.ghost_rate.expect("ghost rate") <= 0.005,
        "ghost rate {:?}",
        a.ghost_rate
    );
    assert!(ratio(&a) <= 1.05, "RMS / CRLB = {:.4}", ratio(&a));
}

#[test]
fn serial_and_parallel_outputs_are_identical() {
    let s = scene(24, 1.5, |c| c.noise.outlier_fraction = 0.02);
    for mode in [Mode::Labelled, Mode::Unlabelled] {
        let mut cfg = config(mode, &s);
        cfg.batch_frames = 100;
        cfg.unlabelled.chunk_frames = 32;
        cfg.parallel = false;
        let (serial, _) = run(&s, &cfg);
        cfg.parallel = true;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool");
        let (parallel, _) = pool.install(|| run(&s, &cfg));
        assert_eq!(serial, parallel, "{mode:?}");
    }
}

#[test]
fn the_frame_loop_streams_in_bounded_batches() {
    let s = scene(25, 0.5, |_| {});
    let template = s.frames[0].clone();
    let total = 3000_u32;
    let mut cfg = config(Mode::Unlabelled, &s);
    cfg.batch_frames = 200;
    let (mut read, mut written, mut ahead) = (0_u32, 0_u32, 0_u32);
    let read_ref = std::cell::Cell::new(0_u32);
    let _ = &mut read;
    let report = reconstruct_stream(
        &s.rig,
        &s.info,
        || {
            let n = read_ref.get();
            if n == total {
                return Ok::<_, std::convert::Infallible>(None);
            }
            read_ref.set(n + 1);
            let mut f = template.clone();
            f.frame = n;
            Ok(Some(f))
        },
        &cfg,
        |f, _| {
            assert_eq!(f.frame, written, "frames come out in order");
            written += 1;
            ahead = ahead.max(read_ref.get() - written);
            Ok(())
        },
    )
    .expect("runs");
    assert_eq!(report.frames, total as usize);
    assert_eq!(written, total);
    // At most one batch (rounded up to whole chunks) is held at once.
    assert!(ahead <= 256, "{ahead} frames held");
}
