//! Accuracy targets of reconstruction on seeded synthetic captures (issue 3; the χ² residual
//! gate and the σ estimate of "Tracking and labelling that hold on real takes", item 6), and
//! the frame loop's laws: streaming, and the same output serial or parallel.

// Helpers here panic on a broken setup, which is a test failure, as in the tests themselves.
#![allow(clippy::expect_used)]

mod common;

use calibration::Camera;
use capture_solver::reconstruct::labelled::{camera_map, PointFrame};
use capture_solver::reconstruct::metrics::{Accuracy, AccuracyAccumulator};
use capture_solver::reconstruct::pipeline::{
    reconstruct_stream, Mode, ReconstructConfig, ReconstructReport,
};
use capture_solver::reconstruct::triangulate::{
    triangulate_robust, Observation, TriangulationConfig,
};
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
    let (points, accuracy, _) = run_report(scene, config);
    (points, accuracy)
}

/// [`run`] with the run's report.
fn run_report(
    scene: &Scene,
    config: &ReconstructConfig,
) -> (Vec<PointFrame>, Accuracy, ReconstructReport) {
    let projectors = scene.rig.cameras.iter().map(Camera::projector).collect();
    let camera_of = camera_map(&scene.rig, &scene.info).expect("cameras match");
    let mut acc =
        AccuracyAccumulator::new(projectors, camera_of, scene.config.noise.centroid_sigma_px);
    let mut out = Vec::new();
    let mut frames = scene.frames.iter();
    let report = reconstruct_stream(
        &scene.rig,
        &scene.info,
        || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
        config,
        |f, p| {
            acc.add(f, &p, scene.truth_at(f.frame as usize));
            out.push(p);
            Ok(())
        },
    )
    .expect("reconstructs");
    (out, acc.finish(), report)
}

/// The default options in `mode` with σ not given: estimated from the take.
fn estimating(mode: Mode) -> ReconstructConfig {
    ReconstructConfig {
        mode,
        ..ReconstructConfig::default()
    }
}

/// RMS over the points of the 1-σ position uncertainty each reports, `sqrt(trace Σ)`, mm.
fn reported_sigma_mm(points: &[PointFrame]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for f in points {
        for i in 0..f.len() {
            sum += f.sigma_m(i).expect("covariance").powi(2);
            n += 1;
        }
    }
    (sum / n.max(1) as f64).sqrt() * 1e3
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

/// The targets of the χ² gate: at σ = 0.5 and 1.0 px (default scene: 5 % ghost centroids,
/// occlusion, dropouts), with σ estimated from the take as a user who does not give it gets,
/// RMS 3D error ≤ 1.03× the Cramér–Rao bound labelled and ≤ 1.05× unlabelled; the σ each
/// point reports agrees with its real error. The figures with σ given are printed beside.
#[test]
fn chi2_gate_reaches_the_bound_at_half_and_one_pixel_sigma() {
    for sigma in [0.5, 1.0] {
        let s = scene(31, 3.0, |c| c.noise.centroid_sigma_px = sigma);
        for (mode, limit) in [(Mode::Labelled, 1.03), (Mode::Unlabelled, 1.05)] {
            let (_, given) = run(&s, &config(mode, &s));
            let (points, a, report) = run_report(&s, &estimating(mode));
            let est = report.sigma_px_estimated().expect("estimated");
            let reported = reported_sigma_mm(&points);
            let rmse = a.rmse_mm.expect("rmse");
            eprintln!(
                "σ {sigma} px {mode:?}: RMS/CRLB {:.4} (σ given: {:.4}), σ estimated {est:.4} px \
                 ({:+.2} %), recall {:.5}, ghosts {:.5}, reported σ {reported:.4} mm / RMS \
                 {rmse:.4} mm = {:.4}",
                ratio(&a),
                ratio(&given),
                (est / sigma - 1.0) * 100.0,
                a.recall.expect("recall"),
                a.ghost_rate.expect("ghost rate"),
                reported / rmse,
            );
            assert!(
                ratio(&a) <= limit,
                "{mode:?} σ {sigma}: RMS / CRLB {:.4}",
                ratio(&a)
            );
            assert!(
                ratio(&given) <= limit,
                "{mode:?} σ {sigma} given: {:.4}",
                ratio(&given)
            );
            assert!(
                ratio(&a) >= 0.97,
                "{mode:?} σ {sigma}: RMS / CRLB {:.4}",
                ratio(&a)
            );
            assert!(
                a.recall.expect("recall") >= 0.999,
                "{mode:?} σ {sigma}: {a:?}"
            );
            assert!(
                a.ghost_rate.expect("ghost rate") <= 0.005,
                "{mode:?} σ {sigma}: {a:?}"
            );
            if mode == Mode::Labelled {
                // Every labelled point is matched, so the two RMS figures cover the same points.
                assert!(
                    (reported / rmse - 1.0).abs() <= 0.05,
                    "reported σ {reported} mm vs RMS {rmse} mm"
                );
            }
        }
    }
}

/// σ estimated from the take's first second within 10 % of the true centroid noise, in both
/// modes, from 0.3 to 2 px; and with 5 % gross outlier centroids.
#[test]
fn sigma_is_estimated_within_ten_percent() {
    let mut worst = 0.0_f64;
    for (sigma, outliers) in [(0.3, 0.0), (0.5, 0.0), (1.0, 0.0), (2.0, 0.0), (0.5, 0.05)] {
        let s = scene(32, 3.0, |c| {
            c.noise.centroid_sigma_px = sigma;
            c.noise.outlier_fraction = outliers;
        });
        for mode in [Mode::Labelled, Mode::Unlabelled] {
            let (_, a, report) = run_report(&s, &estimating(mode));
            let e = report.sigma_estimate.expect("estimated");
            let est = e.sigma_px.expect("enough residuals");
            let err = est / sigma - 1.0;
            worst = worst.max(err.abs());
            eprintln!(
                "σ {sigma} px, {:.0} % outliers, {mode:?}: estimated {est:.4} px ({:+.2} %) from \
                 {} frames, {} residuals, {} rounds; RMS/CRLB {:.4}",
                outliers * 100.0,
                err * 100.0,
                e.frames,
                e.residuals,
                e.iterations,
                ratio(&a)
            );
            assert_eq!(report.sigma_px, est);
            assert_eq!(
                e.frames, 128,
                "the leading second at 120 Hz, in whole chunks"
            );
            assert!(err.abs() <= 0.10, "{mode:?}: σ {sigma} estimated as {est}");
        }
    }
    eprintln!("largest σ estimate error {:.2} %", worst * 100.0);
}

/// The χ² quantile at probability 1e-3 of `dof` (1 to 9) degrees of freedom.
fn chi2_999(dof: usize) -> f64 {
    [
        10.83, 13.82, 16.27, 18.47, 20.52, 22.46, 24.32, 26.12, 27.88,
    ][dof - 1]
}

/// Whether leaving out one of the good views (not `bad`) leaves a set that a least-squares
/// fit finds consistent, `Σ|r|² / σ² ≤ χ²(2m − 3)` at 1e-3 for its `m` views: then the data
/// cannot tell the displaced view from that good one.
fn ambiguous(cams: &[calibration::Projector], obs: &[Observation], bad: usize, sigma: f64) -> bool {
    let plain = TriangulationConfig {
        centroid_sigma_px: sigma,
        gate_px: Some(1e9),
        ..TriangulationConfig::default()
    };
    (0..obs.len()).filter(|&k| k != bad).any(|k| {
        let rest: Vec<Observation> = (0..obs.len()).filter(|&i| i != k).map(|i| obs[i]).collect();
        triangulate_robust(cams, &rest, &plain).is_ok_and(|t| {
            let sum: f64 = t.residuals_px.iter().map(|r| r * r).sum();
            sum / (sigma * sigma) <= chi2_999(2 * rest.len() - 3)
        })
    })
}

/// A view displaced by 10 σ is still rejected by the χ² gate, at every σ: always with 5 views
/// or more; with 3 or 4 views (3 or 5 residual degrees of freedom) whenever the data can tell
/// it from the good views. When the displacement runs along an epipolar line, dropping a good
/// view instead may leave a set just as consistent ([`ambiguous`]); no test can choose then,
/// and those cases are counted.
#[test]
fn a_view_displaced_by_ten_sigma_is_rejected() {
    use rand::{Rng, SeedableRng};
    let s = scene(33, 0.1, |_| {});
    let cams: Vec<_> = s.rig.cameras.iter().map(Camera::projector).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let (mut tried, mut kept_all, mut few, mut unclear, mut unclear_kept) = (0, 0, 0, 0, 0);
    for sigma in [0.2, 0.5, 1.0, 2.0] {
        let normal = rand_distr::Normal::new(0.0, sigma).expect("normal");
        let cfg = TriangulationConfig {
            centroid_sigma_px: sigma,
            ..TriangulationConfig::default()
        };
        for _ in 0..300 {
            let p = glam::DVec3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(0.3..1.8),
            );
            let mut obs: Vec<Observation> = cams
                .iter()
                .enumerate()
                .filter_map(|(c, cam)| {
                    let px = cam.project_visible(p).ok()?;
                    let n = glam::DVec2::new(rng.sample(normal), rng.sample(normal));
                    Some(Observation {
                        camera: c,
                        px: px + n,
                    })
                })
                .collect();
            if obs.len() < 3 {
                continue;
            }
            // Few views are the hard case: a third of the points get exactly 3.
            let n = if rng.gen_bool(1.0 / 3.0) {
                3
            } else {
                rng.gen_range(3..=obs.len())
            };
            obs.truncate(n);
            let bad = rng.gen_range(0..n);
            let angle = rng.gen_range(0.0..std::f64::consts::TAU);
            obs[bad].px += glam::DVec2::new(angle.cos(), angle.sin()) * 10.0 * sigma;
            tried += 1;
            let result = triangulate_robust(&cams, &obs, &cfg);
            let kept_bad = result.as_ref().is_ok_and(|t| t.inliers.contains(&bad));
            if n <= 4 {
                few += 1;
                if ambiguous(&cams, &obs, bad, sigma) {
                    unclear += 1;
                    unclear_kept += usize::from(kept_bad);
                    continue;
                }
            }
            let t = result.expect("a consistent majority triangulates");
            assert!(
                !kept_bad,
                "σ {sigma}, {n} views: the displaced view {bad} was kept ({:?})",
                t.inliers
            );
            if t.inliers.len() == n - 1 {
                kept_all += 1;
            }
        }
    }
    eprintln!(
        "{tried} points with a view displaced by 10 σ: every displaced view rejected where the \
         data tell it apart; {kept_all} kept every good view; of {few} with 3–4 views, {unclear} \
         ambiguous, {unclear_kept} of which kept the displaced view"
    );
    assert!(
        kept_all * 100 >= (tried - unclear) * 98,
        "{kept_all} of {tried}"
    );
}

/// An explicit pixel gate (the field `gate_px`, as old configs give it) replaces the χ²
/// test: at σ = 0.5 px a 1 px gate drops good views that the χ² gate keeps.
#[test]
fn an_explicit_pixel_gate_is_honoured() {
    let s = scene(34, 1.0, |c| c.noise.centroid_sigma_px = 0.5);
    let chi2 = config(Mode::Labelled, &s);
    let mut fixed = chi2;
    fixed.triangulation.gate_px = Some(1.0);
    let (p_chi2, a_chi2, r_chi2) = run_report(&s, &chi2);
    let (p_fixed, a_fixed, r_fixed) = run_report(&s, &fixed);
    let dropped = |r: &ReconstructReport| r.labelled.as_ref().expect("labelled").outlier_views;
    let understated =
        |p: &[PointFrame], a: &Accuracy| reported_sigma_mm(p) / a.rmse_mm.expect("rmse");
    eprintln!(
        "σ 0.5 px labelled: χ² gate {} views dropped, RMS/CRLB {:.4}, reported σ / RMS {:.4}; \
         1 px gate {} dropped, {:.4}, {:.4}",
        dropped(&r_chi2),
        ratio(&a_chi2),
        understated(&p_chi2, &a_chi2),
        dropped(&r_fixed),
        ratio(&a_fixed),
        understated(&p_fixed, &a_fixed),
    );
    assert!(dropped(&r_fixed) > 10 * dropped(&r_chi2).max(1));
    // A process.toml of before the χ² gate reads as that explicit gate.
    let old: TriangulationConfig =
        toml::from_str("gate_px = 1.0\ncentroid_sigma_px = 0.5").expect("an old config parses");
    assert_eq!(old.gate_px, Some(1.0));
    assert_eq!(old.gate_radius_px(), 1.0);
}

/// With σ estimated, the output is the same serial or parallel and whatever the batch size
/// (the estimate is made on the same leading frames and then fixed).
#[test]
fn estimated_sigma_output_is_deterministic() {
    let s = scene(35, 2.5, |c| {
        c.noise.centroid_sigma_px = 0.7;
        c.noise.outlier_fraction = 0.02;
    });
    for mode in [Mode::Labelled, Mode::Unlabelled] {
        let mut cfg = estimating(mode);
        cfg.parallel = false;
        let (serial, _, r_serial) = run_report(&s, &cfg);
        cfg.parallel = true;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool");
        let (parallel, _, r_parallel) = pool.install(|| run_report(&s, &cfg));
        assert_eq!(serial, parallel, "{mode:?}");
        assert_eq!(r_serial, r_parallel, "{mode:?}");
        for batch in [1, 7, 5000] {
            cfg.batch_frames = batch;
            let (again, _, r) = run_report(&s, &cfg);
            assert_eq!(again, serial, "{mode:?}, batches of {batch}");
            assert_eq!(r.sigma_estimate, r_serial.sigma_estimate);
        }
        // Given the estimate as σ, a run reproduces the estimating run's points.
        let est = r_serial.sigma_px;
        let (given, _, _) = run_report(&s, &estimating(mode).with_sigma(est));
        assert_eq!(given, serial, "{mode:?}");
    }
}

/// A take too short or too empty for an estimate falls back to `fallback_sigma_px` and says so.
#[test]
fn a_take_without_enough_residuals_falls_back() {
    let s = scene(36, 0.05, |_| {});
    let mut cfg = estimating(Mode::Labelled);
    cfg.sigma_estimate.min_residuals = 1_000_000;
    let (points, _, report) = run_report(&s, &cfg);
    assert_eq!(points.len(), s.frames.len());
    let e = report.sigma_estimate.expect("an estimate was tried");
    assert_eq!(e.sigma_px, None);
    assert_eq!(e.frames, s.frames.len());
    assert_eq!(report.sigma_px, cfg.sigma_estimate.fallback_sigma_px);
    assert_eq!(report.sigma_px_estimated(), None);
}
