//! The `capture-solver` command line: the only place with paths, `anyhow` and progress bars.

mod bench;
mod c3d;
pub mod calibrate;
mod demo;
pub mod solve;
pub mod track;

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calibration::CameraRig;
use clap::{Parser, Subcommand};
use glam::{DVec2, DVec3};

use crate::io::{self, centroids, write_atomic, write_text_atomic};
use crate::reconstruct::labelled::camera_map;
use crate::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use crate::synthetic::{self, MotionConfig, SceneConfig};

/// Optical marker motion capture: calibration, reconstruction, tracking, solving, export.
#[derive(Debug, Parser)]
#[command(name = "capture-solver", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Runs every pipeline stage on the embedded synthetic capture and writes a report.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "demo-out")]
        out: PathBuf,
        /// Use this scene instead of the embedded default.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Triangulate by the centroids' true labels instead of unlabelled correspondence.
        #[arg(long)]
        labelled: bool,
    },
    /// Measures the throughput of each stage on seeded synthetic scenes.
    Bench {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Repeats per figure (the best is kept).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Only this stage (e.g. `reconstruct_labelled`).
        #[arg(long)]
        stage: Option<String>,
        /// Only this camera count.
        #[arg(long)]
        cameras: Option<usize>,
    },
    /// Fits a skeleton to labelled markers; writes solved.bvh, solved.glb, ik_frames.csv.
    Solve {
        /// Labelled markers: `points.csv` (from `reconstruct --mode labelled`) or a `.trc`.
        #[arg(long)]
        markers: PathBuf,
        /// Skeleton (skeleton.json).
        #[arg(long)]
        skeleton: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Frame rate of a points.csv take, Hz (a TRC carries its own).
        #[arg(long, default_value_t = 120.0)]
        rate_hz: f64,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Calibrate the skeleton to the subject on the first N frames first (writes
        /// skeleton_calibrated.json).
        #[arg(long)]
        calibrate_frames: Option<usize>,
    },
    /// Generates a synthetic capture (rig, centroids, ground truth) from a scene config.
    Synth {
        /// Scene config (JSON); a BVH path inside is relative to this file.
        #[arg(long)]
        config: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Reconstructs 3D points (`points.csv`) from a centroid take, labelled or anonymous.
    Reconstruct {
        /// Camera rig (rig.json).
        #[arg(long)]
        rig: PathBuf,
        /// Centroid take (.cst).
        #[arg(long)]
        centroids: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Fewest cameras per point.
        #[arg(long, default_value_t = 2)]
        min_cameras: usize,
        /// `labelled` uses the centroids' labels; `unlabelled` finds correspondences;
        /// `auto` picks labelled when most centroids carry a label.
        #[arg(long, default_value = "auto")]
        mode: String,
        /// Expected centroid noise, pixels.
        #[arg(long, default_value_t = 0.2)]
        sigma_px: f64,
    },
    /// Projects world points (CSV `x_m,y_m,z_m`) into every camera of a rig.
    Project {
        /// Camera rig (rig.json).
        #[arg(long)]
        rig: PathBuf,
        /// Points CSV.
        #[arg(long)]
        points: PathBuf,
        /// Output CSV `camera,point,x_px,y_px,in_front,in_image`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Unprojects pixels (CSV `camera,x_px,y_px`) into normalized coordinates and rays.
    Unproject {
        /// Camera rig (rig.json).
        #[arg(long)]
        rig: PathBuf,
        /// Pixels CSV.
        #[arg(long)]
        pixels: PathBuf,
        /// Output CSV `camera,x_n,y_n,dir_x,dir_y,dir_z`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Calibrates a rig from a wand wave (and an L-frame or floor take).
    Calibrate(calibrate::CalibrateArgs),
    /// Generates a synthetic wand wave, L-frame and floor takes with the true rig.
    SynthWand(calibrate::SynthWandArgs),
    /// Imports or exports camera rigs.
    Rig {
        #[command(subcommand)]
        command: RigCommand,
    },
    /// Converts centroid takes.
    Centroids {
        #[command(subcommand)]
        command: CentroidCommand,
    },
    /// Reads, dumps, copies and converts C3D files.
    C3d {
        #[command(subcommand)]
        command: c3d::C3dCommand,
    },
    #[command(flatten)]
    Track(track::TrackCommand),
}

#[derive(Debug, Subcommand)]
enum RigCommand {
    /// Reads a Pose2Sim calibration TOML and writes rig.json.
    Import {
        /// Pose2Sim calibration TOML.
        #[arg(long)]
        pose2sim: PathBuf,
        /// Output rig.json.
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes a rig as Pose2Sim calibration TOML.
    Export {
        /// rig.json.
        #[arg(long)]
        rig: PathBuf,
        /// Output TOML.
        #[arg(long)]
        pose2sim: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum CentroidCommand {
    /// Converts a hand-made CSV (`frame,camera,x_px,y_px[,radius_px][,label]`) into a take.
    ImportCsv {
        /// Input CSV.
        #[arg(long)]
        csv: PathBuf,
        /// The rig whose camera names the CSV uses.
        #[arg(long)]
        rig: PathBuf,
        /// Frame rate, Hz.
        #[arg(long)]
        rate_hz: f64,
        /// Output take (.cst).
        #[arg(long)]
        out: PathBuf,
    },
}

/// Parses the command line and runs it.
pub fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Demo {
            out,
            config,
            labelled,
        } => demo::run(&out, config.as_deref(), labelled),
        Command::Synth { config, out } => synth(&config, &out),
        Command::Solve {
            markers,
            skeleton,
            out,
            rate_hz,
            threads,
            calibrate_frames,
        } => solve::run(
            &markers,
            &skeleton,
            &out,
            rate_hz,
            threads,
            calibrate_frames,
        ),
        Command::Calibrate(args) => calibrate::run(&args),
        Command::SynthWand(args) => calibrate::synth_wand(&args),
        Command::Bench {
            json,
            repeats,
            stage,
            cameras,
        } => bench::run(json, repeats, stage.as_deref(), cameras),
        Command::Reconstruct {
            rig,
            centroids,
            out,
            min_cameras,
            mode,
            sigma_px,
        } => reconstruct(&rig, &centroids, &out, min_cameras, &mode, sigma_px),
        Command::Project { rig, points, out } => project(&rig, &points, &out),
        Command::Unproject { rig, pixels, out } => unproject(&rig, &pixels, &out),
        Command::Rig { command } => match command {
            RigCommand::Import { pose2sim, out } => {
                let text = io::read_text(&pose2sim)?;
                let rig = calibration::pose2sim::rig_from_pose2sim_toml(&text)
                    .with_context(|| format!("{}", pose2sim.display()))?;
                write_text_atomic(&out, &rig.to_json())?;
                Ok(())
            }
            RigCommand::Export { rig, pose2sim } => {
                let rig = load_rig(&rig)?;
                write_text_atomic(
                    &pose2sim,
                    &calibration::pose2sim::rig_to_pose2sim_toml(&rig),
                )?;
                Ok(())
            }
        },
        Command::C3d { command } => c3d::run(command),
        Command::Track(command) => track::run(command),
        Command::Centroids { command } => match command {
            CentroidCommand::ImportCsv {
                csv,
                rig,
                rate_hz,
                out,
            } => import_csv(&csv, &rig, rate_hz, &out),
        },
    }
}

/// Reads and validates a rig.json, naming the file in errors.
pub fn load_rig(path: &Path) -> Result<CameraRig> {
    let text = io::read_text(path)?;
    CameraRig::from_json(&text).with_context(|| format!("{}", path.display()))
}

/// Loads a scene config and, if it names one, its BVH motion.
pub fn load_scene(path: &Path) -> Result<(SceneConfig, Option<io::bvh::Bvh>)> {
    let text = io::read_text(path)?;
    let config: SceneConfig = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a valid scene config", path.display()))?;
    config
        .validate()
        .with_context(|| format!("{}", path.display()))?;
    let bvh = match &config.motion {
        MotionConfig::Walk => None,
        MotionConfig::Bvh { path: bvh_path, .. } => {
            let base = path.parent().unwrap_or(Path::new("."));
            let full = base.join(bvh_path);
            Some(
                io::bvh::read_bvh(&full)
                    .with_context(|| format!("motion of {}", path.display()))?,
            )
        }
    };
    Ok((config, bvh))
}

/// Writes a scene's rig, centroids and truth into `out`.
pub fn write_scene(out: &Path, scene: &synthetic::Scene) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_text_atomic(&out.join("rig.json"), &scene.rig.to_json())?;
    write_atomic(&out.join("centroids.cst"), |w| {
        let mut writer = centroids::CentroidWriter::new(w, &scene.info)?;
        for f in &scene.frames {
            writer.write_frame(f)?;
        }
        writer.finish().map(|_| ())
    })?;
    io::truth::write_truth(out, scene)?;
    Ok(())
}

fn synth(config: &Path, out: &Path) -> Result<()> {
    let (cfg, bvh) = load_scene(config)?;
    let bar = spinner("synthesising capture");
    let scene = synthetic::generate(&cfg, bvh.as_ref())
        .with_context(|| format!("scene {}", config.display()))?;
    bar.finish_and_clear();
    write_scene(out, &scene)?;
    let centroids: usize = scene.frames.iter().map(|f| f.centroids.len()).sum();
    println!(
        "wrote {} frames, {} cameras, {} markers, {centroids} centroids to {}",
        scene.frames.len(),
        scene.rig.cameras.len(),
        scene.markers.len(),
        out.display()
    );
    Ok(())
}

fn reconstruct(
    rig_path: &Path,
    take: &Path,
    out: &Path,
    min_cameras: usize,
    mode: &str,
    sigma_px: f64,
) -> Result<()> {
    let rig = load_rig(rig_path)?;
    let what = take.display().to_string();
    let open = || -> Result<centroids::CentroidReader<BufReader<std::fs::File>>> {
        let file = std::fs::File::open(take).with_context(|| format!("opening {what}"))?;
        Ok(centroids::CentroidReader::new(BufReader::new(file), &what)?)
    };
    let mut reader = open()?;
    let info = reader.info().clone();
    camera_map(&rig, &info).with_context(|| format!("{what} against {}", rig_path.display()))?;
    let mode = match mode {
        "labelled" => Mode::Labelled,
        "unlabelled" => Mode::Unlabelled,
        "auto" => {
            // Decide from the first frames that have centroids.
            let mut probe = open()?;
            let (mut labelled, mut total) = (0usize, 0usize);
            while total < 10_000 {
                let Some(f) = probe.next_frame()? else { break };
                total += f.centroids.len();
                labelled += f.centroids.iter().filter(|c| c.label.is_some()).count();
            }
            if labelled * 2 > total {
                Mode::Labelled
            } else {
                Mode::Unlabelled
            }
        }
        other => bail!("--mode must be labelled, unlabelled or auto, got {other:?}"),
    };
    let mut config = ReconstructConfig {
        mode,
        ..ReconstructConfig::default()
    }
    .with_sigma(sigma_px);
    config.triangulation.min_cameras = min_cameras;
    config.unlabelled.triangulation.min_cameras = min_cameras;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let bar = spinner("reconstructing");
    let mut report = None;
    let mut failure: Option<anyhow::Error> = None;
    write_atomic(&out.join("points.csv"), |w| {
        let mut csv = io::points::PointsCsvWriter::new(w, &info.labels, &info.cameras)?;
        let r = reconstruct_stream(
            &rig,
            &info,
            || reader.next_frame().map_err(anyhow::Error::from),
            &config,
            |_, p| csv.write_frame(&p).map_err(anyhow::Error::from),
        );
        match r {
            Ok(r) => report = Some(r),
            Err(e) => {
                let msg = e.to_string();
                failure = Some(anyhow::anyhow!(msg.clone()));
                return Err(std::io::Error::other(msg));
            }
        }
        Ok(())
    })
    .map_err(|e| failure.take().unwrap_or_else(|| e.into()))?;
    bar.finish_and_clear();
    let report = report.unwrap_or_default();
    println!(
        "{} frames, {} points ({:?}), mean residual {} px",
        report.frames,
        report.points(),
        mode,
        report
            .mean_residual_px()
            .map_or("-".into(), |r| format!("{r:.3}")),
    );
    Ok(())
}

/// Reads a CSV with a header into rows of cells, checking the header names.
fn read_csv(path: &Path, columns: &[&str]) -> Result<Vec<(usize, Vec<String>)>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut lines = BufReader::new(file).lines();
    let header = lines
        .next()
        .transpose()
        .with_context(|| format!("reading {}", path.display()))?
        .unwrap_or_default();
    let got: Vec<&str> = header.trim().split(',').map(str::trim).collect();
    if got != columns {
        bail!(
            "{}: line 1: header is {:?}, expected {:?}",
            path.display(),
            header.trim(),
            columns.join(",")
        );
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let line = line.with_context(|| format!("reading {}", path.display()))?;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<String> = line.split(',').map(|c| c.trim().to_owned()).collect();
        if cells.len() != columns.len() {
            bail!(
                "{}: line {}: {} cells, expected {}",
                path.display(),
                i + 2,
                cells.len(),
                columns.len()
            );
        }
        rows.push((i + 2, cells));
    }
    Ok(rows)
}

fn parse_f64(path: &Path, line: usize, column: &str, cell: &str) -> Result<f64> {
    let v: f64 = cell
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
        .with_context(|| {
            format!(
                "{}: line {line}: {column} {cell:?} is not a finite number",
                path.display()
            )
        })?;
    Ok(v)
}

fn project(rig_path: &Path, points: &Path, out: &Path) -> Result<()> {
    let rig = load_rig(rig_path)?;
    let rows = read_csv(points, &["x_m", "y_m", "z_m"])?;
    let mut pts = Vec::with_capacity(rows.len());
    for (line, cells) in &rows {
        pts.push(DVec3::new(
            parse_f64(points, *line, "x_m", &cells[0])?,
            parse_f64(points, *line, "y_m", &cells[1])?,
            parse_f64(points, *line, "z_m", &cells[2])?,
        ));
    }
    write_atomic(out, |w| {
        writeln!(w, "camera,point,x_px,y_px,in_front,in_image")?;
        for cam in &rig.cameras {
            let p = cam.projector();
            for (i, x) in pts.iter().enumerate() {
                match p.project(*x) {
                    Some(px) => {
                        let visible = p.project_visible(*x).is_ok();
                        writeln!(
                            w,
                            "{},{i},{},{},1,{}",
                            cam.name,
                            px.x,
                            px.y,
                            u8::from(visible)
                        )?;
                    }
                    None => writeln!(w, "{},{i},,,0,0", cam.name)?,
                }
            }
        }
        Ok(())
    })?;
    Ok(())
}

fn unproject(rig_path: &Path, pixels: &Path, out: &Path) -> Result<()> {
    let rig = load_rig(rig_path)?;
    let rows = read_csv(pixels, &["camera", "x_px", "y_px"])?;
    let projectors: Vec<_> = rig
        .cameras
        .iter()
        .map(calibration::Camera::projector)
        .collect();
    let mut lines = Vec::with_capacity(rows.len());
    for (line, cells) in &rows {
        let c = rig.camera_index(&cells[0]).with_context(|| {
            format!(
                "{}: line {line}: camera {:?} is not in {}",
                pixels.display(),
                cells[0],
                rig_path.display()
            )
        })?;
        let px = DVec2::new(
            parse_f64(pixels, *line, "x_px", &cells[1])?,
            parse_f64(pixels, *line, "y_px", &cells[2])?,
        );
        let p = &projectors[c];
        match (p.undistort(px), p.ray_in_world(px)) {
            (Some(n), Some(d)) => lines.push(format!(
                "{},{},{},{},{},{}",
                cells[0], n.x, n.y, d.x, d.y, d.z
            )),
            _ => lines.push(format!("{},,,,,", cells[0])),
        }
    }
    write_atomic(out, |w| {
        writeln!(w, "camera,x_n,y_n,dir_x,dir_y,dir_z")?;
        for l in &lines {
            writeln!(w, "{l}")?;
        }
        Ok(())
    })?;
    Ok(())
}

fn import_csv(csv: &Path, rig_path: &Path, rate_hz: f64, out: &Path) -> Result<()> {
    let rig = load_rig(rig_path)?;
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        bail!("--rate-hz must be positive, got {rate_hz}");
    }
    let file = std::fs::File::open(csv).with_context(|| format!("opening {}", csv.display()))?;
    let names: Vec<String> = rig.cameras.iter().map(|c| c.name.clone()).collect();
    let (info, frames) = centroids::parse_csv(
        BufReader::new(file),
        &csv.display().to_string(),
        &names,
        rate_hz,
    )?;
    write_atomic(out, |w| {
        let mut writer = centroids::CentroidWriter::new(w, &info)?;
        for f in &frames {
            writer.write_frame(f)?;
        }
        writer.finish().map(|_| ())
    })?;
    println!("wrote {} frames to {}", frames.len(), out.display());
    Ok(())
}

/// A spinner on stderr for a stage that may take more than a second (hidden when stderr is
/// not a terminal).
pub fn spinner(what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} {msg} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
    );
    bar.set_message(what.to_owned());
    bar.enable_steady_tick(std::time::Duration::from_millis(100));
    bar
}
