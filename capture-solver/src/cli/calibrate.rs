//! `capture-solver calibrate` and `capture-solver synth-wand`: rig calibration from a wand
//! wave (see `calibration::wand` for the method and the file formats), and the synthetic
//! wand takes that test it; plus the demo's calibration stage.
//!
//! ```text
//! capture-solver synth-wand [--config wand-scene.json] --out DIR
//!     writes DIR/{rig.json (true rig), intrinsics.json (rig handed to calibrate: names,
//!     image sizes, intrinsics; placeholder poses), wand.json (spec), wand.cst (wave),
//!     lframe.cst (static L-frame, when configured), floor.cst (wand on the floor, when
//!     configured), wand-scene.json (the config)}
//! capture-solver calibrate --wand wand.cst --wand-spec wand.json --intrinsics intrinsics.json
//!     [--lframe lframe.cst] [--floor floor.cst] [--truth rig.json]
//!     [--refine-intrinsics] [--refine-distortion] [--sigma-px 0.2]
//!     --out DIR
//! ```
//! `calibrate` writes `DIR/calibration-report.json` in every case, prints a per-camera table,
//! and writes `DIR/rig.json` unless the verdict is `failed`: a failed calibration exits
//! non-zero with its report and no rig, unless `--write-failed` asks for the rig anyway (it
//! then holds input poses for the cameras that failed).

use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calibration::wand::{self, BlobFrame, Calibration, Verdict, WandConfig, WandSpec};
use calibration::CameraRig;
use glam::DVec2;

use crate::io::report::{CalibrationSection, CameraCalibration};
use crate::io::{self, centroids, write_atomic, write_text_atomic};
use crate::synthetic::wand::{generate_wand, generate_wand_for_rig, WandScene, WandSceneConfig};
use crate::synthetic::Scene;
use crate::take::{CentroidFrame, TakeInfo};

/// Arguments of `calibrate`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  capture-solver synth-wand --out wand\n  capture-solver calibrate --wand wand/wand.cst --wand-spec wand/wand.json --intrinsics wand/intrinsics.json \\\n    --lframe wand/lframe.cst --truth wand/rig.json --out wand/calibrated"
)]
pub struct CalibrateArgs {
    /// The wand wave (centroid take, .cst).
    #[arg(long)]
    pub wand: PathBuf,
    /// The wand spec (wand.json).
    #[arg(long)]
    pub wand_spec: PathBuf,
    /// A rig.json with the cameras' names, image sizes, intrinsics (poses ignored).
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// A static L-frame take (.cst); sets origin and axes.
    #[arg(long)]
    pub lframe: Option<PathBuf>,
    /// A take of the wand lying on the floor (.cst); sets the floor plane.
    #[arg(long)]
    pub floor: Option<PathBuf>,
    /// The true rig, to measure the calibration's errors.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Refine focal lengths and principal points.
    #[arg(long)]
    pub refine_intrinsics: bool,
    /// Refine distortion (k1, k2, p1, p2).
    #[arg(long)]
    pub refine_distortion: bool,
    /// Expected centroid noise, pixels.
    #[arg(long, default_value_t = 0.2)]
    pub sigma_px: f64,
    /// Output folder (created with its parents): `rig.json` and `calibration-report.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Write rig.json even when the verdict is FAILED (by default a failed calibration writes
    /// its report only, so that no failed rig is taken for a calibrated one).
    #[arg(long)]
    pub write_failed: bool,
}

/// Arguments of `synth-wand`.
#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  capture-solver synth-wand --out wand")]
pub struct SynthWandArgs {
    /// Wand scene config (JSON); the default scene when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// Blob frames in rig camera order from centroid frames whose cameras are `take_cameras`.
pub fn blob_frames(
    frames: &[CentroidFrame],
    camera_of: &[usize],
    cameras: usize,
) -> Vec<BlobFrame> {
    frames
        .iter()
        .map(|f| {
            let mut per: Vec<Vec<DVec2>> = vec![Vec::new(); cameras];
            for (tc, rc) in camera_of.iter().enumerate() {
                if let Some(list) = per.get_mut(*rc) {
                    list.extend(f.camera(tc).iter().map(|c| DVec2::new(c.x_px, c.y_px)));
                }
            }
            BlobFrame::from_cameras(&per)
        })
        .collect()
}

fn read_take(path: &Path, rig: &CameraRig) -> Result<Vec<BlobFrame>> {
    let what = path.display().to_string();
    let file = std::fs::File::open(path).with_context(|| format!("opening {what}"))?;
    let (info, frames) = centroids::read_all(BufReader::new(file), &what)?;
    let camera_of = take_cameras(&info, rig, &what)?;
    Ok(blob_frames(&frames, &camera_of, rig.cameras.len()))
}

fn take_cameras(info: &TakeInfo, rig: &CameraRig, what: &str) -> Result<Vec<usize>> {
    info.cameras
        .iter()
        .map(|name| {
            rig.camera_index(name)
                .with_context(|| format!("{what}: camera {name:?} is not in the intrinsics rig"))
        })
        .collect()
}

/// Writes a wand scene's files into `out` (see the module doc).
pub fn write_wand_scene(out: &Path, scene: &WandScene) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_text_atomic(&out.join("rig.json"), &scene.rig.to_json())?;
    write_text_atomic(&out.join("intrinsics.json"), &scene.intrinsics.to_json())?;
    write_text_atomic(&out.join("wand.json"), &scene.spec.to_json())?;
    write_text_atomic(
        &out.join("wand-scene.json"),
        &(serde_json::to_string_pretty(&scene.config)? + "\n"),
    )?;
    let takes = [
        ("wand.cst", &scene.wave),
        ("lframe.cst", &scene.lframe),
        ("floor.cst", &scene.floor),
    ];
    for (name, frames) in takes {
        if frames.is_empty() {
            continue;
        }
        let mut info = scene.info.clone();
        info.frame_count = Some(frames.len() as u32);
        write_atomic(&out.join(name), |w| {
            let mut writer = centroids::CentroidWriter::new(w, &info)?;
            for f in frames {
                writer.write_frame(f)?;
            }
            writer.finish().map(|_| ())
        })?;
    }
    Ok(())
}

/// `synth-wand`.
pub fn synth_wand(args: &SynthWandArgs) -> Result<()> {
    let config: WandSceneConfig = match &args.config {
        Some(path) => serde_json::from_str(&io::read_text(path)?)
            .with_context(|| format!("{}: not a valid wand scene config", path.display()))?,
        None => WandSceneConfig::default(),
    };
    let scene = generate_wand(&config).context("generating the wand scene")?;
    write_wand_scene(&args.out, &scene)?;
    println!(
        "wrote {} wave frames, {} L-frame frames, {} floor frames, {} cameras to {}",
        scene.wave.len(),
        scene.lframe.len(),
        scene.floor.len(),
        scene.rig.cameras.len(),
        args.out.display()
    );
    Ok(())
}

/// Calibrates the rig of a wand scene from its takes (what `calibrate` does on files).
pub fn calibrate_scene(scene: &WandScene, config: &WandConfig) -> Result<Calibration> {
    let n = scene.intrinsics.cameras.len();
    let camera_of = take_cameras(&scene.info, &scene.intrinsics, "wand scene")?;
    let wave = blob_frames(&scene.wave, &camera_of, n);
    let lframe = blob_frames(&scene.lframe, &camera_of, n);
    let floor = blob_frames(&scene.floor, &camera_of, n);
    let mut cal = wand::calibrate(
        &scene.intrinsics,
        &scene.spec,
        &wave,
        (!lframe.is_empty()).then_some(&lframe[..]),
        (!floor.is_empty()).then_some(&floor[..]),
        config,
    )?;
    wand::compare_with_truth(&mut cal.report, &cal.rig, &scene.rig);
    Ok(cal)
}

fn verdict_str(v: Verdict) -> &'static str {
    match v {
        Verdict::Ok => "ok",
        Verdict::Warning => "warning",
        Verdict::Failed => "FAILED",
    }
}

fn print_report(cal: &Calibration) {
    let r = &cal.report;
    let f = |v: Option<f64>, d: usize| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.d$}"));
    println!(
        "calibration: {} ({} gauge), reprojection {} px RMS, wand length error {} mm, solver {} \
         after {} iterations, {:.2} s",
        verdict_str(r.verdict),
        r.gauge,
        f(r.reprojection_rms_px, 3),
        f(r.wand_length_error_mm, 3),
        r.solver.termination,
        r.solver.iterations,
        r.seconds
    );
    if let Some(t) = &r.truth {
        println!(
            "  vs truth ({} alignment): rotation {:.1} µrad RMS, centre {:.3} mm RMS; as \
             calibrated: {:.1} µrad, {:.3} mm",
            t.alignment,
            t.rotation_error_urad,
            t.center_error_mm,
            t.as_calibrated_rotation_error_urad,
            t.as_calibrated_center_error_mm
        );
    }
    println!(
        "  {:<10} {:>8} {:>8} {:>9} {:>9} {:>10}  verdict",
        "camera", "samples", "img px", "coverage", "world mm", "rot µrad"
    );
    for c in &r.cameras {
        println!(
            "  {:<10} {:>8} {:>8} {:>9.2} {:>9} {:>10}  {}{}",
            c.name,
            c.wand_samples,
            f(c.image_error_px, 3),
            c.coverage,
            f(c.world_error_mm, 3),
            f(c.rotation_error_urad, 1),
            verdict_str(c.verdict),
            if c.reasons.is_empty() {
                String::new()
            } else {
                format!(": {}", c.reasons.join("; "))
            }
        );
    }
    for reason in &r.reasons {
        println!("  - {reason}");
    }
}

/// `calibrate`.
pub fn run(args: &CalibrateArgs) -> Result<()> {
    let mut inputs: Vec<&Path> = vec![&args.wand, &args.wand_spec, &args.intrinsics];
    inputs.extend(args.lframe.as_deref());
    inputs.extend(args.floor.as_deref());
    inputs.extend(args.truth.as_deref());
    let rig_path = super::out_file(&args.out, "rig.json", &inputs)?;
    let report_path = super::out_file(&args.out, "calibration-report.json", &inputs)?;
    let initial = super::load_rig(&args.intrinsics)?;
    let mut spec = WandSpec::from_json(&io::read_text(&args.wand_spec)?)
        .with_context(|| format!("{}", args.wand_spec.display()))?;
    spec.source = Some(args.wand_spec.display().to_string());
    if !(args.sigma_px.is_finite() && args.sigma_px > 0.0) {
        bail!("--sigma-px must be positive, got {}", args.sigma_px);
    }
    let wave = read_take(&args.wand, &initial)?;
    let lframe = args
        .lframe
        .as_deref()
        .map(|p| read_take(p, &initial))
        .transpose()?;
    let floor = args
        .floor
        .as_deref()
        .map(|p| read_take(p, &initial))
        .transpose()?;
    let config = WandConfig {
        expected_sigma_px: args.sigma_px,
        refine_intrinsics: args.refine_intrinsics,
        refine_distortion: args.refine_distortion,
        ..WandConfig::default()
    };
    let bar = super::spinner("calibrating");
    let mut cal = wand::calibrate(
        &initial,
        &spec,
        &wave,
        lframe.as_deref(),
        floor.as_deref(),
        &config,
    )
    .with_context(|| format!("{}", args.wand.display()))?;
    bar.finish_and_clear();
    if let Some(t) = &args.truth {
        let truth = super::load_rig(t)?;
        wand::compare_with_truth(&mut cal.report, &cal.rig, &truth);
    }
    let failed = cal.report.verdict == Verdict::Failed;
    write_text_atomic(&report_path, &cal.report.to_json())?;
    print_report(&cal);
    if failed && !args.write_failed {
        println!(
            "wrote {} (no rig.json: the calibration failed)",
            report_path.display()
        );
    } else {
        write_text_atomic(&rig_path, &cal.rig.to_json())?;
        println!("wrote {}, {}", rig_path.display(), report_path.display());
    }
    if failed {
        bail!(
            "calibration failed (see {}{}): {}",
            report_path.display(),
            if args.write_failed {
                ""
            } else {
                "; no rig.json written, --write-failed writes it anyway"
            },
            cal.report.reasons.join("; ")
        );
    }
    Ok(())
}

/// The wand scene the demo calibrates its rig from: the scene's seed, rig and noise,
/// 2000 wave frames with an L-frame.
pub fn demo_wand_config(scene: &Scene) -> WandSceneConfig {
    WandSceneConfig {
        seed: scene.config.seed,
        rig: scene.config.rig.clone(),
        centroid_sigma_px: scene.config.noise.centroid_sigma_px,
        spurious_fraction: 0.05,
        ..WandSceneConfig::default()
    }
}

/// The demo's calibration stage: a synthetic wand wave of the scene's true rig, calibrated
/// with known intrinsics and an L-frame; returns the calibrated rig (to reconstruct with),
/// the report section against the true rig, and a one-line summary.
pub fn demo_stage(scene: &Scene) -> Result<(CameraRig, CalibrationSection, String)> {
    let wcfg = demo_wand_config(scene);
    let wscene = generate_wand_for_rig(&wcfg, &scene.rig).context("generating the wand wave")?;
    let config = WandConfig {
        expected_sigma_px: wcfg.centroid_sigma_px.max(0.05),
        ..WandConfig::default()
    };
    let cal = calibrate_scene(&wscene, &config)?;
    let r = &cal.report;
    if r.verdict == Verdict::Failed {
        bail!("demo calibration failed: {}", r.reasons.join("; "));
    }
    let section = CalibrationSection {
        reprojection_rms_px: r.reprojection_rms_px,
        rotation_error_urad: r.truth.as_ref().map(|t| t.rotation_error_urad),
        center_error_mm: r.truth.as_ref().map(|t| t.center_error_mm),
        wand_length_error_mm: r.wand_length_error_mm,
        per_camera: Some(
            r.cameras
                .iter()
                .map(|c| CameraCalibration {
                    name: c.name.clone(),
                    image_error_px: c.image_error_px,
                    world_error_mm: c.world_error_mm,
                })
                .collect(),
        ),
    };
    let f = |v: Option<f64>, d: usize| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.d$}"));
    let summary = format!(
        "{} frames: {} px, rot {} µrad, centre {} mm, wand {} mm",
        wscene.wave.len(),
        f(section.reprojection_rms_px, 3),
        f(section.rotation_error_urad, 1),
        f(section.center_error_mm, 3),
        f(section.wand_length_error_mm, 3),
    );
    Ok((cal.rig, section, summary))
}

/// Seconds of a full calibration (identification to gauge) of the default wand scene
/// (12 cameras, 2000 frames, L-frame) on a pool of `threads` threads, best of `repeats`;
/// with the frames and the camera-frame observations used.
pub fn bench_calibration(threads: usize, repeats: usize) -> Result<(f64, usize, usize)> {
    let scene = generate_wand(&WandSceneConfig::default()).context("generating the wand scene")?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    let mut best = f64::INFINITY;
    let mut observations = 0;
    for _ in 0..repeats.max(1) {
        let t = std::time::Instant::now();
        let cal = pool.install(|| calibrate_scene(&scene, &WandConfig::default()))?;
        best = best.min(t.elapsed().as_secs_f64());
        observations = cal.report.solver.observations;
    }
    Ok((best, scene.wave.len(), observations))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(config: &WandSceneConfig) -> (WandScene, Calibration) {
        let scene = generate_wand(config).expect("generates");
        let cal = calibrate_scene(&scene, &WandConfig::default()).expect("calibrates");
        (scene, cal)
    }

    #[test]
    fn twelve_cameras_2000_frames_meet_the_targets() {
        let (_, cal) = run(&WandSceneConfig::default());
        let r = &cal.report;
        let t = r.truth.as_ref().expect("truth");
        eprintln!("{}", r.to_json());
        assert_eq!(r.verdict, Verdict::Ok, "{:?}", r.reasons);
        assert!(
            t.rotation_error_urad <= 50.0,
            "rotation {}",
            t.rotation_error_urad
        );
        assert!(t.center_error_mm <= 0.2, "centre {}", t.center_error_mm);
        let wl = r.wand_length_error_mm.expect("length");
        assert!(wl.abs() <= 0.1, "wand length {wl}");
        let rms = r.reprojection_rms_px.expect("rms");
        assert!(rms <= 1.1 * 0.2, "reprojection {rms}");
        assert_eq!(r.solver.termination, "converged");
    }

    fn targets_hold(cal: &Calibration, skip: &[usize]) {
        let r = &cal.report;
        let t = r.truth.as_ref().expect("truth");
        assert!(
            t.rotation_error_urad <= 50.0,
            "rotation {}",
            t.rotation_error_urad
        );
        assert!(t.center_error_mm <= 0.2, "centre {}", t.center_error_mm);
        let wl = r.wand_length_error_mm.expect("length");
        assert!(wl.abs() <= 0.1, "wand length {wl}");
        for (i, c) in r.cameras.iter().enumerate() {
            if skip.contains(&i) {
                continue;
            }
            assert!(
                c.image_error_px.expect("rms") <= 1.1 * 0.2,
                "{} {:?}",
                c.name,
                c.image_error_px
            );
        }
    }

    #[test]
    fn ten_percent_spurious_blobs_are_rejected() {
        let (_, cal) = run(&WandSceneConfig {
            spurious_fraction: 0.1,
            ..WandSceneConfig::default()
        });
        assert_eq!(cal.report.verdict, Verdict::Ok, "{:?}", cal.report.reasons);
        let id = &cal.report.identification;
        assert!(
            id.identified as f64 > 0.9 * id.camera_frames as f64,
            "{id:?}"
        );
        targets_hold(&cal, &[]);
    }

    #[test]
    fn camera_seeing_the_wand_in_few_frames_is_still_calibrated() {
        let (_, cal) = run(&WandSceneConfig {
            visibility: vec![calibration_visibility(3, 0.03)],
            ..WandSceneConfig::default()
        });
        let cam = &cal.report.cameras[3];
        assert!(
            cam.wand_samples < 100 && cam.wand_samples >= 30,
            "{}",
            cam.wand_samples
        );
        assert_ne!(cam.verdict, Verdict::Failed, "{:?}", cam.reasons);
        assert!(cam.rotation_error_urad.expect("truth") < 200.0, "{cam:?}");
        assert!(cam.world_error_mm.expect("truth") < 1.0, "{cam:?}");
        targets_hold(&cal, &[]);
    }

    fn calibration_visibility(
        camera: usize,
        fraction: f64,
    ) -> crate::synthetic::wand::CameraVisibility {
        crate::synthetic::wand::CameraVisibility { camera, fraction }
    }

    #[test]
    fn bumped_camera_is_flagged_not_averaged() {
        let (_, cal) = run(&WandSceneConfig {
            bump: Some(crate::synthetic::wand::Bump {
                camera: 5,
                at_frame: 1000,
                rotation_mrad: 2.0,
                translation_mm: 2.0,
            }),
            ..WandSceneConfig::default()
        });
        let r = &cal.report;
        assert_eq!(r.verdict, Verdict::Failed);
        let cam = &r.cameras[5];
        assert_eq!(cam.verdict, Verdict::Failed);
        assert!(
            cam.reasons
                .iter()
                .any(|x| x.contains("moved during the take")),
            "{:?}",
            cam.reasons
        );
        let bump = cam.bump.as_ref().expect("bump");
        assert!((bump.rotation_mrad - 2.0).abs() < 0.3, "{bump:?}");
        for (i, c) in r.cameras.iter().enumerate() {
            if i != 5 {
                assert!(
                    !c.bump.as_ref().is_some_and(|b| b.bumped),
                    "{} {:?}",
                    c.name,
                    c.bump
                );
            }
        }
    }

    #[test]
    fn camera_without_wand_samples_fails_with_that_reason() {
        let (_, cal) = run(&WandSceneConfig {
            frames: 600,
            visibility: vec![calibration_visibility(2, 0.0)],
            ..WandSceneConfig::default()
        });
        let r = &cal.report;
        assert_eq!(r.verdict, Verdict::Failed);
        assert!(
            r.cameras[2]
                .reasons
                .iter()
                .any(|x| x.contains("no wand samples")),
            "{:?}",
            r.cameras[2]
        );
        for (i, c) in r.cameras.iter().enumerate() {
            if i != 2 {
                assert_ne!(c.verdict, Verdict::Failed, "{} {:?}", c.name, c.reasons);
            }
        }
    }

    #[test]
    fn wand_spec_that_does_not_match_the_blobs_says_so() {
        let scene = generate_wand(&WandSceneConfig {
            frames: 400,
            ..WandSceneConfig::default()
        })
        .expect("generates");
        for markers in [vec![0.0, 0.1, 0.5], vec![0.0, 0.08, 0.2, 0.35, 0.5]] {
            let mut wrong = scene.clone();
            wrong.spec.markers_m = markers.clone();
            let cal = calibrate_scene(&wrong, &WandConfig::default()).expect("runs");
            assert_eq!(cal.report.verdict, Verdict::Failed, "{markers:?}");
            assert!(
                cal.report
                    .reasons
                    .iter()
                    .any(|x| x.contains("does not match the blobs")),
                "{:?}",
                cal.report.reasons
            );
        }
    }

    #[test]
    fn a_wand_spec_of_the_wrong_length_is_named_with_its_measured_length() {
        let scene = generate_wand(&WandSceneConfig {
            frames: 400,
            ..WandSceneConfig::default()
        })
        .expect("generates");
        assert!(scene.spec.lframe_markers_m.is_some(), "an L-frame scene");
        for k in [1.1, 0.9, 1.0] {
            let mut wrong = scene.clone();
            wrong.spec.markers_m = scene.spec.markers_m.iter().map(|m| m * k).collect();
            let cal = calibrate_scene(&wrong, &WandConfig::default()).expect("runs");
            let r = &cal.report;
            let reason = r
                .reasons
                .iter()
                .find(|x| x.contains("the wand's measured length"));
            eprintln!("spec × {k}: {:?}: {:?}", r.verdict, r.reasons);
            if k == 1.0 {
                assert!(reason.is_none(), "{:?}", r.reasons);
                assert_ne!(r.verdict, Verdict::Failed, "{:?}", r.reasons);
                continue;
            }
            let reason = reason.unwrap_or_else(|| panic!("spec × {k}: {:?}", r.reasons));
            assert_eq!(r.verdict, Verdict::Failed);
            let spec_mm = scene.spec.length_m() * k * 1e3;
            let true_mm = scene.spec.length_m() * 1e3;
            assert!(
                reason.contains(&format!("{:.3}× its spec", 1.0 / k))
                    && reason.contains(&format!("({spec_mm:.1} mm in the wand spec"))
                    && reason.contains("check markers_m in the wand spec"),
                "{reason}"
            );
            // The measured length is the true wand's, to a millimetre.
            let measured: f64 = reason
                .split(" mm measured against the L-frame")
                .next()
                .and_then(|head| head.rsplit(' ').next())
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{reason}"));
            assert!(
                (measured - true_mm).abs() < 1.0,
                "{measured} vs {true_mm}: {reason}"
            );
            // Not blamed on the L-frame.
            assert!(
                !r.reasons.iter().any(|x| x.contains("fourth marker")),
                "{:?}",
                r.reasons
            );
        }
    }

    #[test]
    fn wand_that_never_rotates_is_a_degenerate_wave() {
        let (_, cal) = run(&WandSceneConfig {
            frames: 600,
            rotate: false,
            ..WandSceneConfig::default()
        });
        assert_eq!(cal.report.verdict, Verdict::Failed);
        assert!(
            cal.report
                .reasons
                .iter()
                .any(|x| x.contains("never rotated")),
            "{:?}",
            cal.report.reasons
        );
    }

    #[test]
    fn floor_take_sets_the_floor_plane() {
        let (scene, cal) = run(&WandSceneConfig {
            frames: 800,
            lframe_markers_m: None,
            floor_frames: 100,
            ..WandSceneConfig::default()
        });
        assert_eq!(cal.report.gauge, "floor");
        for (a, b) in cal.rig.cameras.iter().zip(&scene.rig.cameras) {
            let dz = a.center_in_world().z - b.center_in_world().z;
            assert!(dz.abs() < 0.003, "{}: height off by {dz} m", a.name);
        }
    }

    #[test]
    fn lframe_sets_origin_and_axes() {
        let (_, cal) = run(&WandSceneConfig {
            frames: 800,
            ..WandSceneConfig::default()
        });
        let t = cal.report.truth.as_ref().expect("truth");
        assert_eq!(cal.report.gauge, "lframe");
        assert!(t.as_calibrated_rotation_error_urad < 300.0, "{t:?}");
        assert!(t.as_calibrated_center_error_mm < 1.5, "{t:?}");
    }

    #[test]
    fn approximate_intrinsics_are_refined() {
        let scene = generate_wand(&WandSceneConfig {
            approximate_intrinsics: Some(crate::synthetic::wand::IntrinsicsError {
                focal_fraction: 0.01,
                principal_px: 4.0,
                zero_distortion: true,
            }),
            ..WandSceneConfig::default()
        })
        .expect("generates");
        let config = WandConfig {
            refine_intrinsics: true,
            refine_distortion: true,
            ..WandConfig::default()
        };
        let cal = calibrate_scene(&scene, &config).expect("calibrates");
        let r = &cal.report;
        assert_ne!(r.verdict, Verdict::Failed, "{:?}", r.reasons);
        assert!(
            r.reprojection_rms_px.expect("rms") <= 1.1 * 0.2,
            "{:?}",
            r.reprojection_rms_px
        );
        // Focal lengths come back to 0.2 %; the principal point trades against the
        // rotation (both move the image alike), so it and the rotation are looser.
        for (a, b) in cal.rig.cameras.iter().zip(&scene.rig.cameras) {
            let (ia, ib) = (a.intrinsics, b.intrinsics);
            assert!((ia.fx / ib.fx - 1.0).abs() < 2e-3, "{} {ia:?}", a.name);
            assert!(
                (ia.cx - ib.cx).abs() < 1.5 && (ia.cy - ib.cy).abs() < 1.5,
                "{} {ia:?}",
                a.name
            );
        }
        let t = r.truth.as_ref().expect("truth");
        assert!(
            t.rotation_error_urad < 1000.0 && t.center_error_mm < 1.5,
            "{t:?}"
        );
    }

    #[test]
    fn five_marker_wand_meets_the_targets() {
        let (_, cal) = run(&WandSceneConfig {
            wand_markers_m: vec![0.0, 0.08, 0.2, 0.35, 0.5],
            spurious_fraction: 0.1,
            ..WandSceneConfig::default()
        });
        assert_eq!(cal.report.verdict, Verdict::Ok, "{:?}", cal.report.reasons);
        targets_hold(&cal, &[]);
    }

    #[test]
    fn same_input_same_rig_any_thread_count() {
        let scene = generate_wand(&WandSceneConfig {
            frames: 300,
            spurious_fraction: 0.1,
            ..WandSceneConfig::default()
        })
        .expect("generates");
        let a = calibrate_scene(&scene, &WandConfig::default()).expect("calibrates");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("pool");
        let b = pool
            .install(|| calibrate_scene(&scene, &WandConfig::default()))
            .expect("calibrates");
        assert_eq!(a.rig, b.rig);
    }

    #[test]
    fn reconstruction_with_the_self_calibrated_rig_is_near_the_bound() {
        use crate::reconstruct::labelled::camera_map;
        use crate::reconstruct::metrics::AccuracyAccumulator;
        use crate::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
        let cfg = crate::synthetic::SceneConfig {
            duration_secs: 2.0,
            ..crate::synthetic::SceneConfig::default()
        };
        let scene = crate::synthetic::generate(&cfg, None).expect("generates");
        let (rig, section, _) = demo_stage(&scene).expect("calibrates");
        assert!(
            section.rotation_error_urad.expect("truth") <= 50.0,
            "{section:?}"
        );
        let projectors: Vec<_> = scene
            .rig
            .cameras
            .iter()
            .map(calibration::Camera::projector)
            .collect();
        let camera_of = camera_map(&scene.rig, &scene.info).expect("map");
        let mut acc = AccuracyAccumulator::new(projectors, camera_of, cfg.noise.centroid_sigma_px);
        let config = ReconstructConfig {
            mode: Mode::Labelled,
            ..ReconstructConfig::default()
        }
        .with_sigma(cfg.noise.centroid_sigma_px);
        let mut frames = scene.frames.iter();
        reconstruct_stream(
            &rig,
            &scene.info,
            || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
            &config,
            |f, p| {
                acc.add(f, &p, scene.truth_at(f.frame as usize));
                Ok(())
            },
        )
        .expect("reconstructs");
        let a = acc.finish();
        let (rmse, crlb) = (a.rmse_mm.expect("rmse"), a.crlb_mm.expect("crlb"));
        eprintln!("self-calibrated rig: RMS {rmse} mm, CRLB of the true rig {crlb} mm");
        assert!(rmse <= 1.4 * crlb, "RMS {rmse} mm vs CRLB {crlb} mm");
    }

    #[test]
    fn cameras_that_never_see_the_wand_together_are_chained() {
        let (scene, cal) = run(&WandSceneConfig {
            sector_half_angle_deg: Some(70.0),
            ..WandSceneConfig::default()
        });
        // Opposite cameras share no frame.
        let shared = scene
            .wave
            .iter()
            .filter(|f| f.camera(0).len() >= 3 && f.camera(6).len() >= 3)
            .count();
        assert_eq!(shared, 0);
        let r = &cal.report;
        assert_ne!(r.verdict, Verdict::Failed, "{:?}", r.reasons);
        let t = r.truth.as_ref().expect("truth");
        eprintln!("sector visibility: {t:?}");
        assert!(
            t.rotation_error_urad <= 100.0 && t.center_error_mm <= 0.5,
            "{t:?}"
        );
    }

    #[test]
    fn cli_writes_rig_and_report_and_names_bad_files() {
        let dir = std::env::temp_dir().join(format!("calib-cli-{}", std::process::id()));
        let scene = generate_wand(&WandSceneConfig {
            frames: 300,
            ..WandSceneConfig::default()
        })
        .expect("generates");
        write_wand_scene(&dir, &scene).expect("writes");
        let args = |spec: &str| CalibrateArgs {
            wand: dir.join("wand.cst"),
            wand_spec: dir.join(spec),
            intrinsics: dir.join("intrinsics.json"),
            lframe: Some(dir.join("lframe.cst")),
            floor: None,
            truth: Some(dir.join("rig.json")),
            refine_intrinsics: false,
            refine_distortion: false,
            sigma_px: 0.2,
            out: dir.join("out"),
            write_failed: false,
        };
        super::run(&args("wand.json")).expect("calibrates");
        let rig =
            CameraRig::from_json(&std::fs::read_to_string(dir.join("out/rig.json")).expect("rig"))
                .expect("valid rig");
        assert_eq!(rig.cameras.len(), 12);
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("out/calibration-report.json")).expect("report"),
        )
        .expect("json");
        assert_eq!(report["schema"], "capture-solver/calibration-report/v1");
        assert!(
            report["truth"]["rotation_error_urad"]
                .as_f64()
                .expect("truth")
                < 100.0
        );
        std::fs::write(
            dir.join("bad.json"),
            "{\"schema\": \"capture-solver/wand/v1\", \"markers_m\": [0, 0.5]}",
        )
        .expect("writes");
        let e = format!("{:#}", super::run(&args("bad.json")).expect_err("bad spec"));
        assert!(e.contains("bad.json") && e.contains("markers_m"), "{e}");
        // A wand spec 10 % too long fails the calibration: the report is written, the rig
        // only with --write-failed.
        let mut long = scene.spec.clone();
        for m in &mut long.markers_m {
            *m *= 1.1;
        }
        std::fs::write(dir.join("long.json"), long.to_json()).expect("writes");
        let failed = CalibrateArgs {
            out: dir.join("failed"),
            ..args("long.json")
        };
        let e = format!("{:#}", super::run(&failed).expect_err("fails"));
        assert!(e.contains("no rig.json written"), "{e}");
        assert!(dir.join("failed/calibration-report.json").is_file());
        assert!(
            !dir.join("failed/rig.json").exists(),
            "a failed rig was written"
        );
        let forced = CalibrateArgs {
            write_failed: true,
            ..failed
        };
        super::run(&forced).expect_err("still fails");
        assert!(
            dir.join("failed/rig.json").is_file(),
            "--write-failed wrote no rig"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
