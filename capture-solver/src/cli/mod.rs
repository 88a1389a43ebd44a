//! The `capture-solver` command line: the only place with paths, `anyhow` and progress bars.

mod acclaim;
mod bench;
mod c3d;
pub mod calibrate;
mod demo;
pub mod face;
pub mod live;
mod osim;
pub mod process;
pub mod progress;
mod report;
pub mod retarget;
mod rigid;
pub mod solve;
mod solve_output;
pub mod stages;
pub mod track;

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use calibration::CameraRig;
use clap::{Parser, Subcommand};
use glam::{DVec2, DVec3};

use crate::io::{self, centroids, write_atomic, write_text_atomic};
use crate::reconstruct::labelled::camera_map;
use crate::reconstruct::pipeline::{reconstruct_stream, Mode};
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
    #[command(after_help = "Example:\n  capture-solver demo --out demo-out")]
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
    #[command(after_help = "Example:\n  capture-solver bench --json --stage ik")]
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
    /// Fits a skeleton to labelled markers (.c3d, .trc or points.csv); writes solved.bvh,
    /// solved.glb, solved.mot, joint_angles.csv, ik_frames.csv, solved_joints.csv.
    Solve(solve::SolveArgs),
    /// Puts a solved motion (solved.glb or solved.bvh) on a character given as a skinned
    /// GLB; writes retargeted.glb (the character with one animation added),
    /// retargeted.bvh and retarget.json.
    Retarget(retarget::RetargetArgs),
    /// Generates a synthetic capture (rig, centroids, ground truth) from a scene config.
    #[command(
        after_help = "Example:\n  capture-solver synth --config datasets-synthetic/small-walk/scene.json --out walk"
    )]
    Synth {
        /// Scene config (JSON); a BVH path inside is relative to this file.
        #[arg(long)]
        config: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Reconstructs 3D points from a centroid take, labelled or anonymous; writes
    /// `points.c3d` (residual and camera mask per sample) and, with `--points-csv`,
    /// `points.csv` (every point with its cameras and residuals).
    #[command(
        after_help = "Example:\n  capture-solver reconstruct --rig walk/rig.json --centroids walk/centroids.cst --out rec"
    )]
    Reconstruct {
        /// Camera rig (rig.json).
        #[arg(long)]
        rig: PathBuf,
        /// Centroid take (.cst).
        #[arg(long)]
        centroids: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
        /// Also write points.csv.
        #[arg(long)]
        points_csv: bool,
        /// Reconstruction settings.
        #[command(flatten)]
        settings: stages::ReconstructArgs,
    },
    /// Projects world points into every camera of a rig; writes `pixels.csv`
    /// (`camera,point,x_px,y_px,in_front,in_image`).
    #[command(
        after_help = "Example:\n  capture-solver project --rig walk/rig.json --points rec/points.c3d --out proj"
    )]
    Project {
        /// Camera rig (rig.json).
        #[arg(long)]
        rig: PathBuf,
        /// Points: a CSV `x_m,y_m,z_m`, or a take (`.c3d`, `.trc`, points.csv) whose
        /// present samples are projected in frame order (`point` is `frame:label`).
        #[arg(long)]
        points: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
    /// Unprojects pixels (CSV with columns `camera,x_px,y_px`, e.g. `project`'s
    /// `pixels.csv`) into normalized coordinates and rays; writes `rays.csv`.
    #[command(
        after_help = "Example:\n  capture-solver unproject --rig walk/rig.json --pixels proj/pixels.csv --out proj"
    )]
    Unproject {
        /// Camera rig (rig.json).
        #[arg(long)]
        rig: PathBuf,
        /// Pixels CSV (columns found by name; rows without pixels are skipped).
        #[arg(long)]
        pixels: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
    /// Rigid bodies (props): `rigid define` makes a definition from a static stretch.
    Rigid {
        #[command(subcommand)]
        command: rigid::RigidCommand,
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
    /// Converts Acclaim ASF/AMC skeletons and motions (CMU, HDM05) into BVH.
    Acclaim {
        #[command(subcommand)]
        command: acclaim::AcclaimCommand,
    },
    #[command(flatten)]
    Track(track::TrackCommand),
    /// OpenSim models (.osim) and their inverse kinematics (Setup_IK.xml).
    Osim {
        #[command(subcommand)]
        command: osim::OsimCommand,
    },
    /// The whole pipeline on a real session: centroids + rig (+ labelling model, skeleton)
    /// → reconstructed, tracked, labelled, filled, filtered `cleaned.c3d`, the solved
    /// skeleton (BVH, GLB, joint angles) and `report.json`, from one TOML config.
    Process(process::ProcessArgs),
    /// The stages of `process` fed from a socket: centroid frames in (TCP or UDP), labelled
    /// points and joint angles out to subscribers (TCP, JSON lines), frame by frame, with
    /// latency percentiles at the end.
    Live(live::LiveArgs),
    /// Replays a centroid take (.cst) to `live` at its rate (tests, benchmarks).
    LiveSend(live::LiveSendArgs),
    /// Reads and counts what `live` publishes (tests, benchmarks).
    LiveSubscribe(live::LiveSubscribeArgs),
    /// Writes `report.html` into an output folder of `demo` or `process`: one offline page
    /// with the summary, calibration, reconstruction, labelling timeline, solve and a 3D view.
    #[command(after_help = "Example:\n  capture-solver report demo-out")]
    Report {
        /// The output folder (read; report.html is written into it).
        dir: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum RigCommand {
    /// Reads a Pose2Sim calibration TOML and writes `rig.json`.
    #[command(
        after_help = "Example:\n  capture-solver rig import --pose2sim ../shared/data/pose2sim-demo/S00_Calibration/Calib_qualisys.toml --out qualisys"
    )]
    Import {
        /// Pose2Sim calibration TOML.
        #[arg(long)]
        pose2sim: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes a rig as Pose2Sim calibration TOML, `Calib.toml`.
    #[command(after_help = "Example:\n  capture-solver rig export --rig walk/rig.json --out walk")]
    Export {
        /// rig.json.
        #[arg(long)]
        rig: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Debug, Subcommand)]
enum CentroidCommand {
    /// Converts a hand-made CSV (`frame,camera,x_px,y_px[,radius_px][,label]`) into a take.
    #[command(
        after_help = "Example:\n  capture-solver centroids import-csv --csv blobs.csv --rig rig.json --rate-hz 120 --out take"
    )]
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
        /// Output folder (created with its parents); writes `centroids.cst`.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Parses the command line and runs it.
pub fn run() -> Result<()> {
    let cli = Cli::parse();
    // SIGINT/SIGTERM remove the run's temporary outputs before it exits (130/143).
    io::temp::install_signal_cleanup().context("cannot install the SIGINT/SIGTERM handler")?;
    match cli.command {
        Command::Demo {
            out,
            config,
            labelled,
        } => demo::run(&out, config.as_deref(), labelled),
        Command::Synth { config, out } => synth(&config, &out),
        Command::Rigid { command } => rigid::run(&command),
        Command::Solve(args) => solve::run(&args),
        Command::Retarget(args) => retarget::run(&args),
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
            points_csv,
            settings,
        } => reconstruct(&rig, &centroids, &out, points_csv, &settings),
        Command::Process(args) => process::run(&args),
        Command::Live(args) => live::run(&args),
        Command::LiveSend(args) => live::send(&args),
        Command::LiveSubscribe(args) => live::subscribe(&args),
        Command::Report { dir } => report::run(&dir),
        Command::Project { rig, points, out } => project(&rig, &points, &out),
        Command::Unproject { rig, pixels, out } => unproject(&rig, &pixels, &out),
        Command::Rig { command } => match command {
            RigCommand::Import { pose2sim, out } => {
                let path = out_file(&out, "rig.json", &[&pose2sim])?;
                let text = io::read_text(&pose2sim)?;
                let rig = calibration::pose2sim::rig_from_pose2sim_toml(&text)
                    .with_context(|| format!("{}", pose2sim.display()))?;
                write_text_atomic(&path, &rig.to_json())?;
                println!("{} cameras; wrote {}", rig.cameras.len(), path.display());
                Ok(())
            }
            RigCommand::Export { rig: rig_path, out } => {
                let path = out_file(&out, "Calib.toml", &[&rig_path])?;
                let rig = load_rig(&rig_path)?;
                write_text_atomic(&path, &calibration::pose2sim::rig_to_pose2sim_toml(&rig))?;
                println!("{} cameras; wrote {}", rig.cameras.len(), path.display());
                Ok(())
            }
        },
        Command::C3d { command } => c3d::run(command),
        Command::Acclaim { command } => acclaim::run(command),
        Command::Track(command) => track::run(command),
        Command::Osim { command } => osim::run(command),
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

/// The file `name` in the output folder `out` (created with its parents), refused when it
/// is one of `inputs`: inputs are never overwritten.
pub fn out_file(out: &Path, name: &str, inputs: &[&Path]) -> Result<PathBuf> {
    // A missing input is reported before any folder is made.
    for input in inputs {
        if !input.exists() {
            bail!("{}: no such file", input.display());
        }
    }
    if out.is_file() {
        bail!(
            "--out {} is a file: --out names an output folder (the command writes {name} into it)",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join(name);
    if let Ok(target) = path.canonicalize() {
        for input in inputs {
            if input.canonicalize().is_ok_and(|i| i == target) {
                bail!(
                    "{} is an input of this command; pick another --out folder (inputs are never overwritten)",
                    path.display()
                );
            }
        }
    }
    Ok(path)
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

/// Writes a scene's rig, centroids and truth into `out`: the frames of a scene in memory
/// through the writer `synth` streams its frames into ([`SceneWriter`]).
pub fn write_scene(out: &Path, scene: &synthetic::Scene) -> Result<()> {
    let frames = scene.frames.len();
    let markers = scene.markers.len();
    let mut writer = SceneWriter::new(out, &scene.rig, &scene.info, frames, markers)?;
    for (f, frame) in scene.frames.iter().enumerate() {
        let points = scene
            .truth_markers_m
            .get(f * markers..(f + 1) * markers)
            .with_context(|| format!("the scene's true markers end before frame {f}"))?;
        writer.write_frame(frame, points)?;
    }
    writer.finish(&synthetic::truth::TruthOf {
        config: &scene.config,
        markers: &scene.markers,
        motion: &scene.motion,
        prop: scene.prop.as_ref(),
        frames,
    })?;
    Ok(())
}

/// A synthetic take's files written as its frames come: `rig.json` at once, then each
/// frame's centroids into `centroids.cst` and its true markers into `truth_markers.npy`
/// (both temporaries until [`SceneWriter::finish`], which renames them and writes the other
/// truth files). What it holds is the two open files, not the take.
pub struct SceneWriter {
    out: PathBuf,
    centroids_path: PathBuf,
    markers_path: PathBuf,
    cst: centroids::CentroidWriter<io::temp::Pending>,
    truth: io::temp::Pending,
    centroids: usize,
}

impl SceneWriter {
    /// Creates `out`, writes `rig.json` and opens the take of `frames` frames of `markers`
    /// true markers described by `info`.
    pub fn new(
        out: &Path,
        rig: &CameraRig,
        info: &crate::take::TakeInfo,
        frames: usize,
        markers: usize,
    ) -> Result<Self> {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        write_text_atomic(&out.join("rig.json"), &rig.to_json())?;
        let (centroids_path, markers_path) =
            (out.join("centroids.cst"), out.join("truth_markers.npy"));
        let cst =
            io::temp::Pending::create(&centroids_path, "tmp").map_err(os_error(&centroids_path))?;
        let cst = centroids::CentroidWriter::new(cst, info).map_err(os_error(&centroids_path))?;
        let mut truth =
            io::temp::Pending::create(&markers_path, "tmp").map_err(os_error(&markers_path))?;
        io::npy::write_f64_header(&mut truth.w, &[frames, markers, 3])
            .map_err(os_error(&markers_path))?;
        Ok(Self {
            out: out.to_owned(),
            centroids_path,
            markers_path,
            cst,
            truth,
            centroids: 0,
        })
    }

    /// Writes the next frame: its centroids and its true marker positions (metres).
    pub fn write_frame(
        &mut self,
        frame: &crate::take::CentroidFrame,
        points: &[DVec3],
    ) -> Result<()> {
        self.centroids += frame.centroids.len();
        self.cst
            .write_frame(frame)
            .map_err(os_error(&self.centroids_path))?;
        for v in points.iter().flat_map(DVec3::to_array) {
            self.truth
                .w
                .write_all(&v.to_le_bytes())
                .map_err(os_error(&self.markers_path))?;
        }
        Ok(())
    }

    /// Renames the take into place and writes the other truth files of `truth`; returns the
    /// centroids written.
    pub fn finish(self, truth: &synthetic::truth::TruthOf) -> Result<usize> {
        self.cst
            .finish()
            .and_then(io::temp::Pending::commit)
            .map_err(os_error(&self.centroids_path))?;
        self.truth.commit().map_err(os_error(&self.markers_path))?;
        synthetic::truth::write_truth_of_motion(&self.out, truth)?;
        Ok(self.centroids)
    }
}

/// An I/O error on `p` as an error naming it.
fn os_error(p: &Path) -> impl Fn(std::io::Error) -> anyhow::Error {
    let p = p.to_owned();
    move |e: std::io::Error| anyhow::anyhow!("{}: {e}", p.display())
}

/// Frames `synth` makes (in parallel) and writes at a time.
const SYNTH_RUN_FRAMES: usize = 1024;

/// `capture-solver synth`: the scene made and written a run of frames at a time, so that
/// what it holds is the motion and one run, not the take's centroids or truth.
fn synth(config: &Path, out: &Path) -> Result<()> {
    let (cfg, bvh) = load_scene(config)?;
    let source = synthetic::prepare(&cfg, bvh.as_ref())
        .with_context(|| format!("scene {}", config.display()))?;
    let frames = source.frame_count();
    let mut writer =
        SceneWriter::new(out, &source.rig, &source.info, frames, source.markers.len())?;
    let bar = progress::CliProgress::new();
    crate::progress::Progress::start(&bar, "synthesising capture", "frames", frames as u64);
    for start in (0..frames).step_by(SYNTH_RUN_FRAMES) {
        let run = source.frames(start..(start + SYNTH_RUN_FRAMES).min(frames));
        for (frame, points) in &run {
            writer.write_frame(frame, points)?;
        }
        crate::progress::Progress::advance(&bar, run.len() as u64);
    }
    crate::progress::Progress::finish(&bar);
    let count = writer.finish(&synthetic::truth::TruthOf {
        config: &source.config,
        markers: &source.markers,
        motion: &source.motion,
        prop: source.prop.as_ref(),
        frames,
    })?;
    for p in rigid::write_synthetic_prop(out, &source)? {
        println!("wrote {}", p.display());
    }
    println!(
        "wrote {frames} frames, {} cameras, {} markers, {count} centroids to {}",
        source.rig.cameras.len(),
        source.markers.len(),
        out.display()
    );
    Ok(())
}

fn reconstruct(
    rig_path: &Path,
    take: &Path,
    out: &Path,
    points_csv: bool,
    settings: &stages::ReconstructArgs,
) -> Result<()> {
    let c3d_path = out_file(out, "points.c3d", &[take, rig_path])?;
    let rig = load_rig(rig_path)?;
    let (info, points, report, mode) = reconstruct_points(&rig, rig_path, take, settings)?;
    let t =
        crate::track::cloud::take_from_point_frames(&points, take_names(&info, mode), info.rate_hz);
    track::save_take(&c3d_path, &t, None)?;
    let mut written = vec![c3d_path.display().to_string()];
    if points_csv {
        let csv_path = out_file(out, "points.csv", &[take, rig_path])?;
        write_atomic(&csv_path, |w| {
            io::points::write_points_csv(w, &points, &info.labels, &info.cameras)
        })?;
        written.push(csv_path.display().to_string());
    }
    println!(
        "{} frames, {} points ({:?}), mean residual {} px, {}; wrote {}",
        report.frames,
        report.points(),
        mode,
        report
            .mean_residual_px()
            .map_or("-".into(), |r| format!("{r:.3}")),
        sigma_summary(&report),
        written.join(", ")
    );
    Ok(())
}

/// Where a reconstruction's σ came from, for its summary line: `σ 0.201 px (estimated from
/// 128 frames)`, `σ 0.5 px (given)` or the fallback with what to do about it.
pub(crate) fn sigma_summary(report: &crate::reconstruct::pipeline::ReconstructReport) -> String {
    match report.sigma_estimate {
        None => format!("σ {} px (given)", report.sigma_px),
        Some(e) if e.sigma_px.is_some() => format!(
            "σ {:.3} px (estimated from {} frames)",
            report.sigma_px, e.frames
        ),
        Some(e) => format!(
            "σ {} px (too few residuals in {} frames to estimate it: pass --sigma-px)",
            report.sigma_px, e.frames
        ),
    }
}

/// Reconstructs a centroid take with `rig`, handing every `run_frames` frames on as a take
/// ([`crate::track::cloud::take_from_point_frames`]) to `sink`: returns the take's header,
/// the report and the mode used.
pub fn reconstruct_runs(
    rig: &CameraRig,
    rig_path: &Path,
    take: &Path,
    settings: &stages::ReconstructArgs,
    run_frames: usize,
    sink: impl FnMut(crate::track::take::MarkerTake) -> Result<()>,
) -> Result<(
    crate::take::TakeInfo,
    crate::reconstruct::pipeline::ReconstructReport,
    Mode,
)> {
    reconstruct_runs_with(rig, rig_path, take, settings, run_frames, |p| p, sink)
}

/// [`reconstruct_runs`] with `each` applied to every point frame, in frame order, before it
/// joins a run (the prop stage takes its points out there).
pub fn reconstruct_runs_with(
    rig: &CameraRig,
    rig_path: &Path,
    take: &Path,
    settings: &stages::ReconstructArgs,
    run_frames: usize,
    mut each: impl FnMut(
        crate::reconstruct::labelled::PointFrame,
    ) -> crate::reconstruct::labelled::PointFrame,
    mut sink: impl FnMut(crate::track::take::MarkerTake) -> Result<()>,
) -> Result<(
    crate::take::TakeInfo,
    crate::reconstruct::pipeline::ReconstructReport,
    Mode,
)> {
    let mut held = Vec::with_capacity(run_frames);
    let mut names = None;
    let mut flush = |held: &mut Vec<_>, info: &crate::take::TakeInfo, mode: Mode| -> Result<()> {
        let names = names.get_or_insert_with(|| take_names(info, mode));
        let run = std::mem::take(held);
        sink(crate::track::cloud::take_from_point_frames(
            &run,
            names.clone(),
            info.rate_hz,
        ))
    };
    let (info, report, mode) = reconstruct_each(rig, rig_path, take, settings, |info, mode, p| {
        held.push(each(p));
        if held.len() >= run_frames.max(1) {
            flush(&mut held, info, mode)?;
        }
        Ok(())
    })?;
    if !held.is_empty() {
        flush(&mut held, &info, mode)?;
    }
    Ok((info, report, mode))
}

/// Reconstructs every frame of a centroid take with `rig`, handing each point frame to
/// `each` (with the take's header and the mode) as it is made: returns the header, the
/// report and the mode used.
fn reconstruct_each(
    rig: &CameraRig,
    rig_path: &Path,
    take: &Path,
    settings: &stages::ReconstructArgs,
    mut each: impl FnMut(
        &crate::take::TakeInfo,
        Mode,
        crate::reconstruct::labelled::PointFrame,
    ) -> Result<()>,
) -> Result<(
    crate::take::TakeInfo,
    crate::reconstruct::pipeline::ReconstructReport,
    Mode,
)> {
    let (info, mode, mut reader, config) = open_reconstruction(rig, rig_path, take, settings)?;
    let progress = ReconstructionProgress::new(&info);
    let report = reconstruct_stream(
        rig,
        &info,
        || reader.next_frame().map_err(anyhow::Error::from),
        &config,
        |_, p| {
            progress.frame();
            each(&info, mode, p)
        },
    )
    .map_err(|e| anyhow::anyhow!("{e:#}"))?;
    progress.finish();
    Ok((info, report, mode))
}

/// Progress of a reconstruction: a bar over the take's frames when its header gives their
/// count, else a spinner.
enum ReconstructionProgress {
    Counted(progress::CliProgress),
    Spinner(indicatif::ProgressBar),
}

impl ReconstructionProgress {
    fn new(info: &crate::take::TakeInfo) -> Self {
        use crate::progress::Progress;
        match info.frame_count {
            Some(n) => {
                let p = progress::CliProgress::new();
                p.start("reconstruct", "frames", u64::from(n));
                Self::Counted(p)
            }
            None => Self::Spinner(spinner("reconstructing")),
        }
    }

    fn frame(&self) {
        if let Self::Counted(p) = self {
            crate::progress::Progress::advance(p, 1);
        }
    }

    fn finish(&self) {
        match self {
            Self::Counted(p) => crate::progress::Progress::finish(p),
            Self::Spinner(b) => b.finish_and_clear(),
        }
    }
}

/// Marker names of a reconstructed take: the centroids' labels in labelled mode, none in
/// unlabelled mode (every point is anonymous there).
fn take_names(info: &crate::take::TakeInfo, mode: Mode) -> Vec<String> {
    match mode {
        Mode::Labelled => info.labels.clone(),
        Mode::Unlabelled => Vec::new(),
    }
}

type Reconstruction = (
    crate::take::TakeInfo,
    Mode,
    centroids::CentroidReader<BufReader<std::fs::File>>,
    crate::reconstruct::pipeline::ReconstructConfig,
);

/// Opens a centroid take for reconstruction with `rig`, checks its cameras against the rig
/// and decides the mode.
fn open_reconstruction(
    rig: &CameraRig,
    rig_path: &Path,
    take: &Path,
    settings: &stages::ReconstructArgs,
) -> Result<Reconstruction> {
    let what = take.display().to_string();
    let open = || -> Result<centroids::CentroidReader<BufReader<std::fs::File>>> {
        let file = std::fs::File::open(take).with_context(|| format!("opening {what}"))?;
        Ok(centroids::CentroidReader::new(BufReader::new(file), &what)?)
    };
    let reader = open()?;
    let info = reader.info().clone();
    camera_map(rig, &info).with_context(|| format!("{what} against {}", rig_path.display()))?;
    let mode = settings.mode(|| {
        // Decide from the first frames that have centroids.
        let mut probe = open()?;
        let (mut labelled, mut total) = (0usize, 0usize);
        while total < 10_000 {
            let Some(f) = probe.next_frame()? else { break };
            total += f.centroids.len();
            labelled += f.centroids.iter().filter(|c| c.label.is_some()).count();
        }
        Ok(labelled as f64 / total.max(1) as f64)
    })?;
    let config = settings.config(mode);
    Ok((info, mode, reader, config))
}

/// Reconstructs every frame of a centroid take with `rig`: the take's header, the point
/// frames, the report and the mode used.
pub fn reconstruct_points(
    rig: &CameraRig,
    rig_path: &Path,
    take: &Path,
    settings: &stages::ReconstructArgs,
) -> Result<(
    crate::take::TakeInfo,
    Vec<crate::reconstruct::labelled::PointFrame>,
    crate::reconstruct::pipeline::ReconstructReport,
    Mode,
)> {
    let mut points = Vec::new();
    let (info, report, mode) = reconstruct_each(rig, rig_path, take, settings, |_, _, p| {
        points.push(p);
        Ok(())
    })?;
    Ok((info, points, report, mode))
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
    let path = out_file(out, "pixels.csv", &[points, rig_path])?;
    let rig = load_rig(rig_path)?;
    let first_line = std::fs::read_to_string(points)
        .ok()
        .and_then(|t| t.lines().next().map(str::to_owned))
        .unwrap_or_default();
    let is_xyz = first_line.trim() == "x_m,y_m,z_m";
    let mut pts: Vec<(String, DVec3)> = Vec::new();
    if is_xyz {
        let rows = read_csv(points, &["x_m", "y_m", "z_m"])?;
        for (i, (line, cells)) in rows.iter().enumerate() {
            pts.push((
                i.to_string(),
                DVec3::new(
                    parse_f64(points, *line, "x_m", &cells[0])?,
                    parse_f64(points, *line, "y_m", &cells[1])?,
                    parse_f64(points, *line, "z_m", &cells[2])?,
                ),
            ));
        }
    } else {
        let (t, _) = track::load_take(points)?;
        for f in 0..t.frames {
            for m in 0..t.markers() {
                if let Some(p) = t.position(m, f) {
                    pts.push((format!("{}:{}", t.first_frame as usize + f, t.names[m]), p));
                }
            }
        }
    }
    write_atomic(&path, |w| {
        writeln!(w, "camera,point,x_px,y_px,in_front,in_image")?;
        for cam in &rig.cameras {
            let p = cam.projector();
            for (name, x) in &pts {
                match p.project(*x) {
                    Some(px) => {
                        let visible = p.project_visible(*x).is_ok();
                        writeln!(
                            w,
                            "{},{name},{},{},1,{}",
                            cam.name,
                            px.x,
                            px.y,
                            u8::from(visible)
                        )?;
                    }
                    None => writeln!(w, "{},{name},,,0,0", cam.name)?,
                }
            }
        }
        Ok(())
    })?;
    println!(
        "{} points into {} cameras; wrote {}",
        pts.len(),
        rig.cameras.len(),
        path.display()
    );
    Ok(())
}

fn unproject(rig_path: &Path, pixels: &Path, out: &Path) -> Result<()> {
    let path = out_file(out, "rays.csv", &[pixels, rig_path])?;
    let rig = load_rig(rig_path)?;
    let text = io::read_text(pixels)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).with_context(|| {
            format!(
                "{}: line 1: no column {name:?} (expected camera,x_px,y_px; got {:?})",
                pixels.display(),
                header.join(",")
            )
        })
    };
    let (cc, cx, cy) = (col("camera")?, col("x_px")?, col("y_px")?);
    let projectors: Vec<_> = rig
        .cameras
        .iter()
        .map(calibration::Camera::projector)
        .collect();
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let line_no = i + 2;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |c: usize| cells.get(c).copied().unwrap_or_default();
        if cell(cx).is_empty() && cell(cy).is_empty() {
            continue; // a point behind the camera in `project`'s output
        }
        let c = rig.camera_index(cell(cc)).with_context(|| {
            format!(
                "{}: line {line_no}: camera {:?} is not in {}",
                pixels.display(),
                cell(cc),
                rig_path.display()
            )
        })?;
        let px = DVec2::new(
            parse_f64(pixels, line_no, "x_px", cell(cx))?,
            parse_f64(pixels, line_no, "y_px", cell(cy))?,
        );
        let p = &projectors[c];
        rows.push(match (p.undistort(px), p.ray_in_world(px)) {
            (Some(n), Some(d)) => format!("{},{},{},{},{},{}", cell(cc), n.x, n.y, d.x, d.y, d.z),
            _ => format!("{},,,,,", cell(cc)),
        });
    }
    write_atomic(&path, |w| {
        writeln!(w, "camera,x_n,y_n,dir_x,dir_y,dir_z")?;
        for l in &rows {
            writeln!(w, "{l}")?;
        }
        Ok(())
    })?;
    println!("{} rays; wrote {}", rows.len(), path.display());
    Ok(())
}

fn import_csv(csv: &Path, rig_path: &Path, rate_hz: f64, out: &Path) -> Result<()> {
    let out = out_file(out, "centroids.cst", &[csv, rig_path])?;
    let out = out.as_path();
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

/// A spinner on stderr for work without a count (see [`progress::spinner`]: a plain line
/// when stderr is not a terminal).
pub fn spinner(what: &str) -> indicatif::ProgressBar {
    progress::spinner(what)
}
