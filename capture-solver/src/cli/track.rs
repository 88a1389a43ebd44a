//! `capture-solver track | label-train | label | fill | filter | clean`, and the tracking,
//! labelling and gap-fill stage of `demo`.
//!
//! Takes are read and written as C3D (`.c3d`) or OpenSim TRC (`.trc`, Y up), chosen by
//! extension. A C3D output made from a C3D input keeps every parameter of the input.
//! Anonymous trajectories are named `*0`, `*1`, … as motion-capture software names
//! unlabelled trajectories.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Subcommand;

use crate::io::c3d::{self, C3dFile, C3dMarkers, SampleKind, UpAxis};
use crate::io::report::Report;
use crate::io::trc::{self, TrcUnits};
use crate::io::{self as cio, write_text_atomic};
use crate::reconstruct::labelled::PointFrame;
use crate::reconstruct::pipeline::{Mode, ReconstructConfig};
use crate::skeleton::ik::IkConfig;
use crate::skeleton::Skeleton;
use crate::synthetic::{self, Scene};
use crate::track::autolabel::{apply_seeds, find_seeds, AutoSeedConfig};
use crate::track::cloud::{labelled_take, PointCloudTake};
use crate::track::fill::{fill_gaps, fill_gaps_with, FillConfig, FillReport, SkeletonSolution};
use crate::track::filter::{butterworth, detect_spikes, FilterConfig};
use crate::track::label::{label, LabelConfig, LabelModel};
use crate::track::link::{link, LinkConfig, Trajectories};
use crate::track::metrics::{score, truth_by_distance};
use crate::track::skeleton_label::{label_with_skeleton, SkeletonLabelConfig};
use crate::track::take::{FillMethod, MarkerTake, Provenance};

/// Tracking, labelling, gap-filling and filtering commands.
#[derive(Debug, Subcommand)]
pub enum TrackCommand {
    /// Links the points of a take into anonymous trajectories (`*0`, `*1`, …), ignoring
    /// its labels.
    Track {
        /// Input take (.c3d or .trc).
        take: PathBuf,
        /// Output take (.c3d or .trc).
        #[arg(long)]
        out: PathBuf,
    },
    /// Learns a labelling model (marker-distance statistics) from labelled takes.
    LabelTrain {
        /// Labelled takes (.c3d or .trc) naming the same markers.
        #[arg(required = true)]
        takes: Vec<PathBuf>,
        /// Output model (JSON).
        #[arg(long)]
        out: PathBuf,
        /// Use only the first this many seconds of each take.
        #[arg(long)]
        secs: Option<f64>,
    },
    /// Labels a take with a model, or by fitting the subject's skeleton: re-tracks its
    /// points, keeps the labels of its first `--seed-secs` as seeds and names the rest;
    /// ghosts stay unlabelled.
    Label {
        /// Input take (.c3d or .trc).
        take: PathBuf,
        /// Labelling model from `label-train`.
        #[arg(
            long,
            required_unless_present = "skeleton",
            conflicts_with = "skeleton"
        )]
        model: Option<PathBuf>,
        /// The subject's skeleton (`skeleton.json` with its markers): labels by fitting it
        /// to the points frame by frame (the seeds must name at least 3 of its markers).
        #[arg(long)]
        skeleton: Option<PathBuf>,
        /// Output take (.c3d or .trc).
        #[arg(long)]
        out: PathBuf,
        /// Labels found in this leading span are kept as seeds (at least the first frame).
        #[arg(long, default_value_t = 0.0)]
        seed_secs: f64,
        /// With `--model`: ignore the take's labels and find seeds from the model alone
        /// (also done when the take carries no label of the model's markers).
        #[arg(long, conflicts_with = "skeleton")]
        from_scratch: bool,
    },
    /// Fills gaps (rigid body, skeleton with `--skeleton`, pattern, spline), flagging every
    /// filled sample.
    Fill {
        /// Input take (.c3d or .trc).
        take: PathBuf,
        /// Output take (.c3d or .trc).
        #[arg(long)]
        out: PathBuf,
        /// The subject's skeleton (`skeleton.json`): solved on the take, it fills gaps where
        /// a rigid body cannot.
        #[arg(long)]
        skeleton: Option<PathBuf>,
        /// Largest gap per fill method.
        #[command(flatten)]
        limits: FillLimits,
    },
    /// Zero-lag Butterworth low-pass over runs of present samples, never across gaps.
    Filter {
        /// Input take (.c3d or .trc).
        take: PathBuf,
        /// Output take (.c3d or .trc).
        #[arg(long)]
        out: PathBuf,
        /// −3 dB cut-off, Hz.
        #[arg(long, default_value_t = 6.0)]
        cutoff_hz: f64,
        /// Remove samples whose acceleration exceeds this (m/s²) before filtering.
        #[arg(long)]
        spike_accel_m_s2: Option<f64>,
    },
    /// Cleans a take: (with `--model` or `--skeleton`) track and label, then fill, then
    /// filter.
    Clean {
        /// Input take (.c3d or .trc).
        take: PathBuf,
        /// Output take (.c3d or .trc).
        #[arg(long)]
        out: PathBuf,
        /// Labelling model; without it (and without `--skeleton`) the take's labels are kept.
        #[arg(long)]
        model: Option<PathBuf>,
        /// The subject's skeleton (`skeleton.json`): labels by fitting it when no `--model`
        /// is given, and fills gaps from its solution where a rigid body cannot.
        #[arg(long)]
        skeleton: Option<PathBuf>,
        /// With `--model`: labels in this leading span are seeds.
        #[arg(long, default_value_t = 0.0)]
        seed_secs: f64,
        /// With `--model`: ignore the take's labels and find seeds from the model alone.
        #[arg(long, requires = "model")]
        from_scratch: bool,
        /// −3 dB cut-off of the final filter, Hz; 0 skips filtering.
        #[arg(long, default_value_t = 6.0)]
        cutoff_hz: f64,
        /// Remove samples whose acceleration exceeds this (m/s²) before filling.
        #[arg(long)]
        spike_accel_m_s2: Option<f64>,
        /// Largest gap per fill method.
        #[command(flatten)]
        limits: FillLimits,
    },
}

/// Largest gap per fill method.
// The fields are the command-line flags `--*-max-gap-secs`; the shared postfix is the unit.
#[allow(clippy::struct_field_names)]
#[derive(Debug, Clone, clap::Args)]
pub struct FillLimits {
    /// Longest gap filled by a rigid body, seconds.
    #[arg(long, default_value_t = 1.0)]
    rigid_max_gap_secs: f64,
    /// Longest gap filled from a pattern donor, seconds.
    #[arg(long, default_value_t = 0.5)]
    pattern_max_gap_secs: f64,
    /// Longest gap filled by a spline, seconds.
    #[arg(long, default_value_t = 0.2)]
    spline_max_gap_secs: f64,
    /// Longest gap filled from a solved skeleton (with `--skeleton`), seconds.
    #[arg(long, default_value_t = 1.0)]
    skeleton_max_gap_secs: f64,
}

impl FillLimits {
    fn config(&self) -> FillConfig {
        FillConfig {
            rigid_max_gap_secs: self.rigid_max_gap_secs,
            pattern_max_gap_secs: self.pattern_max_gap_secs,
            spline_max_gap_secs: self.spline_max_gap_secs,
            skeleton_max_gap_secs: self.skeleton_max_gap_secs,
            ..FillConfig::default()
        }
    }
}

/// Runs a command.
pub fn run(command: TrackCommand) -> Result<()> {
    match command {
        TrackCommand::Track { take, out } => {
            let (t, src) = load_take(&take)?;
            let cloud = PointCloudTake::from_marker_take(&t, 0);
            let (tracks, r) = link(&cloud, &LinkConfig::default())?;
            let anon = anonymous_take(&cloud, &tracks, &t);
            save_take(&out, &anon, src.as_ref())?;
            println!(
                "{} trajectories ({} ended at an ambiguity) from {} points in {} frames",
                r.trajectories,
                r.ambiguous_ends,
                cloud.len(),
                cloud.frames()
            );
            Ok(())
        }
        TrackCommand::LabelTrain { takes, out, secs } => {
            let mut loaded = Vec::new();
            for p in &takes {
                let (mut t, _) = load_take(p)?;
                if let Some(s) = secs {
                    t = leading(&t, s);
                }
                loaded.push(t);
            }
            let refs: Vec<&MarkerTake> = loaded.iter().collect();
            let model = LabelModel::train(&refs).with_context(|| {
                format!(
                    "training on {}",
                    takes
                        .iter()
                        .map(|p| p.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
            write_text_atomic(&out, &model.to_json())?;
            println!(
                "model of {} markers from {} take(s) written to {}",
                model.names.len(),
                takes.len(),
                out.display()
            );
            Ok(())
        }
        TrackCommand::Label {
            take,
            model,
            skeleton,
            out,
            seed_secs,
            from_scratch,
        } => {
            let (t, src) = load_take(&take)?;
            let labelled = match (model, skeleton) {
                (Some(m), _) => relabel(&t, &load_model(&m)?, seed_secs, from_scratch)?,
                (None, Some(s)) => relabel_with_skeleton(&t, &load_skeleton(&s)?, seed_secs)?,
                (None, None) => bail!("label needs --model or --skeleton"),
            };
            save_take(&out, &labelled, src.as_ref())?;
            Ok(())
        }
        TrackCommand::Fill {
            take,
            out,
            skeleton,
            limits,
        } => {
            let (mut t, src) = load_take(&take)?;
            let sk = skeleton.as_deref().map(load_skeleton).transpose()?;
            let r = fill_take(&mut t, &limits.config(), sk.as_ref())?;
            print_fill(&r);
            save_take(&out, &t, src.as_ref())
        }
        TrackCommand::Filter {
            take,
            out,
            cutoff_hz,
            spike_accel_m_s2,
        } => {
            let (mut t, src) = load_take(&take)?;
            if let Some(a) = spike_accel_m_s2 {
                remove_spikes(&mut t, a)?;
            }
            let r = butterworth(
                &mut t,
                &FilterConfig {
                    cutoff_hz,
                    ..FilterConfig::default()
                },
            )?;
            println!(
                "filtered {} runs ({} samples) at {cutoff_hz} Hz; {} runs too short",
                r.runs_filtered, r.samples_filtered, r.runs_skipped
            );
            save_take(&out, &t, src.as_ref())
        }
        TrackCommand::Clean {
            take,
            out,
            model,
            skeleton,
            seed_secs,
            from_scratch,
            cutoff_hz,
            spike_accel_m_s2,
            limits,
        } => {
            let (mut t, src) = load_take(&take)?;
            let sk = skeleton.as_deref().map(load_skeleton).transpose()?;
            match (model, &sk) {
                (Some(m), _) => t = relabel(&t, &load_model(&m)?, seed_secs, from_scratch)?,
                (None, Some(sk)) => t = relabel_with_skeleton(&t, sk, seed_secs)?,
                (None, None) => {}
            }
            if let Some(a) = spike_accel_m_s2 {
                remove_spikes(&mut t, a)?;
            }
            let r = fill_take(&mut t, &limits.config(), sk.as_ref())?;
            print_fill(&r);
            if cutoff_hz > 0.0 {
                butterworth(
                    &mut t,
                    &FilterConfig {
                        cutoff_hz,
                        ..FilterConfig::default()
                    },
                )?;
            }
            save_take(&out, &t, src.as_ref())
        }
    }
}

fn print_fill(r: &FillReport) {
    let per: Vec<String> = FillMethod::ALL
        .iter()
        .zip(r.samples_filled)
        .filter(|(_, n)| *n > 0)
        .map(|(m, n)| format!("{} {n}", m.name()))
        .collect();
    println!(
        "{} of {} gaps filled ({} samples: {}); {} left",
        r.gaps - r.gaps_unfilled,
        r.gaps,
        r.filled_samples(),
        if per.is_empty() {
            "-".to_owned()
        } else {
            per.join(", ")
        },
        r.gaps_unfilled
    );
}

fn remove_spikes(t: &mut MarkerTake, accel_m_s2: f64) -> Result<()> {
    let spikes = detect_spikes(t, accel_m_s2)?;
    for s in &spikes {
        t.clear(s.marker, s.frame);
    }
    println!("{} spikes removed (> {accel_m_s2} m/s²)", spikes.len());
    Ok(())
}

/// The first `secs` seconds of a take.
fn leading(t: &MarkerTake, secs: f64) -> MarkerTake {
    let frames = ((secs * t.rate_hz).round().max(1.0) as usize).min(t.frames);
    let mut out = MarkerTake::new(t.names.clone(), frames, t.rate_hz);
    out.first_frame = t.first_frame;
    for m in 0..t.markers() {
        for f in 0..frames {
            if let Some(p) = t.position(m, f) {
                out.set(m, f, p, t.provenance(m, f));
            }
        }
    }
    out
}

fn load_skeleton(path: &Path) -> Result<Skeleton> {
    Skeleton::from_json(&cio::read_text(path)?).with_context(|| format!("{}", path.display()))
}

/// Fills a take's gaps; with a skeleton, solved on the take first, the skeleton fill is
/// tried where a rigid body cannot fill.
fn fill_take(
    t: &mut MarkerTake,
    config: &FillConfig,
    skeleton: Option<&Skeleton>,
) -> Result<FillReport> {
    let solution = skeleton.map(|sk| {
        let s = SkeletonSolution::solve(sk, t, 0..t.frames, &IkConfig::default());
        let (rms, _) = s.solution.marker_rms_max_m();
        println!(
            "skeleton solved on {} frames, marker RMS {} mm",
            s.solution.frame_count(),
            rms.map_or("-".to_owned(), |r| format!("{:.2}", r * 1e3))
        );
        s
    });
    Ok(fill_gaps_with(t, config, solution.as_ref())?)
}

fn load_model(path: &Path) -> Result<LabelModel> {
    let text = cio::read_text(path)?;
    LabelModel::from_json(&text).with_context(|| format!("{}", path.display()))
}

/// Re-tracks and labels a take: labels of the model's markers in the first
/// `seed_secs` (at least one frame) are seeds. With `from_scratch`, or when there is no
/// such label, seeds are found from the model alone
/// ([`crate::track::autolabel::find_seeds`] over the first second).
pub fn relabel(
    t: &MarkerTake,
    model: &LabelModel,
    seed_secs: f64,
    from_scratch: bool,
) -> Result<MarkerTake> {
    let seed_frames = ((seed_secs * t.rate_hz).round() as usize).max(1);
    let to_model: Vec<Option<u32>> = t
        .names
        .iter()
        .map(|n| model.names.iter().position(|m| m == n).map(|i| i as u32))
        .collect();
    let mut cloud = PointCloudTake::from_marker_take(t, seed_frames);
    for l in &mut cloud.labels {
        *l = if from_scratch {
            None
        } else {
            l.and_then(|m| to_model.get(m as usize).copied().flatten())
        };
    }
    if cloud.labels.iter().all(Option::is_none) {
        let config = AutoSeedConfig {
            search_frames: (t.rate_hz.round() as usize).max(1),
            ..AutoSeedConfig::default()
        };
        let Some(seed) = find_seeds(&cloud, model, &LabelConfig::default(), &config)? else {
            bail!(
                "no seed labels: the take carries no label of the model's {} markers in its \
                 first {seed_frames} frame(s), and no frame of its first second matches at \
                 least {} of them",
                model.names.len(),
                config.min_labels
            );
        };
        println!(
            "seeds from the model: frame {} names {} points (best different hypothesis: {})",
            seed.frame,
            seed.labels.len(),
            seed.runner_up
        );
        apply_seeds(&mut cloud, &seed);
    }
    let (tracks, lr) = link(&cloud, &LinkConfig::default())?;
    let out = label(&cloud, &tracks, model, &LabelConfig::default())?;
    let r = out.report;
    println!(
        "{} trajectories: {} seeded, {} labelled by the model, {} unlabelled, {} swaps fixed",
        lr.trajectories, r.seeded, r.by_model, r.unlabelled, r.swaps_fixed
    );
    Ok(out.take)
}

/// Re-tracks and labels a take by fitting `skeleton`: labels of the skeleton's markers in
/// the first `seed_secs` (at least one frame) are seeds.
pub fn relabel_with_skeleton(
    t: &MarkerTake,
    skeleton: &Skeleton,
    seed_secs: f64,
) -> Result<MarkerTake> {
    let seed_frames = ((seed_secs * t.rate_hz).round() as usize).max(1);
    let to_skeleton: Vec<Option<u32>> = t
        .names
        .iter()
        .map(|n| skeleton.marker(n).map(|i| i as u32))
        .collect();
    let mut cloud = PointCloudTake::from_marker_take(t, seed_frames);
    for l in &mut cloud.labels {
        *l = l.and_then(|m| to_skeleton.get(m as usize).copied().flatten());
    }
    let seeds = cloud
        .labels
        .get(cloud.frame(0))
        .map_or(0, |l| l.iter().flatten().count());
    if seeds < IkConfig::default().min_markers {
        bail!(
            "the first frame has {seeds} labelled samples of the skeleton's markers; fitting \
             the skeleton needs at least {} (the take names {}; the skeleton {})",
            IkConfig::default().min_markers,
            t.names.join(", "),
            skeleton.marker_names().join(", ")
        );
    }
    let (tracks, lr) = link(&cloud, &LinkConfig::default())?;
    let out = label_with_skeleton(
        &cloud,
        &tracks,
        skeleton,
        &SkeletonLabelConfig::default(),
        &IkConfig::default(),
    )?;
    let r = out.report;
    println!(
        "{} trajectories: {} seeded, {} pieces labelled by the skeleton, {} unlabelled, {} cut at a label change",
        lr.trajectories, r.seeded, r.by_model, r.unlabelled, r.swaps_fixed
    );
    Ok(out.take)
}

/// Every trajectory as its own marker `*k`.
fn anonymous_take(cloud: &PointCloudTake, tracks: &Trajectories, like: &MarkerTake) -> MarkerTake {
    let names = (0..tracks.trajectories.len())
        .map(|k| format!("*{k}"))
        .collect();
    let mut out = MarkerTake::new(names, cloud.frames(), cloud.rate_hz);
    out.first_frame = like.first_frame;
    for (k, tr) in tracks.trajectories.iter().enumerate() {
        for (i, &p) in tr.points.iter().enumerate() {
            let p = p as usize;
            out.set(
                k,
                tr.first_frame + i,
                cloud.positions_m[p],
                cloud.provenance[p],
            );
        }
    }
    out
}

/// A C3D source kept to write its parameters back.
pub struct C3dSource {
    file: C3dFile,
    up: UpAxis,
}

/// Reads a take (.c3d or .trc) as a [`MarkerTake`] (metres, Z up).
pub fn load_take(path: &Path) -> Result<(MarkerTake, Option<C3dSource>)> {
    match extension(path).as_str() {
        "c3d" => {
            let file = c3d::read_c3d(path)?;
            let up = UpAxis::from_parameters(&file.parameters).unwrap_or(UpAxis::Z);
            let m = file
                .markers(up)
                .with_context(|| format!("{}", path.display()))?;
            Ok((take_from_c3d(&m)?, Some(C3dSource { file, up })))
        }
        "trc" => {
            let text = cio::read_text(path)?;
            let t = trc::parse_trc(&text, &path.display().to_string())?;
            Ok((take_from_c3d(&C3dMarkers::from_trc(&t))?, None))
        }
        other => bail!(
            "{}: unknown take format {other:?} (expected .c3d or .trc)",
            path.display()
        ),
    }
}

/// Writes a take (.c3d or .trc); a C3D output keeps the parameters of a C3D `source`.
pub fn save_take(path: &Path, take: &MarkerTake, source: Option<&C3dSource>) -> Result<()> {
    let m = c3d_from_take(take);
    match extension(path).as_str() {
        "c3d" => {
            let file = match source {
                Some(s) => {
                    let mut f = s.file.clone();
                    f.set_markers(&m, s.up)?;
                    f
                }
                None => C3dFile::from_markers(&m, UpAxis::Z)?,
            };
            c3d::write_c3d(path, &file)?;
        }
        "trc" => write_text_atomic(path, &trc::write_trc(&m.to_trc(), TrcUnits::Mm))?,
        other => bail!(
            "{}: unknown take format {other:?} (expected .c3d or .trc)",
            path.display()
        ),
    }
    Ok(())
}

fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// C3D markers as a take: C3D's filled samples (residual 0) become
/// [`FillMethod::Imported`].
pub fn take_from_c3d(m: &C3dMarkers) -> Result<MarkerTake> {
    let mut t = MarkerTake::new(m.labels.clone(), m.frames, m.rate_hz);
    t.first_frame = m.first_frame;
    for f in 0..m.frames {
        for k in 0..m.labels.len() {
            let Some(i) = m.index(f, k) else { continue };
            let (Some(Some(p)), Some(kind)) = (m.positions_m.get(i), m.kinds.get(i)) else {
                continue;
            };
            let prov = match *kind {
                SampleKind::Missing => continue,
                SampleKind::Filled => Provenance::Filled(FillMethod::Imported),
                SampleKind::Measured {
                    residual_m,
                    camera_mask,
                } => Provenance::Measured {
                    cameras: camera_mask.count_ones() as u16,
                    camera_mask: u64::from(camera_mask),
                    residual_px: None,
                    residual_m: (residual_m > 0.0).then_some(residual_m as f32),
                },
            };
            t.set(k, f, *p, prov);
        }
    }
    Ok(t)
}

/// A take as C3D markers: filled samples of any method are C3D filled samples.
pub fn c3d_from_take(t: &MarkerTake) -> C3dMarkers {
    let mut m = C3dMarkers::new(t.names.clone(), t.frames, t.rate_hz);
    m.first_frame = t.first_frame;
    for k in 0..t.markers() {
        for f in 0..t.frames {
            let Some(p) = t.position(k, f) else { continue };
            let kind = match t.provenance(k, f) {
                Provenance::Missing => continue,
                Provenance::Filled(_) => SampleKind::Filled,
                Provenance::Measured {
                    camera_mask,
                    residual_m,
                    ..
                } => SampleKind::Measured {
                    residual_m: residual_m.map_or(0.0, f64::from),
                    camera_mask: (camera_mask & 0x7f) as u8,
                },
            };
            m.set(f, k, p, kind);
        }
    }
    m
}

/// One line of the demo's summary table: stage, result, seconds.
pub type StageLine = (String, String, Option<f64>);

/// The demo's tracking → labelling → gap-fill stage on reconstructed `points` of `scene`:
/// trajectories, labels from the first frame's true labels and a model trained on a
/// separate labelled take of the same subject (another seed), then gap filling. Fills
/// `report.labelling` and `report.gap_fill` against the scene's truth; returns the labelled,
/// filled take and the summary lines.
pub fn demo_stage(
    scene: &Scene,
    points: &[PointFrame],
    report: &mut Report,
) -> Result<(MarkerTake, Vec<StageLine>)> {
    let rate = scene.config.rate_hz;
    let mut cloud = PointCloudTake::from_point_frames(points, rate);
    let truth = truth_by_distance(&cloud, |f| scene.truth_at(f), 0.01);
    let first = cloud.frame(0).end;
    for (i, l) in cloud.labels.iter_mut().enumerate() {
        *l = if i < first {
            truth.get(i).copied().flatten()
        } else {
            None
        };
    }
    let t = Instant::now();
    let model = training_model(scene)?;
    let train_secs = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let (tracks, lr) = link(&cloud, &LinkConfig::default())?;
    let track_secs = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let out = label(&cloud, &tracks, &model, &LabelConfig::default())?;
    let label_secs = t.elapsed().as_secs_f64();
    let s = score(&cloud, &truth, &out.point_labels);
    report.labelling.accuracy = s.accuracy;
    report.labelling.f1 = s.macro_f1;
    report.labelling.swaps = Some(s.unresolved_swaps);
    report.labelling.frames_per_second =
        Some(cloud.frames() as f64 / (track_secs + label_secs).max(1e-9));
    let mut take = out.take;
    let t = Instant::now();
    let fr = fill_gaps(&mut take, &FillConfig::default())?;
    let fill_secs = t.elapsed().as_secs_f64();
    report.gap_fill.filled_samples = Some(fr.filled_samples());
    report.gap_fill.rmse_mm = filled_rmse_mm(&take, scene, None).1;
    let pct = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{:.3}", v * 100.0));
    let lines = vec![
        (
            "tracking".to_owned(),
            format!(
                "{} trajectories, {} ended at an ambiguity, {:.0} frames/s",
                lr.trajectories,
                lr.ambiguous_ends,
                cloud.frames() as f64 / track_secs.max(1e-9)
            ),
            Some(track_secs),
        ),
        (
            "labelling".to_owned(),
            format!(
                "accuracy {} %, macro F1 {}, {} swaps, {} unlabelled trajectories",
                pct(s.accuracy),
                s.macro_f1.map_or("-".to_owned(), |f| format!("{f:.4}")),
                s.unresolved_swaps,
                out.report.unlabelled
            ),
            Some(label_secs),
        ),
        (
            "  model".to_owned(),
            format!(
                "trained on a separate {} s labelled take (seed {})",
                TRAINING_SECS,
                scene.config.seed.wrapping_add(1)
            ),
            Some(train_secs),
        ),
        (
            "gap fill".to_owned(),
            format!(
                "{} gaps, {} samples filled, RMS {} mm, {} gaps left",
                fr.gaps,
                fr.filled_samples(),
                report
                    .gap_fill
                    .rmse_mm
                    .map_or("-".to_owned(), |r| format!("{r:.2}")),
                fr.gaps_unfilled
            ),
            Some(fill_secs),
        ),
    ];
    Ok((take, lines))
}

/// The filled samples of a take of the scene's markers (of one method, or of all with
/// `None`) and their RMS error against the scene's truth, millimetres.
pub fn filled_rmse_mm(
    take: &MarkerTake,
    scene: &Scene,
    method: Option<FillMethod>,
) -> (usize, Option<f64>) {
    let (mut sum2, mut n) = (0.0, 0usize);
    for m in 0..take.markers() {
        for f in 0..take.frames {
            let (Provenance::Filled(fm), Some(p)) = (take.provenance(m, f), take.position(m, f))
            else {
                continue;
            };
            if method.is_some_and(|x| x != fm) {
                continue;
            }
            if let Some(x) = scene.truth_at(f).get(m) {
                sum2 += p.distance_squared(*x);
                n += 1;
            }
        }
    }
    (n, (n > 0).then(|| (sum2 / n as f64).sqrt() * 1e3))
}

/// Length of the demo's labelling-model training take, seconds.
const TRAINING_SECS: f64 = 2.0;

/// A labelling model from a separate labelled take of the scene's subject: the same
/// config with the next seed, `TRAINING_SECS` long, reconstructed with its labels.
fn training_model(scene: &Scene) -> Result<LabelModel> {
    let cfg = synthetic::SceneConfig {
        seed: scene.config.seed.wrapping_add(1),
        duration_secs: TRAINING_SECS.min(scene.config.duration_secs),
        ..scene.config.clone()
    };
    let bvh = None;
    let train = match &scene.config.motion {
        synthetic::MotionConfig::Walk => synthetic::generate(&cfg, bvh)?,
        synthetic::MotionConfig::Bvh { .. } => {
            // A BVH scene's motion is already resampled in `scene.motion`; train on the
            // scene's own labelled reconstruction of its first seconds instead.
            return model_from_scene(scene, &cfg);
        }
    };
    model_from_scene(&train, &cfg)
}

fn model_from_scene(scene: &Scene, cfg: &synthetic::SceneConfig) -> Result<LabelModel> {
    let frames = ((cfg.duration_secs * cfg.rate_hz).round() as usize).min(scene.frames.len());
    let config = ReconstructConfig {
        mode: Mode::Labelled,
        ..ReconstructConfig::default()
    }
    .with_sigma(cfg.noise.centroid_sigma_px);
    let mut pts = Vec::with_capacity(frames);
    let mut it = scene.frames.iter().take(frames);
    crate::reconstruct::pipeline::reconstruct_stream(
        &scene.rig,
        &scene.info,
        || Ok::<_, std::convert::Infallible>(it.next().cloned()),
        &config,
        |_, p| {
            pts.push(p);
            Ok(())
        },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let take = labelled_take(&pts, scene.info.labels.clone(), cfg.rate_hz);
    Ok(LabelModel::train(&[&take])?)
}

/// Times linking + labelling of a seeded synthetic take (`frames` frames, default scene
/// with 5 % ghosts and 30 % of markers gapped, first frame seeded, model trained on a
/// separate take; with `by_skeleton`, labelling by fitting the subject's default skeleton
/// instead) in a pool of `threads`; the best of `repeats` wall times, seconds, with the
/// marker count and the number of points.
pub fn bench_track_label(
    frames: usize,
    threads: usize,
    repeats: usize,
    by_skeleton: bool,
) -> Result<(f64, usize, usize)> {
    let cfg = synthetic::SceneConfig {
        duration_secs: frames as f64 / 120.0,
        ..synthetic::SceneConfig::default()
    };
    let scene = synthetic::generate(&cfg, None)?;
    let config = ReconstructConfig::default().with_sigma(cfg.noise.centroid_sigma_px);
    let mut pts = Vec::with_capacity(scene.frames.len());
    let mut it = scene.frames.iter();
    crate::reconstruct::pipeline::reconstruct_stream(
        &scene.rig,
        &scene.info,
        || Ok::<_, std::convert::Infallible>(it.next().cloned()),
        &config,
        |_, p| {
            pts.push(p);
            Ok(())
        },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let cloud = PointCloudTake::from_point_frames(&pts, cfg.rate_hz);
    let truth = truth_by_distance(&cloud, |f| scene.truth_at(f), 0.01);
    let mut p = crate::track::perturb::perturb(
        &cloud,
        &truth,
        scene.markers.len(),
        &crate::track::perturb::PerturbConfig::default(),
    );
    let first = p.cloud.frame(0).end;
    for (i, l) in p.cloud.labels.iter_mut().enumerate() {
        *l = if i < first {
            p.truth.get(i).copied().flatten()
        } else {
            None
        };
    }
    let (model, skeleton) = if by_skeleton {
        let body = crate::skeleton::default::from_motion(&scene.motion, &scene.markers)?;
        (None, Some(body.skeleton))
    } else {
        (Some(training_model(&scene)?), None)
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        pool.install(|| -> Result<()> {
            let (tracks, _) = link(&p.cloud, &LinkConfig::default())?;
            let out = match (&model, &skeleton) {
                (Some(model), _) => label(&p.cloud, &tracks, model, &LabelConfig::default())?,
                (None, Some(sk)) => label_with_skeleton(
                    &p.cloud,
                    &tracks,
                    sk,
                    &SkeletonLabelConfig::default(),
                    &IkConfig::default(),
                )?,
                (None, None) => bail!("no labeller"),
            };
            std::hint::black_box(out);
            Ok(())
        })?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok((best, scene.markers.len(), p.cloud.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    /// The procedural walk's true markers over `secs` at `rate_hz` as a measured take,
    /// with the motion and the marker set.
    fn walk_take(
        secs: f64,
        rate_hz: f64,
    ) -> (
        crate::synthetic::body::Motion,
        Vec<crate::synthetic::markers::MarkerDef>,
        MarkerTake,
    ) {
        let motion = crate::synthetic::body::procedural_walk(secs, rate_hz);
        let markers = crate::synthetic::markers::plug_in_gait(&motion).expect("places");
        let names: Vec<String> = markers.iter().map(|m| m.name.clone()).collect();
        let mut t = MarkerTake::new(names, motion.frame_count(), rate_hz);
        for f in 0..t.frames {
            let w = motion.world_from_joints(f);
            for (k, m) in markers.iter().enumerate() {
                let p = w[m.joint].transform_point3(m.joint_from_marker_m);
                t.set(k, f, p, Provenance::MEASURED_UNKNOWN);
            }
        }
        (motion, markers, t)
    }

    /// Asserts that `labelled` names every sample of `input` as `input` does.
    fn assert_same_samples(labelled: &MarkerTake, input: &MarkerTake) {
        assert_eq!(labelled.names, input.names);
        for k in 0..input.markers() {
            for f in 0..input.frames {
                assert_eq!(
                    labelled.position(k, f),
                    input.position(k, f),
                    "{} frame {f}",
                    input.names[k]
                );
            }
        }
    }

    #[test]
    fn a_skeleton_labels_an_anonymous_take_after_its_first_frame_and_fills_its_gap() {
        let (motion, markers, mut t) = walk_take(2.0, 60.0);
        let body = crate::skeleton::default::from_motion(&motion, &markers).expect("builds");
        // LKNE is occluded in frames 30..50 and must be named again after.
        let knee = t.marker("LKNE").expect("LKNE");
        for f in 30..50 {
            t.clear(knee, f);
        }
        let dir = std::env::temp_dir().join(format!("skel-label-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let (take, sk, out) = (
            dir.join("take.trc"),
            dir.join("skeleton.json"),
            dir.join("labelled.trc"),
        );
        save_take(&take, &t, None).expect("writes");
        std::fs::write(&sk, body.skeleton.to_json()).expect("writes");
        run(TrackCommand::Label {
            take: take.clone(),
            model: None,
            skeleton: Some(sk.clone()),
            out: out.clone(),
            seed_secs: 0.0,
            from_scratch: false,
        })
        .expect("labels");
        let (input, _) = load_take(&take).expect("reads");
        let (labelled, _) = load_take(&out).expect("reads");
        // The knee's gap has one rigid partner (LTHI): the skeleton fills it.
        let mut direct = labelled.clone();
        let r =
            fill_take(&mut direct, &FillConfig::default(), Some(&body.skeleton)).expect("fills");
        assert_eq!(r.samples_filled[3], 20, "{r:?}");
        assert_eq!(FillMethod::ALL[3], FillMethod::Skeleton);
        let filled = dir.join("filled.trc");
        run(TrackCommand::Fill {
            take: out.clone(),
            out: filled.clone(),
            skeleton: Some(sk.clone()),
            limits: FillLimits {
                rigid_max_gap_secs: 1.0,
                pattern_max_gap_secs: 0.5,
                spline_max_gap_secs: 0.2,
                skeleton_max_gap_secs: 1.0,
            },
        })
        .expect("fills");
        let (filled, _) = load_take(&filled).expect("reads");
        for f in 30..50 {
            let w = motion.world_from_joints(f);
            let m = &markers[knee];
            let e = filled
                .position(knee, f)
                .expect("filled")
                .distance(w[m.joint].transform_point3(m.joint_from_marker_m));
            assert!(e < 1e-4, "frame {f}: {e}");
        }
        assert_same_samples(&labelled, &input);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_model_labels_a_take_from_scratch() {
        let (_, _, t) = walk_take(3.0, 60.0);
        let model = LabelModel::train(&[&t]).expect("trains");
        let dir = std::env::temp_dir().join(format!("scratch-label-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let (take, m, out) = (
            dir.join("take.trc"),
            dir.join("model.json"),
            dir.join("labelled.trc"),
        );
        save_take(&take, &t, None).expect("writes");
        std::fs::write(&m, model.to_json()).expect("writes");
        run(TrackCommand::Label {
            take: take.clone(),
            model: Some(m.clone()),
            skeleton: None,
            out: out.clone(),
            seed_secs: 0.0,
            from_scratch: true,
        })
        .expect("labels");
        let (input, _) = load_take(&take).expect("reads");
        let (labelled, _) = load_take(&out).expect("reads");
        assert_same_samples(&labelled, &input);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn c3d_conversion_keeps_measured_filled_and_missing_apart() {
        let mut t = MarkerTake::new(vec!["A".into(), "B".into()], 3, 100.0);
        t.set(
            0,
            0,
            DVec3::X,
            Provenance::Measured {
                cameras: 2,
                camera_mask: 0b101,
                residual_px: None,
                residual_m: Some(0.0005),
            },
        );
        t.set(0, 1, DVec3::Y, Provenance::Filled(FillMethod::RigidBody));
        t.set(1, 2, DVec3::Z, Provenance::MEASURED_UNKNOWN);
        let back = take_from_c3d(&c3d_from_take(&t)).expect("converts");
        assert_eq!(back.position(0, 0), Some(DVec3::X));
        assert_eq!(
            back.provenance(0, 0),
            Provenance::Measured {
                cameras: 2,
                camera_mask: 0b101,
                residual_px: None,
                residual_m: Some(0.0005),
            }
        );
        assert_eq!(
            back.provenance(0, 1),
            Provenance::Filled(FillMethod::Imported)
        );
        assert_eq!(back.position(0, 2), None);
        assert!(back.provenance(1, 2).is_measured());
    }
}
