//! `capture-solver process`: the pipeline a studio runs on a session, in one command.
//!
//! centroids + rig (+ labelling model, skeleton) → reconstruct → track → label → fill →
//! filter → `cleaned.c3d` → (with a skeleton) IK: `solved.bvh`, `solved.glb`, `solved.mot`,
//! `joint_angles.csv`, `ik_frames.csv` → `report.json`. Every stage's settings come from one
//! TOML file whose sections are the flags of the stage's own command
//! (`capture-solver process --print-config` prints the defaults, field by field).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::stages::{FillArgs, FilterArgs, LabelArgs, ReconstructArgs, TrackArgs};
use super::track::{self, CleanStages};
use crate::io::report::Report;
use crate::io::{self, write_text_atomic};
use crate::pipeline::Processor;
use crate::track::label::LabelModel;

/// `process` arguments.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  capture-solver process --centroids demo-out/centroids.cst --rig demo-out/rig_calibrated.json \\\n    --model demo-out/model.json --skeleton demo-out/skeleton.json --out session\n  capture-solver process --print-config > process.toml\n  capture-solver synth --config datasets-synthetic/prop-and-face/scene.json --out prop-take\n  capture-solver process --config prop-take/process.toml --out prop-run"
)]
pub struct ProcessArgs {
    /// Print the default config (TOML, every field documented) and exit.
    #[arg(long)]
    pub print_config: bool,
    /// Centroid take (.cst); `[input] centroids` of the config when absent.
    #[arg(long, required_unless_present_any = ["print_config", "config"])]
    pub centroids: Option<PathBuf>,
    /// Camera rig (rig.json); `[input] rig` of the config when absent.
    #[arg(long, required_unless_present_any = ["print_config", "config"])]
    pub rig: Option<PathBuf>,
    /// Labelling model (`label-train`'s model.json).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The subject's skeleton (skeleton.json): labels when there is no model, fills gaps,
    /// and is solved (IK) on the cleaned take.
    #[arg(long)]
    pub skeleton: Option<PathBuf>,
    /// Settings of every stage (TOML; see `--print-config`); defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder (created with its parents).
    #[arg(long, required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
}

/// Settings of every stage, as `process`'s TOML config holds them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessConfig {
    /// Input files named by the config (relative to it); the command's flags win.
    pub input: InputSection,
    /// `reconstruct`'s settings.
    pub reconstruct: ReconstructArgs,
    /// Trajectory linking (`track`).
    pub track: TrackArgs,
    /// Labelling (`label`).
    pub label: LabelArgs,
    /// Gap filling (`fill`).
    pub fill: FillArgs,
    /// Filtering (`filter`).
    pub filter: FilterArgs,
    /// Skeleton solving (`solve`).
    pub solve: SolveSection,
    /// How the stages after reconstruction stream the take.
    pub stream: StreamSection,
    /// Props tracked as rigid bodies.
    pub rigid: super::rigid::RigidSection,
    /// A face solved to blend-shape weights.
    pub face: super::face::FaceSection,
}

/// `[input]`: files a config names, relative to the config file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputSection {
    /// Centroid take (.cst).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub centroids: Option<String>,
    /// Camera rig (rig.json).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rig: Option<String>,
}

/// `[stream]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StreamSection {
    /// Track, label, fill and filter work in windows of this many seconds (each with a few
    /// seconds of context either side), so a take of any length holds only a window in
    /// memory; 0 works on the whole take at once.
    pub window_secs: f64,
}

/// Default of [`StreamSection::window_secs`], seconds.
pub const DEFAULT_WINDOW_SECS: f64 = 20.0;

impl Default for StreamSection {
    fn default() -> Self {
        Self {
            window_secs: DEFAULT_WINDOW_SECS,
        }
    }
}

/// `[solve]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolveSection {
    /// Calibrate the skeleton to the subject on the first this many frames first.
    pub calibrate_frames: Option<usize>,
    /// Calibration settings.
    pub calibration: super::solve::CalibrationArgs,
    /// IK settings.
    pub ik: super::solve::IkArgs,
}

/// The default config with every field documented; [`ProcessConfig::default`] parses from
/// it (tested), so the two cannot drift apart.
pub const DEFAULT_CONFIG_TOML: &str = r#"# capture-solver process config. Every section holds the flags of the stage's own command
# (same names, underscores for dashes); a field left out takes the default shown here.

[input]
# Files this config names, relative to it (--centroids and --rig win when given).
# centroids = "centroids.cst"
# rig = "rig.json"

[reconstruct]
# labelled: triangulate by the centroids' labels; unlabelled: find correspondences among
# anonymous centroids; auto: labelled when most centroids carry a label.
mode = "auto"
# Fewest cameras per point.
min_cameras = 2
# Centroid noise per image axis, pixels. Left out: estimated from the take's first second
# (reported as reconstruction.sigma_px_estimated in report.json).
# sigma_px = 0.2
# A fixed residual gate, pixels: a view whose reprojection residual exceeds it is an
# outlier. Left out: a χ² test on the residual scaled by σ, at gate_false_rejection.
# gate_px = 1.0
# Probability that the χ² residual gate rejects a good view (1e-4: about 4.3 σ).
gate_false_rejection = 0.0001

[track]
# Smallest gate around a trajectory's prediction (noise floor), metres.
min_gate_m = 0.008
# Largest acceleration a constant-velocity prediction may miss, m/s² (the gate is at
# least this acceleration over one frame).
max_accel_m_s2 = 500.0
# Largest marker speed (gate of a trajectory's second point), m/s.
max_speed_m_s = 10.0
# A second candidate this close to the best ends the trajectory, metres (at least).
ambiguity_m = 0.002
# Gate in units of the trajectory's own prediction scale (RMS prediction error); 0: off.
gate_sigmas = 0.0
# Ambiguity margin in units of the trajectory's own prediction scale; 0: off.
ambiguity_sigmas = 0.0
# Span over which a trajectory's prediction scale is averaged, seconds.
scale_window_secs = 0.25
# Points closer than this are twins (one marker reported twice), not rivals, metres; 0: off.
coincident_m = 0.0

[label]
# Labels found in this leading span of the take are kept as seeds (at least one frame), s.
seed_secs = 0.0
# With a model: ignore the take's labels and find seeds from the model alone.
from_scratch = false
# Remove the trajectories no label fits instead of keeping them as *N.
drop_unlabelled = false
# With a model: refuse when the named trajectories' median normalised distance residual
# against the model exceeds this (another subject or marker set); 0 accepts any fit.
max_fit_z = 20.0
# When not 0, a label whose contradicting residuals all come from one partner is scored
# without it if at least this many other partners agree; 0 lets any of them refuse it.
one_partner_off_min_clean = 0

[fill]
# Methods offered each gap: rigid_body, pca, skeleton (needs --skeleton), pattern, spline.
# Each is tried on held-back stretches of the same marker; the least estimated error fills.
fill_methods = ["rigid_body", "pca", "skeleton", "pattern", "spline"]
# Longest gap filled at all, seconds, and the largest estimated RMS error of a fill, mm.
max_gap_secs = 1.0
max_fill_error_mm = 10.0
# Longest gap filled by each method, seconds.
rigid_max_gap_secs = 1.0
pca_max_gap_secs = 1.0
pattern_max_gap_secs = 1.0
spline_max_gap_secs = 0.5
skeleton_max_gap_secs = 1.0

[filter]
# -3 dB cut-off of the zero-lag Butterworth low-pass, Hz; 0 skips filtering.
cutoff_hz = 6.0
# Remove samples whose acceleration exceeds this before filling, m/s² (off when absent).
# spike_accel_m_s2 = 2000.0

[solve]
# Calibrate the skeleton to the subject (bone lengths, marker offsets) on the first N
# frames before solving (off when absent).
# calibrate_frames = 60

[solve.calibration]
# Segment scales, marker offsets and poses fitted together as one least-squares problem
# over this many frames spread over the calibration frames (see the README, "Subject
# calibration").
frames = 40
# One scale per axis of each segment instead of one per segment.
per_axis = false
# Spread of a measured marker about the model's (noise and skin motion), millimetres: how
# much the data weigh against the priors below.
measurement_sigma_mm = 2.0
# Prior: spread of each segment's scale about the subject's overall scale (fraction).
scale_sigma = 0.1
# Prior: spread of the difference between left and right scales (fraction).
symmetry_sigma = 0.03
# Prior: spread of each marker about its nominal place on its segment, millimetres.
marker_sigma_mm = 20.0
# The subject's overall scale, fixed (e.g. height / model height); estimated when absent.
# overall_scale = 1.0
# Warn when a segment's scale departs from the overall scale by more than this fraction,
# or a marker lands farther than warn_marker_mm from its nominal place.
warn_ratio = 0.15
warn_marker_mm = 50.0

[solve.ik]
# Most Levenberg-Marquardt iterations per frame.
max_iterations = 50
# A warm-started frame whose marker RMS exceeds 1.25 x the previous frame's RMS plus this
# allowance (or that stops at the iteration cap) is solved again from a cold start (the
# better fit is kept), millimetres.
cold_restart_mm = 5.0
# Weight of the smoothness term towards the previous frame's solution (per rad² or m² of
# coordinate change, against m² of marker residual); 0 disables it.
smoothness_weight = 0.0
# Weight factor of gap-filled marker samples in IK (measured ones weigh 1).
filled_weight = 0.2

[stream]
# Track, label, fill and filter work in windows of this many seconds, each with a few
# seconds of context either side (labels of the last 2 s seed the next window), so a take
# of any length holds only a window in memory; 0 works on the whole take at once.
window_secs = 20.0

[rigid]
# Props tracked as rigid bodies: definitions (prop.json, `capture-solver rigid define`),
# relative to this file. Their points are taken out of each frame before the body is
# tracked and labelled; poses go to <name>_poses.csv, markers to cleaned.c3d as prop:marker.
definitions = []
# True poses of each definition (truth_prop.csv, same order) for report.json's accuracy.
truth = []

[rigid.tracker]
# Largest difference of a pairwise distance from the definition's in a pattern search,
# and the tolerance of the symmetry check, metres.
distance_tolerance_m = 0.004
# Radius around each marker's predicted position searched while tracking, metres.
gate_m = 0.02
# χ² (3 degrees of freedom) gate of a marker's normalised residual; 21.1: 1e-4 false rejection.
outlier_chi2 = 21.1
# Fewest markers that make a pose while tracking, and when a prop is found anew by its
# pattern (more: three body markers can match three of a prop's distances by chance).
min_markers = 3
min_markers_search = 4
# Frames a lost prop is predicted from its last pose before its pattern is searched anew.
max_coast_frames = 3

[face]
# A face model (face.json, schema capture-solver/face/v1), relative to this file: the face
# is solved to blend-shape weights when it is given (face_weights.csv, face_residuals.csv,
# head.glb with a morph-target weights animation, report.json's face).
# model = "face.json"
# A labelled take (.c3d, .trc, points.csv) holding the face's markers by name (a `Subject:`
# prefix is matched); left out: this run's cleaned.c3d.
# markers = "face_markers.c3d"
# True weights (truth_face.csv) for report.json's face.weights_rmse.
# truth = "truth_face.csv"

[face.solver]
# Weight of the temporal smoothness term λ|w − w_prev|², in mm² of marker residual per
# unit² of weight change; 0 disables it.
smoothness_mm2 = 1.0
# Fewest stabilising markers (forehead, temples, nose bridge) that make a frame's head motion.
min_stabilising = 3
# Most active-set iterations of the bounded (0 ≤ w ≤ 1) solve per frame.
max_iterations = 50
# Refinements after the stabilising markers' fit: the head's motion again from every marker
# against the model at the current weights, then the weights again; 0: stabilising only.
refine_iterations = 3
"#;

impl ProcessConfig {
    /// Reads a config file, naming it (and TOML's line and column) on error.
    pub fn load(path: &Path) -> Result<Self> {
        let text = io::read_text(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses config text; `what` (the file's name) starts the message of an error, which
    /// carries TOML's line and column.
    pub fn parse(text: &str, what: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| anyhow::anyhow!("{what}: {e}"))
    }

    /// Checks the stages' settings (tracking, labelling, gap filling, filtering, the face
    /// solver), as `process` does before any work starts; `what` names the config file.
    pub fn check(&self, what: &str) -> Result<()> {
        self.track.config()?;
        self.label.validate()?;
        self.fill.config()?;
        self.filter.config()?;
        self.face
            .solver
            .validate()
            .with_context(|| what.to_owned())?;
        Ok(())
    }
}

/// The settings the demo runs its stages with, as a `process` config: unlabelled
/// reconstruction, gaps filled without the skeleton (the demo fills from the solution
/// after IK), no filter before IK. `process --config demo-out/settings.toml` on the demo's
/// files reproduces its labelling and IK.
pub fn demo_settings() -> ProcessConfig {
    let mut c = ProcessConfig::default();
    c.reconstruct.mode = "unlabelled".into();
    c.fill.fill_methods = ["rigid_body", "pca", "pattern", "spline"]
        .map(String::from)
        .to_vec();
    c.filter.cutoff_hz = 0.0;
    c
}

/// Writes the settings a run used as `settings.toml` in `out` (read by the report, and
/// usable as a `process --config`).
pub fn write_settings(out: &Path, config: &ProcessConfig) -> Result<PathBuf> {
    let path = out.join("settings.toml");
    let text = toml::to_string(config).context("serialising the settings")?;
    write_text_atomic(
        &path,
        &format!(
            "# The stage settings of this run (a `capture-solver process --config` file).\n{text}"
        ),
    )?;
    Ok(path)
}

/// The default config text, [`DEFAULT_CONFIG_TOML`].
pub fn default_config_text() -> String {
    DEFAULT_CONFIG_TOML.to_owned()
}

/// Frames per run handed from reconstruction to the stages after it.
const RUN_FRAMES: usize = 256;

/// Runs reconstruction may be ahead of the stages after it.
const RUN_QUEUE: usize = 4;

/// Runs `process`.
pub fn run(args: &ProcessArgs) -> Result<()> {
    if args.print_config {
        print!("{}", default_config_text());
        return Ok(());
    }
    let start = Instant::now();
    let config = match &args.config {
        Some(p) => ProcessConfig::load(p)?,
        None => ProcessConfig::default(),
    };
    let base = args
        .config
        .as_deref()
        .and_then(Path::parent)
        .unwrap_or(Path::new(""));
    let from_config = |flag: &Option<PathBuf>, field: &Option<String>| {
        flag.clone()
            .or_else(|| field.as_ref().map(|p| base.join(p)))
    };
    let centroids = from_config(&args.centroids, &config.input.centroids);
    let rig_path = from_config(&args.rig, &config.input.rig);
    let (Some(centroids), Some(rig_path), Some(out)) = (&centroids, &rig_path, &args.out) else {
        bail!(
            "process needs --centroids and --rig (or [input] centroids and rig in the config) \
             and --out (or --print-config)"
        );
    };
    let mut props = super::rigid::Props::load(&config.rigid, base)?;
    let face = super::face::prepare_face(&config.face, base)?;
    let mut inputs: Vec<&Path> = vec![centroids, rig_path];
    inputs.extend(args.model.as_deref());
    inputs.extend(args.skeleton.as_deref());
    inputs.extend(args.config.as_deref());
    let cleaned_path = super::out_file(out, "cleaned.c3d", &inputs)?;
    let report_path = super::out_file(out, "report.json", &inputs)?;
    // A config read from the output folder would be overwritten by this run's settings.
    super::out_file(out, "settings.toml", &inputs)?;
    let model = args
        .model
        .as_deref()
        .map(|p| -> Result<LabelModel> {
            LabelModel::from_json(&io::read_text(p)?).with_context(|| format!("{}", p.display()))
        })
        .transpose()?;
    let skeleton = args
        .skeleton
        .as_deref()
        .map(track::load_skeleton)
        .transpose()?;
    // Settings are checked before any work starts.
    config.check(
        &args
            .config
            .as_deref()
            .map_or_else(String::new, |p| p.display().to_string()),
    )?;
    let ik = config.solve.ik.config();

    let rig = super::load_rig(rig_path)?;
    let stages = CleanStages {
        model: model.as_ref(),
        skeleton: skeleton.as_ref(),
        label: config.label.clone(),
        track: config.track.clone(),
        fill: config.fill.clone(),
        filter: config.filter.clone(),
        track_anonymous: true,
        window_secs: config.stream.window_secs,
        swaps: std::cell::RefCell::default(),
        fits: std::cell::RefCell::default(),
        fill_report: std::cell::RefCell::default(),
    };
    // Reconstruction hands runs of frames to the chain of stages after it as it goes; what
    // the chain hands on goes to cleaned.c3d as it comes (and is kept for IK when there is
    // a skeleton to solve).
    let mut chain = track::clean_chain(&stages)?;
    let solve_options = super::solve::SolveOptions {
        marker_map: None,
        keep_prefixes: false,
        calibrate_frames: config.solve.calibrate_frames,
        calibration: config.solve.calibration.config(),
        ik,
        threads: None,
        glb_markers: false,
    };
    let cleaned_name = cleaned_path.display().to_string();
    let solve = skeleton
        .clone()
        .map(|sk| super::solve::SolveStream::new(sk, &solve_options, out, &cleaned_name))
        .transpose()?;
    // With props, the take is kept whole: their markers join it at the end.
    let mut sink = Cleaned::new(&cleaned_path, solve, props.is_none())?;
    let mut samples_in = 0usize;
    // Reading and reconstruction run on a thread of their own, handing runs of frames to
    // the stages on this one through a short queue: the two overlap, and the runs keep
    // their order, so the output is the same as one after the other.
    let (tx, rx) = std::sync::mpsc::sync_channel::<crate::track::take::MarkerTake>(RUN_QUEUE);
    // The reader's thread is not one of the pool this command runs in (`--threads`), so it
    // gets a pool of its own of the same size: without one its parallel work would run on
    // rayon's global pool, one thread per core, whatever the thread count asked for.
    let reader_pool = rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .thread_name(|i| format!("reconstruct-{i}"))
        .build()
        .context("starting the reconstruction's threads")?;
    let (reconstructed, staged) = std::thread::scope(|scope| {
        let reader = scope.spawn(|| {
            let t = Instant::now();
            let r = reader_pool.install(|| {
                super::reconstruct_runs_with(
                    &rig,
                    rig_path,
                    centroids,
                    &config.reconstruct,
                    RUN_FRAMES,
                    |points| match props.as_mut() {
                        Some(p) => p.stage_mut().push(points),
                        None => points,
                    },
                    |run| {
                        tx.send(run)
                            .map_err(|_| anyhow::anyhow!("the stages after reconstruction stopped"))
                    },
                )
            });
            drop(tx);
            r.map(|r| (r, t.elapsed().as_secs_f64()))
        });
        let staged = (|| -> Result<()> {
            let rx = rx;
            for run in rx {
                samples_in += run.present();
                sink.take(chain.push(run)?)?;
            }
            Ok(())
        })();
        let reconstructed = reader
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("reconstruction stopped unexpectedly")));
        (reconstructed, staged)
    });
    staged?;
    let ((info, rec, mode), rec_secs) = reconstructed?;
    println!(
        "reconstructed {} frames ({mode:?}): {} points, mean residual {} px, {}",
        rec.frames,
        rec.points(),
        rec.mean_residual_px()
            .map_or("-".into(), |r| format!("{r:.3}")),
        super::sigma_summary(&rec)
    );
    let t = Instant::now();
    sink.take(chain.finish()?)?;
    drop(chain);
    if let Some(r) = stages.fill_report.borrow().as_ref() {
        track::print_fill(r);
    }
    let clean_secs = t.elapsed().as_secs_f64();
    if sink.frames == 0 {
        bail!("{}: no frames", centroids.display());
    }
    let names: Vec<String> = sink.names.clone();
    let (counts, unnamed_samples, fill_rows) = (
        sink.counts,
        sink.unnamed_samples,
        std::mem::take(&mut sink.fill_rows),
    );
    let solve = sink.solve.take();
    let preview = std::mem::take(&mut sink.preview);
    let kept = std::mem::take(&mut sink.kept);
    if let Some(w) = sink.writer.take() {
        w.finish()?;
        track::write_fill_table_rows(&cleaned_path, &fill_rows)?;
    }
    let mut prop_tracks = Vec::new();
    let mut prop_entries = None;
    let mut prop_files = Vec::new();
    let mut rotation_warning = None;
    if let Some(p) = props {
        // The body's take is solved as it is; cleaned.c3d also holds the props' markers.
        let mut with_props = crate::pipeline::join(kept)?
            .with_context(|| format!("{}: no frames", centroids.display()))?;
        let (entries, files, tracks) = p.finish(&mut with_props, out)?;
        // The poses also go to cleaned.c3d's ROTATION section, frame by frame.
        let (first, frames) = (with_props.first_frame, with_props.frames);
        rotation_warning = track::save_take_with_rotations(&cleaned_path, &with_props, |k| {
            super::rigid::rotation_data(&tracks, first, frames, k)
        })?;
        for e in &entries {
            println!(
                "prop {}: {} of {} frames tracked ({} from a pattern search), {} outlying markers dropped",
                e.name, e.frames_tracked, rec.frames, e.frames_searched, e.outliers_dropped
            );
        }
        prop_entries = Some(entries);
        prop_files = files;
        prop_tracks = tracks;
    }
    let mut written = vec![track::written_take(&cleaned_path)];
    written.extend(prop_files.iter().map(|p| p.display().to_string()));

    let mut report = Report::new();
    if let Some(w) = rotation_warning {
        eprintln!("warning: {w}");
        report.warnings.push(w);
    }
    report.input.frames = Some(rec.frames);
    report.input.cameras = Some(rig.cameras.len());
    let named = names
        .iter()
        .filter(|n| !crate::track::unnamed::is_unnamed(n))
        .count();
    report.input.markers = Some(named);
    report.input.rate_hz = Some(info.rate_hz);
    report.reconstruction.mean_residual_px = rec.mean_residual_px();
    report.reconstruction.sigma_px = Some(rec.sigma_px);
    report.reconstruction.sigma_px_estimated = rec.sigma_px_estimated();
    report.reconstruction.frames_per_second = Some(rec.frames as f64 / rec_secs.max(1e-9));
    if model.is_some() || skeleton.is_some() {
        report.labelling.frames_per_second = Some(rec.frames as f64 / clean_secs.max(1e-9));
    }
    report.labelling.unnamed_trajectories = Some(names.len() - named);
    if model.is_some() {
        report.labelling.swaps_fixed = Some(stages.swaps.take());
        let fits = stages.fits.take();
        let (median, _, low) = crate::io::report::label_fit_summary(&fits);
        report.labelling.fit_median_z = median;
        report.labelling.low_confidence_samples = Some(low);
        let table = out.join("labels.csv");
        crate::io::write_text_atomic(&table, &crate::io::report::label_fits_csv(&fits))?;
        report.labelling.trajectories_file = Some("labels.csv".into());
        written.push(table.display().to_string());
    }
    report.labelling.unnamed_samples = Some(unnamed_samples);
    if let Some(fr) = stages.fill_report.take() {
        report.gap_fill = crate::io::report::GapFillSection::from_fill(&fr);
    }
    report.gap_fill.filled_samples = Some(counts.filled() - counts.imported);
    println!(
        "cleaned: {} named markers and {} unnamed trajectories (*N); {} samples in, {} measured + {} filled out",
        report.input.markers.unwrap_or(0),
        names.len() - named,
        samples_in,
        counts.measured,
        counts.filled()
    );
    if let Some(stream) = solve {
        let s = stream.finish()?;
        report.ik.marker_rms_mm = s.marker_rms_mm;
        report.ik.marker_max_mm = s.marker_max_mm;
        report.ik.frames_per_second = Some(s.frames as f64 / s.secs.max(1e-9));
        report.warnings.extend(s.warnings.iter().cloned());
        written.extend(s.written.iter().map(|p| p.display().to_string()));
    }
    if !prop_tracks.is_empty() {
        let glb = super::rigid::write_glb(out, &prop_tracks, info.rate_hz, skeleton.is_some())?;
        if !written.contains(&glb) {
            written.push(glb);
        }
    }
    report.rigid_bodies = prop_entries;
    if let Some(face) = face {
        let (entry, files) = super::face::run_face(face, &config.face, base, &cleaned_path, out)?;
        report.face = Some(entry);
        written.extend(files.iter().map(|p| p.display().to_string()));
    }
    report.timing.total_seconds = Some(start.elapsed().as_secs_f64());
    // Paths the config named are relative to it; the settings file lives elsewhere.
    let mut used = config.clone();
    let absolute = |p: &String| {
        std::path::absolute(base.join(p)).map_or_else(|_| p.clone(), |a| a.display().to_string())
    };
    used.input.centroids = used.input.centroids.as_ref().map(absolute);
    used.input.rig = used.input.rig.as_ref().map(absolute);
    used.rigid.definitions = used.rigid.definitions.iter().map(absolute).collect();
    used.rigid.truth = used.rigid.truth.iter().map(absolute).collect();
    used.face.model = used.face.model.as_ref().map(absolute);
    used.face.markers = used.face.markers.as_ref().map(absolute);
    used.face.truth = used.face.truth.as_ref().map(absolute);
    written.push(write_settings(out, &used)?.display().to_string());
    write_text_atomic(&report_path, &report.to_json())?;
    written.push(report_path.display().to_string());
    println!("wrote {}", written.join(", "));
    super::report::write_report_with(out, preview.take())?;
    Ok(())
}

/// Where the chain's output goes: cleaned.c3d (streamed), its fill table, the counts the
/// report gives, and, with a skeleton, IK as the frames come.
struct Cleaned<'a> {
    /// cleaned.c3d as it comes; `None`: the runs are kept in `kept` instead.
    writer: Option<crate::io::c3d::C3dStreamWriter>,
    kept: Vec<crate::track::take::MarkerTake>,
    /// Marker names so far (the union of the runs', in order of first appearance).
    names: Vec<String>,
    /// Frames so far.
    frames: usize,
    fill_rows: String,
    counts: crate::track::take::SampleCounts,
    unnamed_samples: usize,
    solve: Option<super::solve::SolveStream<'a>>,
    preview: Preview,
}

/// Most frames of the thinned copy of the cleaned take the report page draws.
const PREVIEW_FRAMES: usize = 8192;

/// An evenly thinned copy of a take as it streams by: every `stride`-th frame, the stride
/// doubling whenever more than [`PREVIEW_FRAMES`] frames are kept. A kept frame holds its
/// present samples only, and each run's names are kept once, so the copy costs
/// O(frames kept × markers present), however many trajectories the take has had.
#[derive(Default)]
struct Preview {
    stride: usize,
    seen: usize,
    rate_hz: f64,
    /// Names of each run that had a frame kept.
    runs: Vec<Vec<String>>,
    /// Per kept frame: its frame number, its run, and its present samples.
    frames: Vec<PreviewFrame>,
}

struct PreviewFrame {
    frame: u32,
    run: usize,
    samples: Vec<PreviewSample>,
}

/// A present sample of a kept frame.
#[derive(Clone, Copy)]
struct PreviewSample {
    p: glam::DVec3,
    provenance: crate::track::take::Provenance,
    /// As the take stores it (32 bits).
    fill_error_m: Option<f32>,
    /// Index in the run's names.
    marker: u32,
}

impl Preview {
    fn add(&mut self, run: &crate::track::take::MarkerTake) {
        self.stride = self.stride.max(1);
        self.rate_hz = run.rate_hz;
        let mut run_index = None;
        for f in 0..run.frames {
            if (self.seen + f) % self.stride == 0 {
                let r = *run_index.get_or_insert_with(|| {
                    self.runs.push(run.names.clone());
                    self.runs.len() - 1
                });
                let mut samples: Vec<PreviewSample> = (0..run.markers())
                    .filter_map(|m| {
                        Some(PreviewSample {
                            p: run.position(m, f)?,
                            provenance: run.provenance(m, f),
                            fill_error_m: run.fill_error_m(m, f).map(|e| e as f32),
                            marker: m as u32,
                        })
                    })
                    .collect();
                samples.shrink_to_fit();
                self.frames.push(PreviewFrame {
                    frame: run.first_frame + f as u32,
                    run: r,
                    samples,
                });
            }
            if self.frames.len() > PREVIEW_FRAMES {
                self.frames = std::mem::take(&mut self.frames)
                    .into_iter()
                    .step_by(2)
                    .collect();
                self.stride *= 2;
            }
        }
        self.seen += run.frames;
    }

    /// The kept frames as one take at the thinned rate (names: the union of the names of the
    /// runs the kept frames come from, in order of first appearance, as joining the kept
    /// frames would give).
    fn take(self) -> Option<crate::track::take::MarkerTake> {
        let first = self.frames.first()?.frame;
        let mut names: Vec<String> = Vec::new();
        let mut index: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
        let mut columns: Vec<Option<Vec<usize>>> = vec![None; self.runs.len()];
        for f in &self.frames {
            if columns[f.run].is_some() {
                continue;
            }
            let cols = self.runs[f.run]
                .iter()
                .map(|n| {
                    *index.entry(n.as_str()).or_insert_with(|| {
                        names.push(n.clone());
                        names.len() - 1
                    })
                })
                .collect();
            columns[f.run] = Some(cols);
        }
        let mut t = crate::track::take::MarkerTake::new(names, self.frames.len(), self.rate_hz);
        t.first_frame = first;
        t.rate_hz /= self.stride as f64;
        for (k, f) in self.frames.iter().enumerate() {
            let Some(cols) = columns[f.run].as_ref() else {
                continue;
            };
            for s in &f.samples {
                if let Some(&c) = cols.get(s.marker as usize) {
                    t.set(c, k, s.p, s.provenance);
                    t.set_fill_error_m(c, k, s.fill_error_m.map(f64::from));
                }
            }
        }
        Some(t)
    }
}

impl<'a> Cleaned<'a> {
    fn new(
        path: &Path,
        solve: Option<super::solve::SolveStream<'a>>,
        stream: bool,
    ) -> Result<Self> {
        Ok(Self {
            writer: stream
                .then(|| crate::io::c3d::C3dStreamWriter::create(path, crate::io::c3d::UpAxis::Z))
                .transpose()?,
            kept: Vec::new(),
            names: Vec::new(),
            frames: 0,
            fill_rows: String::new(),
            counts: crate::track::take::SampleCounts::default(),
            unnamed_samples: 0,
            solve,
            preview: Preview::default(),
        })
    }

    fn take(&mut self, runs: Vec<crate::track::take::MarkerTake>) -> Result<()> {
        for run in runs {
            self.counts += run.counts();
            self.unnamed_samples += (0..run.markers())
                .filter(|&m| crate::track::unnamed::is_unnamed(&run.names[m]))
                .map(|m| run.trajectory(m).iter().flatten().count())
                .sum::<usize>();
            for n in &run.names {
                if !self.names.contains(n) {
                    self.names.push(n.clone());
                }
            }
            self.fill_rows
                .push_str(&track::fill_table_rows(&run, self.frames));
            self.frames += run.frames;
            self.preview.add(&run);
            match &mut self.writer {
                Some(w) => w.push(&track::c3d_from_take(&run))?,
                None => self.kept.push(run.clone()),
            }
            if let Some(k) = &mut self.solve {
                k.push(run)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_printed_config_is_the_default_and_names_every_field() {
        let text = default_config_text();
        let parsed: ProcessConfig = toml::from_str(&text).expect("parses");
        assert_eq!(parsed, ProcessConfig::default());
        let full = toml::to_string(&ProcessConfig::default()).expect("serialises");
        for line in full.lines() {
            if let Some((key, _)) = line.split_once(" = ") {
                assert!(
                    text.contains(&format!("{key} = ")) || text.contains(&format!("# {key} = ")),
                    "{key} is not documented in the printed config"
                );
            }
        }
    }

    #[test]
    fn written_settings_read_back_as_the_same_config() {
        let dir = std::env::temp_dir().join(format!("process-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = write_settings(&dir, &demo_settings()).expect("writes");
        assert_eq!(ProcessConfig::load(&path).expect("reads"), demo_settings());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn an_unknown_field_is_an_error_naming_the_file() {
        let dir = std::env::temp_dir().join(format!("process-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = dir.join("bad.toml");
        std::fs::write(&p, "[track]\nmin_gate = 0.01\n").expect("writes");
        let e = ProcessConfig::load(&p).expect_err("unknown field");
        let msg = format!("{e:#}");
        assert!(
            msg.contains("bad.toml") && msg.contains("min_gate"),
            "{msg}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
