//! `capture-solver osim`: OpenSim models and their inverse kinematics.
//!
//! `osim ik --setup Setup_IK.xml [--model M.osim] [--markers TAKE.trc|.c3d] --out DIR` runs
//! OpenSim's IK setup with our solver and writes what OpenSim's tool writes — the `.mot`
//! named by `output_motion_file` and `<name>_ik_marker_errors.sto` — plus
//! `<name>_ik_summary.json` (frames, timing per frame — the best wall time of `--repeats`
//! solves and, with one thread, the thread's mean on-CPU time — iterations, frames at the
//! iteration cap, cold restarts). `osim import --model M.osim --out DIR` writes `skeleton.json`.
//! `osim scale --setup Setup_Scale.xml [--model M.osim] [--markers static.trc] --out DIR` runs
//! OpenSim's scale setup ([`crate::io::osim::scale`]): writes the scale factors as OpenSim's
//! `ScaleSet` (`output_scale_file`), the placed markers as a `MarkerSet`
//! (`output_marker_file`), the scaled model as `<name>_skeleton.json` and
//! `<name>_scale_summary.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Subcommand;
use serde::Serialize;

use super::out_file;
use crate::io::osim::read_osim;
use crate::io::osim::scale::{
    read_marker_set, read_scale_setup, scale_model, with_marker_set, write_marker_set,
    write_scale_set,
};
use crate::io::osim::setup::{
    coordinate_targets, read_ik_setup, tracked_skeleton, write_ik_mot, write_marker_errors_sto,
    MarkerErrors,
};
use crate::io::{self, c3d, trc, write_text_atomic};
use crate::skeleton::ik::{solve_take, IkConfig, MarkerTake, SkeletonTake, Termination};

/// `osim` subcommands.
#[derive(Debug, Subcommand)]
pub enum OsimCommand {
    /// Runs an OpenSim IK setup (Setup_IK.xml); writes the `.mot`, `_ik_marker_errors.sto`
    /// and `_ik_summary.json` as OpenSim names them. Paths inside the setup are relative to
    /// it; `--model` and `--markers` override them.
    #[command(
        after_help = "Example:\n  capture-solver osim ik --setup ../shared/data/opensim-gait2354/subject01_Setup_IK.xml \\\n    --model ../shared/data/opensim-gait2354/OutputReference/subject01_simbody.osim --out ik-out"
    )]
    Ik {
        /// The IK setup (an `<InverseKinematicsTool>` XML file).
        #[arg(long)]
        setup: PathBuf,
        /// The model instead of the setup's `model_file`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// The marker take (.trc or .c3d) instead of the setup's `marker_file`.
        #[arg(long)]
        markers: Option<PathBuf>,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (0: all cores). Timing per frame is per core with 1.
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Solve the take this many times and report the fastest (timing only; the outputs
        /// are the same every time).
        #[arg(long, default_value_t = 1)]
        repeats: usize,
    },
    /// Runs an OpenSim scale setup (Setup_Scale.xml): measurement and manual scale factors,
    /// then marker placement on the static trial; writes the scale set, the marker set, the
    /// scaled model as skeleton.json and a summary. Paths inside the setup are relative to
    /// it; `--model` and `--markers` override the generic model and the static trial.
    #[command(
        after_help = "Example:\n  capture-solver osim scale --setup ../shared/data/opensim-gait2354/subject01_Setup_Scale.xml \\\n    --model ../shared/data/opensim-gait2354/gait2354_simbody_generic.osim --out scale-out"
    )]
    Scale {
        /// The scale setup (a `<ScaleTool>` XML file).
        #[arg(long)]
        setup: PathBuf,
        /// The generic model instead of the setup's `model_file`.
        #[arg(long)]
        model: Option<PathBuf>,
        /// The static trial (.trc or .c3d) instead of the setup's `marker_file`.
        #[arg(long)]
        markers: Option<PathBuf>,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
    /// Imports an OpenSim model; writes `skeleton.json` and lists what was not used.
    #[command(
        after_help = "Example:\n  capture-solver osim import --model ../shared/data/opensim-gait2354/OutputReference/subject01_simbody.osim --out gait2354"
    )]
    Import {
        /// The `.osim` model.
        #[arg(long)]
        model: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs an `osim` subcommand.
pub fn run(command: OsimCommand) -> Result<()> {
    match command {
        OsimCommand::Ik {
            setup,
            model,
            markers,
            out,
            threads,
            repeats,
        } => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .context("building the thread pool")?;
            pool.install(|| ik(&setup, model.as_deref(), markers.as_deref(), &out, repeats))
        }
        OsimCommand::Scale {
            setup,
            model,
            markers,
            out,
        } => scale(&setup, model.as_deref(), markers.as_deref(), &out),
        OsimCommand::Import { model, out } => {
            let path = out_file(&out, "skeleton.json", &[&model])?;
            let m = read_osim(&model)?;
            for w in &m.warnings {
                eprintln!("warning: {}: {w}", model.display());
            }
            write_text_atomic(&path, &m.skeleton.to_json())?;
            println!(
                "{}: {} bodies, {} coordinates, {} markers; wrote {}",
                m.name,
                m.skeleton.segments.len() - 1,
                m.coordinates.len(),
                m.skeleton.markers.len(),
                path.display()
            );
            Ok(())
        }
    }
}

/// Marker samples with their times, Z-up world, metres.
struct Samples {
    names: Vec<String>,
    rate_hz: f64,
    time_s: Vec<f64>,
    positions_m: Vec<Option<glam::DVec3>>,
}

/// Nanoseconds the calling thread has run on a CPU (Linux `/proc/thread-self/schedstat`).
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn read_markers(path: &Path) -> Result<Samples> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "trc" => {
            let text = io::read_text(path)?;
            let t = trc::parse_trc(&text, &path.display().to_string())?;
            let n = t.num_markers();
            let positions_m = (0..t.num_frames())
                .flat_map(|f| (0..n).map(move |m| (f, m)))
                .map(|(f, m)| t.at_zup(f, m))
                .collect();
            Ok(Samples {
                names: t.marker_names.clone(),
                rate_hz: t.rate_hz,
                time_s: t.times_secs.clone(),
                positions_m,
            })
        }
        "c3d" => {
            let file = c3d::read_c3d(path)?;
            let up = c3d::UpAxis::from_parameters(&file.parameters).unwrap_or(c3d::UpAxis::Z);
            let m = file
                .markers(up)
                .with_context(|| format!("{}", path.display()))?;
            let first = f64::from(m.first_frame.saturating_sub(1));
            Ok(Samples {
                time_s: (0..m.frames)
                    .map(|f| (first + f as f64) / m.rate_hz)
                    .collect(),
                names: m.labels,
                rate_hz: m.rate_hz,
                positions_m: m.positions_m,
            })
        }
        other => bail!(
            "{}: unknown marker file type {other:?} (expected .trc or .c3d)",
            path.display()
        ),
    }
}

#[derive(Serialize)]
struct Summary {
    schema: &'static str,
    model: String,
    frames: usize,
    coordinates: usize,
    markers_tracked: usize,
    threads: usize,
    seconds_total: f64,
    us_per_frame: f64,
    cpu_us_per_frame: Option<f64>,
    iterations_mean: f64,
    frames_at_iteration_cap: usize,
    cold_starts: usize,
    marker_rms_median_mm: Option<f64>,
    accuracy_setting: Option<f64>,
    warnings: Vec<String>,
}

fn ik(
    setup_path: &Path,
    model: Option<&Path>,
    markers: Option<&Path>,
    out: &Path,
    repeats: usize,
) -> Result<()> {
    let setup = read_ik_setup(setup_path)?;
    let model_path = model
        .map(Path::to_path_buf)
        .or_else(|| setup.model_file.clone())
        .with_context(|| format!("{}: no <model_file>; pass --model", setup_path.display()))?;
    let marker_path = markers
        .map(Path::to_path_buf)
        .or_else(|| setup.marker_file.clone())
        .with_context(|| format!("{}: no <marker_file>; pass --markers", setup_path.display()))?;
    let inputs: [&Path; 3] = [setup_path, &model_path, &marker_path];
    let mot_path = out_file(out, &setup.motion_file_name(), &inputs)?;
    let sto_path = out_file(out, &setup.marker_errors_file_name(), &inputs)?;
    let summary_path = out_file(out, &format!("{}_ik_summary.json", setup.name), &inputs)?;
    let model = read_osim(&model_path)?;
    let samples = read_markers(&marker_path)?;
    let mut warnings: Vec<String> = model
        .warnings
        .iter()
        .map(|w| format!("{}: {w}", model_path.display()))
        .chain(
            setup
                .warnings
                .iter()
                .map(|w| format!("{}: {w}", setup_path.display())),
        )
        .collect();
    for t in &setup.marker_tasks {
        if t.apply && model.skeleton.marker(&t.name).is_none() {
            warnings.push(format!(
                "marker task {:?}: no such marker in the model",
                t.name
            ));
        }
    }
    let (skeleton, columns, missing) =
        tracked_skeleton(&model, &setup, &samples.names).context("the tracked markers")?;
    for name in missing {
        warnings.push(format!(
            "marker {name:?}: tracked by the setup but not in {}",
            marker_path.display()
        ));
    }
    let coordinate_tasks = coordinate_targets(&setup, &model).map_err(|name| {
        anyhow::anyhow!(
            "{}: coordinate task {name:?}: the model has no such coordinate",
            setup_path.display()
        )
    })?;
    // Frames within the time range (with a tolerance for times printed to a few digits).
    let eps = 1e-6;
    let frames: Vec<usize> = (0..samples.time_s.len())
        .filter(|&f| {
            setup
                .time_range_s
                .is_none_or(|(a, b)| samples.time_s[f] >= a - eps && samples.time_s[f] <= b + eps)
        })
        .collect();
    if frames.is_empty() {
        bail!(
            "{}: no frame of {} lies in the time range {:?}",
            setup_path.display(),
            marker_path.display(),
            setup.time_range_s
        );
    }
    let n_names = samples.names.len();
    let all = &samples.positions_m;
    let columns_ref = &columns;
    let positions: Vec<_> = frames
        .iter()
        .flat_map(|&f| {
            columns_ref
                .iter()
                .map(move |&c| all.get(f * n_names + c).copied().flatten())
        })
        .collect();
    let take = MarkerTake::measured(columns.len(), samples.rate_hz, positions);
    let config = IkConfig {
        max_iterations: 100,
        coordinate_tasks,
        ..IkConfig::default()
    };
    let mut best = f64::INFINITY;
    let mut solved: Option<SkeletonTake> = None;
    let cpu0 = thread_cpu_ns();
    for _ in 0..repeats.max(1) {
        let t0 = Instant::now();
        let s = solve_take(&skeleton, &take, &config);
        best = best.min(t0.elapsed().as_secs_f64());
        solved = Some(s);
    }
    // On-CPU time of this (the only) worker thread: what a frame costs a core, whatever
    // else the machine is running.
    let cpu_ns = match (cpu0, thread_cpu_ns(), rayon::current_num_threads()) {
        (Some(a), Some(b), 1) => Some(b.saturating_sub(a)),
        _ => None,
    };
    let Some(solved) = solved else {
        bail!("no solve ran");
    };
    let time_s: Vec<f64> = frames.iter().map(|&f| samples.time_s[f]).collect();
    // The model's coordinate layout is the tracked skeleton's (same segments).
    let mot = write_ik_mot(&model, &time_s, &solved.coordinates);
    let errors: Vec<MarkerErrors> = solved
        .reports
        .iter()
        .map(|r| {
            let rms = r.rms_m.unwrap_or(0.0);
            MarkerErrors {
                total_squared_m2: rms * rms * r.markers_used as f64,
                rms_m: rms,
                max_m: r.max_m.unwrap_or(0.0),
            }
        })
        .collect();
    let sto = write_marker_errors_sto(&time_s, &errors);
    write_text_atomic(&mot_path, &mot)?;
    write_text_atomic(&sto_path, &sto)?;
    let mut rms: Vec<f64> = solved.reports.iter().filter_map(|r| r.rms_m).collect();
    rms.sort_by(f64::total_cmp);
    let median = rms.get(rms.len() / 2).map(|v| v * 1e3);
    let n = solved.frame_count();
    let summary = Summary {
        schema: "capture-solver/osim-ik-summary/v1",
        model: model.name.clone(),
        frames: n,
        coordinates: model.coordinates.len(),
        markers_tracked: skeleton.markers.len(),
        threads: rayon::current_num_threads(),
        seconds_total: best,
        us_per_frame: best / n.max(1) as f64 * 1e6,
        cpu_us_per_frame: cpu_ns.map(|ns| ns as f64 * 1e-3 / (n.max(1) * repeats.max(1)) as f64),
        iterations_mean: solved
            .reports
            .iter()
            .map(|r| r.iterations as f64)
            .sum::<f64>()
            / n.max(1) as f64,
        frames_at_iteration_cap: solved
            .reports
            .iter()
            .filter(|r| r.termination == Termination::MaxIterations)
            .count(),
        cold_starts: solved.reports.iter().filter(|r| r.cold_start).count(),
        marker_rms_median_mm: median,
        accuracy_setting: setup.accuracy,
        warnings: warnings.clone(),
    };
    let json = serde_json::to_string_pretty(&summary).context("summary JSON")? + "\n";
    write_text_atomic(&summary_path, &json)?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    let cpu = summary
        .cpu_us_per_frame
        .map_or_else(String::new, |c| format!(" ({c:.1} µs on the CPU)"));
    println!(
        "{}: {n} frames, {} coordinates, {} markers; {:.1} µs per frame on {} thread(s){cpu}; \
         median marker RMS {:.2} mm",
        model.name,
        model.coordinates.len(),
        skeleton.markers.len(),
        summary.us_per_frame,
        summary.threads,
        median.unwrap_or(f64::NAN)
    );
    println!("wrote {}", mot_path.display());
    println!("wrote {}", sto_path.display());
    println!("wrote {}", summary_path.display());
    Ok(())
}

#[derive(Serialize)]
struct ScaleSummary {
    schema: &'static str,
    subject: String,
    model: String,
    scale_factors: Vec<BodyScale>,
    markers_placed: usize,
    placement_rms_mm: Option<f64>,
    /// The marker placer's pose: coordinate name → value (radians or metres).
    static_pose: Vec<(String, f64)>,
    warnings: Vec<String>,
}

#[derive(Serialize)]
struct BodyScale {
    body: String,
    x: f64,
    y: f64,
    z: f64,
}

fn scale(
    setup_path: &Path,
    model: Option<&Path>,
    markers: Option<&Path>,
    out: &Path,
) -> Result<()> {
    let setup = read_scale_setup(setup_path)?;
    let model_path = model
        .map(Path::to_path_buf)
        .or_else(|| setup.model_file.clone())
        .with_context(|| format!("{}: no <model_file>; pass --model", setup_path.display()))?;
    let marker_path = markers
        .map(Path::to_path_buf)
        .or_else(|| setup.scaler_marker_file.clone())
        .or_else(|| setup.placer.as_ref().and_then(|p| p.ik.marker_file.clone()))
        .with_context(|| format!("{}: no <marker_file>; pass --markers", setup_path.display()))?;
    let inputs: Vec<&Path> = [
        Some(setup_path),
        Some(model_path.as_path()),
        Some(marker_path.as_path()),
    ]
    .into_iter()
    .chain([setup.marker_set_file.as_deref()])
    .flatten()
    .collect();
    let file_name = |given: Option<&String>, default: String| {
        given
            .and_then(|f| Path::new(f).file_name())
            .map_or(default, |n| n.to_string_lossy().into_owned())
    };
    let scale_path = out_file(
        out,
        &file_name(
            setup.output_scale_file.as_ref(),
            format!("{}_scaleSet_applied.xml", setup.name),
        ),
        &inputs,
    )?;
    let marker_set_path = out_file(
        out,
        &file_name(
            setup
                .placer
                .as_ref()
                .and_then(|p| p.output_marker_file.as_ref()),
            format!("{}_markers.xml", setup.name),
        ),
        &inputs,
    )?;
    let skeleton_path = out_file(out, &format!("{}_skeleton.json", setup.name), &inputs)?;
    let summary_path = out_file(out, &format!("{}_scale_summary.json", setup.name), &inputs)?;
    let generic = read_osim(&model_path)?;
    let mut warnings: Vec<String> = generic
        .warnings
        .iter()
        .map(|w| format!("{}: {w}", model_path.display()))
        .chain(
            setup
                .warnings
                .iter()
                .map(|w| format!("{}: {w}", setup_path.display())),
        )
        .collect();
    let (model, fixed) = if let Some(p) = &setup.marker_set_file {
        let set = read_marker_set(p)?;
        let m =
            with_marker_set(&generic, &set).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        let fixed = m
            .skeleton
            .markers
            .iter()
            .map(|mk| set.iter().any(|s| s.name == mk.name && s.fixed))
            .collect();
        (m, fixed)
    } else {
        let n = generic.skeleton.markers.len();
        (generic, vec![false; n])
    };
    let samples = read_markers(&marker_path)?;
    let result = scale_model(
        &setup,
        &model,
        &fixed,
        &samples.names,
        &samples.time_s,
        &samples.positions_m,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", setup_path.display()))?;
    warnings.extend(result.warnings.iter().cloned());
    write_text_atomic(
        &scale_path,
        &write_scale_set(&result.skeleton, &result.scales),
    )?;
    write_text_atomic(
        &marker_set_path,
        &write_marker_set(&result.skeleton, &fixed),
    )?;
    write_text_atomic(&skeleton_path, &result.skeleton.to_json())?;
    let summary = ScaleSummary {
        schema: "capture-solver/osim-scale-summary/v1",
        subject: setup.name.clone(),
        model: model.name.clone(),
        scale_factors: result
            .skeleton
            .segments
            .iter()
            .zip(&result.scales)
            .map(|(s, f)| BodyScale {
                body: s.name.clone(),
                x: f.x,
                y: f.y,
                z: f.z,
            })
            .collect(),
        markers_placed: result.markers_placed,
        placement_rms_mm: result.placement_rms_m.map(|r| r * 1e3),
        static_pose: model
            .coordinates
            .iter()
            .map(|c| {
                (
                    c.name.clone(),
                    result.placement_pose.get(c.dof).copied().unwrap_or(0.0),
                )
            })
            .collect(),
        warnings: warnings.clone(),
    };
    let json = serde_json::to_string_pretty(&summary).context("summary JSON")? + "\n";
    write_text_atomic(&summary_path, &json)?;
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "{}: {} bodies scaled, {} markers placed (static pose RMS {} mm before placing)",
        setup.name,
        result
            .scales
            .iter()
            .filter(|f| **f != glam::DVec3::ONE)
            .count(),
        result.markers_placed,
        result
            .placement_rms_m
            .map_or_else(|| "-".to_owned(), |r| format!("{:.2}", r * 1e3))
    );
    for p in [&scale_path, &marker_set_path, &skeleton_path, &summary_path] {
        println!("wrote {}", p.display());
    }
    Ok(())
}
