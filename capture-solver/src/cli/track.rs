//! `capture-solver track | label-train | label | fill | filter | clean`, and the tracking,
//! labelling and gap-fill stage of `demo`.
//!
//! Takes are read and written as C3D (`.c3d`) or OpenSim TRC (`.trc`, Y up), chosen by
//! extension. A C3D output made from a C3D input keeps every parameter of the input.
//! Anonymous trajectories are named `*0`, `*1`, … as motion-capture software names
//! unlabelled trajectories.

use std::fmt::Write as _;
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
use crate::track::autolabel::{
    apply_seeds, find_seeds, label_reseeding, AutoSeedConfig, ReseedConfig,
};
use crate::track::cloud::{labelled_take, PointCloudTake};
use crate::track::fill::{
    fill_gaps, fill_gaps_with_progress, FillConfig, FillReport, LeftOpen, SkeletonSolution,
};
use crate::track::filter::{butterworth_with_progress, detect_spikes};
use crate::track::label::{label, LabelConfig, LabelModel, TrajectoryFit};
use crate::track::link::{link, link_with_progress, LinkConfig, Trajectories};
use crate::track::metrics::{score, truth_by_distance};
use crate::track::skeleton_label::{
    label_with_skeleton, label_with_skeleton_with_progress, SkeletonLabelConfig,
};
use crate::track::take::{FillMethod, MarkerTake, Provenance};

use std::cell::RefCell;

use super::progress::CliProgress;
use super::stages::{FillArgs, FilterArgs, LabelArgs, TrackArgs};
use crate::io::report::{label_fits_csv, LabelFit, SwapFixed};
use crate::pipeline::{self, Chain, Processor, Window, WindowFrames, Windowed};

/// `println!` unless the run is quiet (a live feed labels every frame).
macro_rules! say {
    ($($t:tt)*) => {
        if !super::progress::quiet() {
            println!($($t)*);
        }
    };
}

/// The input take of a command.
#[derive(Debug, Clone, clap::Args)]
pub struct TakeIn {
    /// Input take: `.c3d`, `.trc` or `points.csv` (`.csv`).
    pub take: PathBuf,
    /// Frame rate of a points.csv input, Hz (C3D and TRC carry their own).
    #[arg(long, default_value_t = DEFAULT_CSV_RATE_HZ)]
    pub rate_hz: f64,
}

/// Where a command writes its take.
#[derive(Debug, Clone, clap::Args)]
pub struct TakeOut {
    /// Output folder (created with its parents).
    #[arg(long)]
    pub out: PathBuf,
    /// Format of the written take: `c3d`, `trc` or `csv` (points.csv).
    #[arg(long, default_value = "c3d")]
    pub format: String,
}

impl TakeOut {
    /// The take file `stem.<format>` in the output folder, refused when it is `input`.
    fn path(&self, stem: &str, input: &Path) -> Result<PathBuf> {
        let ext = match self.format.as_str() {
            f @ ("c3d" | "trc" | "csv") => f,
            other => bail!("--format must be c3d, trc or csv, got {other:?}"),
        };
        super::out_file(&self.out, &format!("{stem}.{ext}"), &[input])
    }
}

/// Frame rate assumed for a points.csv take when none is given, Hz.
pub const DEFAULT_CSV_RATE_HZ: f64 = 120.0;

/// Tracking, labelling, gap-filling and filtering commands. Each writes one take into the
/// folder `--out` (`tracked`, `labelled`, `filled`, `filtered`, `cleaned` `.c3d`, or the
/// `--format` asked for) and prints what it wrote.
#[derive(Debug, Subcommand)]
pub enum TrackCommand {
    /// Links the points of a take into anonymous trajectories (`*0`, `*1`, …), ignoring
    /// its labels; writes `tracked.c3d`.
    #[command(after_help = "Example:\n  capture-solver track rec/points.c3d --out tracked")]
    Track {
        /// Input take.
        #[command(flatten)]
        input: TakeIn,
        /// Output folder and format.
        #[command(flatten)]
        output: TakeOut,
        /// Linking settings.
        #[command(flatten)]
        track: TrackArgs,
    },
    /// Learns a labelling model (marker-distance statistics) from labelled takes; writes
    /// `model.json`.
    #[command(
        after_help = "Example:\n  capture-solver label-train ../shared/data/c3d-samples/sample_01/Eb015pi.c3d --secs 1 --out model"
    )]
    LabelTrain {
        /// Labelled takes (.c3d, .trc or points.csv) naming the same markers.
        #[arg(required = true)]
        takes: Vec<PathBuf>,
        /// Frame rate of points.csv inputs, Hz.
        #[arg(long, default_value_t = DEFAULT_CSV_RATE_HZ)]
        rate_hz: f64,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
        /// Use only the first this many seconds of each take.
        #[arg(long)]
        secs: Option<f64>,
    },
    /// Labels a take with a model, or by fitting the subject's skeleton: re-tracks its
    /// points, keeps the labels of its first `--seed-secs` as seeds and names the rest;
    /// what no label fits stays as `*N` (ghosts, unknown markers); writes `labelled.c3d`.
    #[command(
        after_help = "Example:\n  capture-solver label tracked/tracked.c3d --model model/model.json --out labelled"
    )]
    Label {
        /// Input take.
        #[command(flatten)]
        input: TakeIn,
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
        /// Output folder and format.
        #[command(flatten)]
        output: TakeOut,
        /// Labelling settings.
        #[command(flatten)]
        label: LabelArgs,
        /// Linking settings.
        #[command(flatten)]
        track: TrackArgs,
    },
    /// Fills gaps (rigid body, skeleton with `--skeleton`, pattern, spline), flagging every
    /// filled sample; writes `filled.c3d`.
    #[command(after_help = "Example:\n  capture-solver fill labelled/labelled.c3d --out filled")]
    Fill {
        /// Input take.
        #[command(flatten)]
        input: TakeIn,
        /// Output folder and format.
        #[command(flatten)]
        output: TakeOut,
        /// The subject's skeleton (`skeleton.json`): solved on the take, it fills gaps where
        /// a rigid body cannot.
        #[arg(long)]
        skeleton: Option<PathBuf>,
        /// Gap-fill settings.
        #[command(flatten)]
        fill: FillArgs,
    },
    /// Zero-lag Butterworth low-pass over runs of present samples, never across gaps;
    /// writes `filtered.c3d`.
    #[command(
        after_help = "Example:\n  capture-solver filter filled/filled.c3d --cutoff-hz 6 --out filtered"
    )]
    Filter {
        /// Input take.
        #[command(flatten)]
        input: TakeIn,
        /// Output folder and format.
        #[command(flatten)]
        output: TakeOut,
        /// Filter settings.
        #[command(flatten)]
        filter: FilterArgs,
    },
    /// Cleans a take: (with `--model` or `--skeleton`) track and label, then fill, then
    /// filter; writes `cleaned.c3d`.
    #[command(
        after_help = "Example:\n  capture-solver clean rec/points.c3d --model model/model.json --out cleaned"
    )]
    Clean {
        /// Input take.
        #[command(flatten)]
        input: TakeIn,
        /// Output folder and format.
        #[command(flatten)]
        output: TakeOut,
        /// Labelling model; without it (and without `--skeleton`) the take's labels are kept.
        #[arg(long)]
        model: Option<PathBuf>,
        /// The subject's skeleton (`skeleton.json`): labels by fitting it when no `--model`
        /// is given, and fills gaps from its solution where a rigid body cannot.
        #[arg(long)]
        skeleton: Option<PathBuf>,
        /// Labelling settings.
        #[command(flatten)]
        label: LabelArgs,
        /// Linking settings.
        #[command(flatten)]
        track: TrackArgs,
        /// Gap-fill settings.
        #[command(flatten)]
        fill: FillArgs,
        /// Filter settings.
        #[command(flatten)]
        filter: FilterArgs,
    },
}

/// Runs a command.
pub fn run(command: TrackCommand) -> Result<()> {
    match command {
        TrackCommand::Track {
            input,
            output,
            track,
        } => {
            let (t, src) = load_take_at(&input.take, input.rate_hz)?;
            let path = output.path("tracked", &input.take)?;
            let cloud = PointCloudTake::from_marker_take(&t, 0);
            let (tracks, r) = link_with_progress(&cloud, &track.config()?, &CliProgress::new())?;
            let anon = anonymous_take(&cloud, &tracks, &t);
            save_take(&path, &anon, src.as_ref())?;
            println!(
                "{} trajectories ({} ended at an ambiguity) from {} points in {} frames; wrote {}",
                r.trajectories,
                r.ambiguous_ends,
                cloud.len(),
                cloud.frames(),
                path.display()
            );
            Ok(())
        }
        TrackCommand::LabelTrain {
            takes,
            rate_hz,
            out,
            secs,
        } => {
            let refs: Vec<&Path> = takes.iter().map(PathBuf::as_path).collect();
            let path = super::out_file(&out, "model.json", &refs)?;
            let mut loaded = Vec::new();
            for p in &takes {
                let (mut t, _) = load_take_at(p, rate_hz)?;
                if let Some(s) = secs {
                    t = leading(&t, s);
                }
                crate::track::unnamed::drop_unnamed(&mut t);
                check_trainable(&t, p)?;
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
            write_text_atomic(&path, &model.to_json())?;
            println!(
                "model of {} markers from {} take(s); wrote {}",
                model.names.len(),
                takes.len(),
                path.display()
            );
            Ok(())
        }
        TrackCommand::Label {
            input,
            model,
            skeleton,
            output,
            label,
            track,
        } => {
            let (t, src) = load_take_at(&input.take, input.rate_hz)?;
            let path = output.path("labelled", &input.take)?;
            label.validate()?;
            let (labelled, fits) = match (model, skeleton) {
                (Some(m), _) => {
                    let (take, fits) = relabel_with_fits(
                        &t,
                        &load_model(&m)?,
                        &label,
                        &track.config()?,
                        &RefCell::default(),
                    )?;
                    (take, Some(fits))
                }
                (None, Some(s)) => (
                    relabel_with_skeleton(&t, &load_skeleton(&s)?, &label, &track.config()?)?,
                    None,
                ),
                (None, None) => bail!("label needs --model or --skeleton"),
            };
            save_take(&path, &labelled, src.as_ref())?;
            println!("wrote {}", written_take(&path));
            if let Some(fits) = fits {
                let table = labels_table_path(&path);
                write_text_atomic(&table, &label_fits_csv(&fits))?;
                println!(
                    "wrote {} (the fit of each named trajectory)",
                    table.display()
                );
            }
            Ok(())
        }
        TrackCommand::Fill {
            input,
            output,
            skeleton,
            fill,
        } => {
            let (mut t, src) = load_take_at(&input.take, input.rate_hz)?;
            let path = output.path("filled", &input.take)?;
            let sk = skeleton.as_deref().map(load_skeleton).transpose()?;
            let r = fill_take(&mut t, &fill.config()?, sk.as_ref())?;
            print_fill(&r);
            save_take(&path, &t, src.as_ref())?;
            println!("wrote {}", written_take(&path));
            Ok(())
        }
        TrackCommand::Filter {
            input,
            output,
            filter,
        } => {
            let (mut t, src) = load_take_at(&input.take, input.rate_hz)?;
            let path = output.path("filtered", &input.take)?;
            if let Some(a) = filter.spike_accel_m_s2 {
                remove_spikes(&mut t, a)?;
            }
            match filter.config()? {
                Some(config) => {
                    let r = butterworth_with_progress(&mut t, &config, &CliProgress::new())?;
                    println!(
                        "filtered {} runs ({} samples) at {} Hz; {} runs too short",
                        r.runs_filtered, r.samples_filtered, config.cutoff_hz, r.runs_skipped
                    );
                }
                None => println!("not filtered (--cutoff-hz 0)"),
            }
            save_take(&path, &t, src.as_ref())?;
            println!("wrote {}", written_take(&path));
            Ok(())
        }
        TrackCommand::Clean {
            input,
            output,
            model,
            skeleton,
            label,
            track,
            fill,
            filter,
        } => {
            let (t, src) = load_take_at(&input.take, input.rate_hz)?;
            let path = output.path("cleaned", &input.take)?;
            let sk = skeleton.as_deref().map(load_skeleton).transpose()?;
            let model = model.as_deref().map(load_model).transpose()?;
            let stages = CleanStages {
                model: model.as_ref(),
                skeleton: sk.as_ref(),
                label,
                track,
                fill,
                filter,
                track_anonymous: false,
                window_secs: 0.0,
                swaps: RefCell::default(),
                fits: RefCell::default(),
                fill_report: RefCell::default(),
            };
            stages.label.validate()?;
            let t = clean_take(t, &stages)?;
            save_take(&path, &t, src.as_ref())?;
            println!("wrote {}", written_take(&path));
            if stages.model.is_some() {
                let table = labels_table_path(&path);
                write_text_atomic(&table, &label_fits_csv(&stages.fits.take()))?;
                println!(
                    "wrote {} (the fit of each named trajectory)",
                    table.display()
                );
            }
            Ok(())
        }
    }
}

/// A take a model can learn from: some named marker with samples, no name twice.
fn check_trainable(t: &MarkerTake, path: &Path) -> Result<()> {
    let mut seen = std::collections::BTreeSet::new();
    let twice: Vec<&str> = t
        .names
        .iter()
        .filter(|n| !seen.insert(n.as_str()))
        .map(String::as_str)
        .collect();
    if !twice.is_empty() {
        bail!(
            "{}: marker names appear more than once: {} (a model needs one trajectory per name)",
            path.display(),
            twice.join(", ")
        );
    }
    let named = (0..t.markers())
        .filter(|&m| t.trajectory(m).iter().any(Option::is_some))
        .count();
    if named == 0 {
        bail!(
            "{}: no named marker with samples to learn from (unnamed `*N` trajectories are not \
             learnt; label the take first)",
            path.display()
        );
    }
    Ok(())
}

/// The stages after reconstruction, with their settings: what `clean` and `process` run.
pub struct CleanStages<'a> {
    /// Labelling model.
    pub model: Option<&'a LabelModel>,
    /// The subject's skeleton (labels when there is no model; fills).
    pub skeleton: Option<&'a Skeleton>,
    /// Labelling settings.
    pub label: LabelArgs,
    /// Linking settings.
    pub track: TrackArgs,
    /// Gap-fill settings.
    pub fill: FillArgs,
    /// Filter settings.
    pub filter: FilterArgs,
    /// Swaps the labeller repaired (filled as the chain runs).
    pub swaps: RefCell<Vec<SwapFixed>>,
    /// The fit of every named trajectory to the model (filled as the chain runs).
    pub fits: RefCell<Vec<LabelFit>>,
    /// What the gap fill did (set as the chain runs).
    pub fill_report: RefCell<Option<FillReport>>,
    /// Without a labeller, link the take's anonymous `*k` markers into trajectories first
    /// (a reconstruction's per-frame slots are not trajectories; a labelled take's `*N` are).
    pub track_anonymous: bool,
    /// Length of the windows the stages work in, seconds (0: the whole take at once).
    pub window_secs: f64,
}

/// The take with its anonymous (`*k`) samples re-linked into trajectories `*0`, `*1`, …
/// (after its named markers, which are kept as they are).
pub fn track_anonymous(t: &MarkerTake, link_config: &LinkConfig) -> Result<MarkerTake> {
    let mut named = t.clone();
    crate::track::unnamed::drop_unnamed(&mut named);
    let mut slots = MarkerTake::new(Vec::new(), t.frames, t.rate_hz);
    slots.first_frame = t.first_frame;
    for m in 0..t.markers() {
        if crate::track::unnamed::is_unnamed(&t.names[m]) {
            slots.push_marker_from(t, m);
        }
    }
    if slots.markers() == 0 {
        return Ok(named);
    }
    let cloud = PointCloudTake::from_marker_take(&slots, 0);
    let (tracks, r) = link_with_progress(&cloud, link_config, &CliProgress::new())?;
    println!(
        "{} trajectories ({} ended at an ambiguity) from {} anonymous points",
        r.trajectories,
        r.ambiguous_ends,
        cloud.len()
    );
    let anon = anonymous_take(&cloud, &tracks, &slots);
    let mut out = named;
    for m in 0..anon.markers() {
        out.push_marker_from(&anon, m);
    }
    Ok(out)
}

/// The stages after reconstruction as processors ([`crate::pipeline`]): label (with a
/// model or skeleton), remove spikes and fill, filter; each prints a line.
pub fn clean_chain<'a>(s: &'a CleanStages<'a>) -> Result<Chain<'a, anyhow::Error>> {
    let link_config = s.track.config()?;
    let fill_config = s.fill.config()?;
    let filter_config = s.filter.config()?;
    let window = s.window_secs;
    if !(window.is_finite() && window >= 0.0) {
        bail!("stream config field window_secs: must be ≥ 0, got {window}");
    }
    let mut chain = Chain::new();
    let mut labels = WindowLabels::default();
    match (s.model, s.skeleton) {
        (Some(m), _) => {
            chain = chain.then(Windowed::new(
                "label",
                window,
                LABEL_CONTEXT_SECS,
                LABEL_CONTEXT_SECS,
                move |w: Window| {
                    labels.step(
                        w,
                        |t, args| {
                            let (take, fits) =
                                relabel_with_fits(t, m, args, &link_config, &s.swaps)?;
                            Ok((take, Some(fits)))
                        },
                        &link_config,
                        s,
                    )
                },
            ));
        }
        (None, Some(sk)) => {
            chain = chain.then(Windowed::new(
                "label",
                window,
                LABEL_CONTEXT_SECS,
                LABEL_CONTEXT_SECS,
                move |w: Window| {
                    labels.step(
                        w,
                        |t, args| Ok((relabel_with_skeleton(t, sk, args, &link_config)?, None)),
                        &link_config,
                        s,
                    )
                },
            ));
        }
        (None, None) if s.track_anonymous => {
            chain = chain.then(Windowed::new(
                "track",
                window,
                0.0,
                LABEL_CONTEXT_SECS,
                move |w: Window| {
                    let t = track_anonymous(&w.input, &link_config)?;
                    Ok(labels.unique_unnamed(t.frames_range(w.core.start, w.core.len())))
                },
            ));
        }
        (None, None) => {}
    }
    let fill_context = fill_config.max_gap_secs + FILL_CONTEXT_SECS;
    chain = chain.then(
        Windowed::new(
            "fill",
            window,
            fill_context,
            fill_context,
            move |w: Window| {
                let mut t = w.input;
                if let Some(a) = s.filter.spike_accel_m_s2 {
                    remove_spikes(&mut t, a)?;
                }
                let r = fill_take(&mut t, &fill_config, s.skeleton)?;
                let core = t.frames_range(w.core.start, w.core.len());
                let mut report = s.fill_report.borrow_mut();
                merge_fill_report(
                    report.get_or_insert_with(FillReport::default),
                    &r,
                    &core,
                    &w.core,
                    t.first_frame as usize,
                );
                Ok(core)
            },
        )
        .forgetting_ended(),
    );
    if let Some(config) = filter_config {
        let context = (FILTER_CONTEXT_CYCLES / config.cutoff_hz).max(FILTER_CONTEXT_MIN_SECS);
        chain = chain.then(
            Windowed::new("filter", window, context, context, move |w: Window| {
                let mut t = w.input;
                butterworth_with_progress(&mut t, &config, &CliProgress::new())?;
                Ok(t.frames_range(w.core.start, w.core.len()))
            })
            .forgetting_ended(),
        );
    }
    Ok(chain)
}

/// The stages a live feed runs: labelling with the model or the skeleton (or, without
/// either, linking the anonymous points into trajectories), one frame at a time with
/// `behind_secs` of look-behind and no look-ahead: each frame is handed on as soon as it is
/// pushed, named from the labels the look-behind was given. Without a model or skeleton the
/// points are handed on as reconstructed (per-frame anonymous `*k`). No gap filling (a
/// gap's frames have been handed on before the marker comes back) and no filter (a zero-lag
/// filter needs frames after the one it hands on).
pub fn live_chain<'a>(
    s: &'a CleanStages<'a>,
    rate_hz: f64,
    behind_secs: f64,
) -> Result<Chain<'a, anyhow::Error>> {
    let link_config = s.track.config()?;
    if !(behind_secs.is_finite() && behind_secs >= 0.0) {
        bail!("live look-behind must be ≥ 0 seconds, got {behind_secs}");
    }
    let frames = WindowFrames {
        core: Some(1),
        behind: (behind_secs * rate_hz).round() as usize,
        ahead: 0,
    };
    let mut labels = WindowLabels::default();
    let chain = Chain::new();
    Ok(match (s.model, s.skeleton) {
        (Some(m), _) => chain.then(Windowed::with_frames("label", frames, move |w: Window| {
            labels.step(
                w,
                |t, args| {
                    let (take, fits) = relabel_with_fits(t, m, args, &link_config, &s.swaps)?;
                    Ok((take, Some(fits)))
                },
                &link_config,
                s,
            )
        })),
        (None, Some(sk)) => chain.then(Windowed::with_frames("label", frames, move |w: Window| {
            labels.step(
                w,
                |t, args| Ok((relabel_with_skeleton(t, sk, args, &link_config)?, None)),
                &link_config,
                s,
            )
        })),
        (None, None) => chain,
    })
}

/// Look-behind and look-ahead of the labelling's windows, seconds: the labels of the last
/// this many seconds it handed on seed the next window.
pub const LABEL_CONTEXT_SECS: f64 = 2.0;
/// Context of the gap fill's windows beyond the longest gap it fills, seconds.
pub const FILL_CONTEXT_SECS: f64 = 1.0;
/// Context of the filter's windows: this many periods of the cut-off ...
pub const FILTER_CONTEXT_CYCLES: f64 = 6.0;
/// ... and at least this many seconds.
pub const FILTER_CONTEXT_MIN_SECS: f64 = 0.5;

/// The labelling's state across windows: where the take starts and how many unnamed
/// trajectories it has handed on (each window's `*N` are renumbered after those).
#[derive(Default)]
struct WindowLabels {
    take_first: Option<usize>,
    unnamed: usize,
}

impl WindowLabels {
    /// Labels one window: the first as a take of its own; every later one continues from the
    /// labels it handed on in the look-behind (its seeds). A later window in which no label
    /// can be seeded (nobody named in the look-behind, no match to the model) hands its
    /// trajectories on unnamed, with a warning, instead of stopping the take.
    fn step(
        &mut self,
        w: Window,
        mut label: impl FnMut(&MarkerTake, &LabelArgs) -> Result<(MarkerTake, Option<Vec<LabelFit>>)>,
        link_config: &LinkConfig,
        s: &CleanStages,
    ) -> Result<MarkerTake> {
        let take_first = *self.take_first.get_or_insert(w.input.first_frame as usize);
        let (first, core) = (w.first, w.core.clone());
        let (window_first, window_end) = (
            w.input.first_frame as usize + core.start,
            w.input.first_frame as usize + core.end,
        );
        let (input, args) = if first {
            (w.input, s.label.clone())
        } else {
            let args = LabelArgs {
                seed_secs: core.start as f64 / w.input.rate_hz,
                from_scratch: false,
                ..s.label.clone()
            };
            (w.continued(), args)
        };
        let (take, fits) = match label(&input, &args) {
            Ok(r) => r,
            Err(e) if !first => {
                println!(
                    "warning: frames {window_first}..{window_end}: {e:#}; their trajectories are left unnamed"
                );
                (track_anonymous(&input, link_config)?, None)
            }
            Err(e) => return Err(e),
        };
        if let Some(fits) = fits {
            // Each window reports its trajectories' part in its core, numbered from the
            // take's first frame: a trajectory across windows is a row per window.
            let offset = input.first_frame as usize - take_first;
            s.fits
                .borrow_mut()
                .extend(fits.into_iter().filter_map(|mut f| {
                    let from = f.first_frame.max(core.start);
                    let to = (f.first_frame + f.frames).min(core.end);
                    (from < to).then(|| {
                        f.first_frame = from + offset;
                        f.frames = to - from;
                        f
                    })
                }));
        }
        Ok(self.unique_unnamed(take.frames_range(core.start, core.len())))
    }

    /// Renumbers a window's unnamed trajectories `*k` after those of earlier windows (two
    /// windows' `*0` are different trajectories).
    fn unique_unnamed(&mut self, mut t: MarkerTake) -> MarkerTake {
        let base = self.unnamed;
        for n in &mut t.names {
            if let Some(k) = n.strip_prefix('*').and_then(|k| k.parse::<usize>().ok()) {
                *n = format!("*{}", base + k);
                self.unnamed = self.unnamed.max(base + k + 1);
            }
        }
        t
    }
}

/// Adds one window's fill to the take's report: the gaps that start in the core (a gap
/// across two cores counts once, in the first), the samples filled in the core.
fn merge_fill_report(
    into: &mut FillReport,
    r: &FillReport,
    core: &MarkerTake,
    range: &std::ops::Range<usize>,
    window_first: usize,
) {
    for o in &r.outcomes {
        if !range.contains(&o.gap.first) {
            continue;
        }
        into.gaps += 1;
        match o.method {
            Some(m) => {
                if let Some(k) = FillMethod::ALL.iter().position(|x| *x == m) {
                    into.gaps_filled[k] += 1;
                }
            }
            None => into.gaps_unfilled += 1,
        }
        let mut o = o.clone();
        o.gap.first += window_first;
        into.outcomes.push(o);
    }
    for m in 0..core.markers() {
        for p in core.trajectory_provenance(m) {
            if let Some(k) = p
                .fill_method()
                .and_then(|x| FillMethod::ALL.iter().position(|y| *y == x))
            {
                into.samples_filled[k] += 1;
            }
        }
    }
}

/// Runs [`clean_chain`] on a whole take.
pub fn clean_take(t: MarkerTake, s: &CleanStages) -> Result<MarkerTake> {
    let mut chain = clean_chain(s)?;
    let mut out = chain.push(t)?;
    out.extend(chain.finish()?);
    drop(chain);
    if let Some(r) = s.fill_report.borrow().as_ref() {
        print_fill(r);
    }
    pipeline::join(out)?.context("the take has no frames")
}

/// Prints what the gap fill did, in one line.
pub fn print_fill(r: &FillReport) {
    let per: Vec<String> = FillMethod::ALL
        .iter()
        .zip(r.samples_filled)
        .filter(|(_, n)| *n > 0)
        .map(|(m, n)| format!("{} {n}", m.name()))
        .collect();
    let why: Vec<String> = [
        (LeftOpen::TooLong, "too long"),
        (LeftOpen::NoMethod, "no method could fill"),
        (LeftOpen::NoEstimate, "no stretch to estimate on"),
        (LeftOpen::EstimateTooHigh, "estimate above the limit"),
    ]
    .iter()
    .filter_map(|(w, what)| {
        let n = r.left_open(*w);
        (n > 0).then(|| format!("{n} {what}"))
    })
    .collect();
    println!(
        "{} of {} gaps filled ({} samples: {}; estimated RMS error {} mm); {} left{}",
        r.gaps - r.gaps_unfilled,
        r.gaps,
        r.filled_samples(),
        if per.is_empty() {
            "-".to_owned()
        } else {
            per.join(", ")
        },
        r.estimated_rmse_m()
            .map_or_else(|| "-".to_owned(), |e| format!("{:.2}", e * 1e3)),
        r.gaps_unfilled,
        if why.is_empty() {
            String::new()
        } else {
            format!(" ({})", why.join(", "))
        }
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

/// Reads a skeleton.json, naming the file in errors; a skeleton with no markers is refused
/// here (it cannot label, fill or be solved), not blamed on the take later.
pub fn load_skeleton(path: &Path) -> Result<Skeleton> {
    let skeleton = Skeleton::from_json(&cio::read_text(path)?)
        .with_context(|| format!("{}", path.display()))?;
    if skeleton.markers.is_empty() {
        bail!(
            "{}: the skeleton's marker set is empty (\"markers\": []): no marker to label, fill or solve with",
            path.display()
        );
    }
    Ok(skeleton)
}

/// Fills a take's gaps; with a skeleton, solved on the take first, the skeleton fill is
/// tried where a rigid body cannot fill. Anonymous trajectories (`*N`) are neither filled
/// nor used as donors: they are what labelling could not name (ghosts among them).
pub fn fill_take(
    t: &mut MarkerTake,
    config: &FillConfig,
    skeleton: Option<&Skeleton>,
) -> Result<FillReport> {
    let unnamed: Vec<usize> = (0..t.markers())
        .filter(|&m| crate::track::unnamed::is_unnamed(&t.names[m]))
        .collect();
    let mut named = t.clone();
    crate::track::unnamed::drop_unnamed(&mut named);
    let solution = skeleton.map(|sk| {
        let s = SkeletonSolution::solve_with_progress(
            sk,
            &named,
            0..named.frames,
            &IkConfig::default(),
            &CliProgress::new(),
        );
        let (rms, _) = s.solution.marker_rms_max_m();
        println!(
            "skeleton solved on {} frames, marker RMS {} mm",
            s.solution.frame_count(),
            rms.map_or("-".to_owned(), |r| format!("{:.2}", r * 1e3))
        );
        s
    });
    let r = fill_gaps_with_progress(&mut named, config, solution.as_ref(), &CliProgress::new())?;
    for &m in &unnamed {
        named.push_marker_from(t, m);
    }
    *t = named;
    Ok(r)
}

/// Reads a labelling model (model.json), naming the file in errors.
pub fn load_model(path: &Path) -> Result<LabelModel> {
    let text = cio::read_text(path)?;
    LabelModel::from_json(&text).with_context(|| format!("{}", path.display()))
}

/// Re-tracks and labels a take: labels of the model's markers in the first
/// `seed_secs` (at least one frame) are seeds. With `from_scratch`, or when there is no
/// such label, seeds are found from the model alone
/// ([`crate::track::autolabel::find_seeds`] over the first second). A take's name matches
/// a model's with or without a subject prefix (`Subject:LASI`). What no label fits stays
/// as `*N` unless `drop_unlabelled`.
pub fn relabel(
    t: &MarkerTake,
    model: &LabelModel,
    args: &LabelArgs,
    link_config: &LinkConfig,
    swaps: &RefCell<Vec<SwapFixed>>,
) -> Result<MarkerTake> {
    relabel_with_fits(t, model, args, link_config, swaps).map(|(take, _)| take)
}

/// [`relabel`], also returning the fit of every named trajectory to the model (frames in
/// the take's own numbering from 0).
pub fn relabel_with_fits(
    t: &MarkerTake,
    model: &LabelModel,
    args: &LabelArgs,
    link_config: &LinkConfig,
    swaps: &RefCell<Vec<SwapFixed>>,
) -> Result<(MarkerTake, Vec<LabelFit>)> {
    let (seed_secs, from_scratch) = (args.seed_secs, args.from_scratch);
    let seed_frames = ((seed_secs * t.rate_hz).round() as usize).max(1);
    let to_model: Vec<Option<u32>> = t
        .names
        .iter()
        .map(|n| {
            model
                .names
                .iter()
                .position(|m| m == n || m == strip_subject(n))
                .map(|i| i as u32)
        })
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
        say!(
            "seeds from the model: frame {} names {} points (best different hypothesis: {})",
            seed.frame,
            seed.labels.len(),
            seed.runner_up
        );
        apply_seeds(&mut cloud, &seed);
    }
    let progress = CliProgress::new();
    let (tracks, lr) = link_with_progress(&cloud, link_config, &progress)?;
    let (out, reseeds) = label_reseeding(
        &cloud,
        &tracks,
        model,
        &args.label_config(),
        &AutoSeedConfig::default(),
        &ReseedConfig::default(),
        &progress,
    )?;
    if !reseeds.is_empty() {
        let frames: Vec<String> = reseeds
            .iter()
            .take(10)
            .map(|s| s.frame.to_string())
            .collect();
        say!(
            "seeds found again where the labelling lost the subject: {} frame(s) ({}{})",
            reseeds.len(),
            frames.join(", "),
            if reseeds.len() > frames.len() {
                ", …"
            } else {
                ""
            }
        );
    }
    let r = out.report;
    say!(
        "{} trajectories: {} seeded, {} labelled by the model, {} by continuity across a gap, {} unlabelled, {} swaps fixed",
        lr.trajectories, r.seeded, r.by_model, r.bridged, r.unlabelled, r.swaps_fixed
    );
    let fixed = named_swaps(&out.swaps_fixed, model);
    if !fixed.is_empty() {
        let shown: Vec<String> = fixed
            .iter()
            .take(10)
            .map(|x| format!("{} at frame {}", x.marker, x.frame))
            .collect();
        say!(
            "swaps fixed: {}{}",
            shown.join(", "),
            if fixed.len() > shown.len() {
                ", …"
            } else {
                ""
            }
        );
    }
    swaps.borrow_mut().extend(fixed);
    let fits = check_fit(&out.fits, model, args)?;
    Ok((
        finish_labelling(&cloud, &tracks, &out.point_labels, out.take, args),
        fits,
    ))
}

/// Where the table of trajectory fits of a labelled take is written: beside it,
/// `<file>.labels.csv` (as the fill table is `<file>.fills.csv`).
pub fn labels_table_path(take: &Path) -> PathBuf {
    let name = take
        .file_name()
        .map_or_else(|| "take".into(), |s| s.to_string_lossy().into_owned());
    take.with_file_name(format!("{name}.labels.csv"))
}

/// The fit of the labelling to the model, printed; an error when its median residual
/// exceeds `args.max_fit_z` (a model of another subject or marker set). Returns the fit
/// of every named trajectory with the model's names.
fn check_fit(
    fits: &[TrajectoryFit],
    model: &LabelModel,
    args: &LabelArgs,
) -> Result<Vec<LabelFit>> {
    let (median, named, low) = crate::track::label::fit_summary(fits);
    match median {
        Some(z) => say!(
            "fit to the model: median normalised residual {z:.2} over {named} named samples; {low} samples ({:.2} %) in trajectories of confidence < 0.5",
            100.0 * low as f64 / named.max(1) as f64
        ),
        None => say!("fit to the model: no named trajectory could be checked"),
    }
    if let Some(z) = median {
        if args.max_fit_z > 0.0 && z > args.max_fit_z {
            bail!(
                "the labelling does not fit the model: the named trajectories' distances to \
                 their partners are a median {z:.1} σ from the model's (at most {} accepted, \
                 --max-fit-z): is the model of another subject or marker set? Train one on \
                 this subject (label-train), or pass --max-fit-z 0 to accept the labels",
                args.max_fit_z
            );
        }
    }
    Ok(fits
        .iter()
        .map(|f| LabelFit {
            marker: model
                .names
                .get(f.label as usize)
                .cloned()
                .unwrap_or_default(),
            first_frame: f.first_frame,
            frames: f.frames,
            checked: f.checked,
            median_z: f.median_z,
            confidence: f.confidence,
        })
        .collect())
}

/// The swaps a labelling repaired, with the model's marker names (for reports).
fn named_swaps(swaps: &[crate::track::label::SwapFix], model: &LabelModel) -> Vec<SwapFixed> {
    swaps
        .iter()
        .map(|x| SwapFixed {
            marker: model
                .names
                .get(x.marker as usize)
                .cloned()
                .unwrap_or_default(),
            frame: x.frame,
        })
        .collect()
}

/// A name without its subject prefix (`Subject:LASI` → `LASI`).
pub fn strip_subject(name: &str) -> &str {
    name.rsplit_once(':').map_or(name, |(_, n)| n)
}

/// The labelled take with what no label fits kept as `*N` (or dropped with
/// `drop_unlabelled`), saying how many samples stayed unnamed.
fn finish_labelling(
    cloud: &PointCloudTake,
    tracks: &Trajectories,
    point_labels: &[Option<u32>],
    mut take: MarkerTake,
    args: &LabelArgs,
) -> MarkerTake {
    let named = take.present();
    let r = crate::track::unnamed::keep_unnamed(cloud, tracks, point_labels, &mut take);
    let pct = 100.0 * r.samples as f64 / cloud.len().max(1) as f64;
    if args.drop_unlabelled {
        crate::track::unnamed::drop_unnamed(&mut take);
        say!(
            "{named} of {} samples named; {} unnamed samples ({pct:.2} %) in {} trajectories dropped (--drop-unlabelled)",
            cloud.len(),
            r.samples,
            r.trajectories
        );
    } else {
        say!(
            "{named} of {} samples named; {} unnamed samples ({pct:.2} %) kept as {} trajectories *N",
            cloud.len(),
            r.samples,
            r.trajectories
        );
    }
    take
}

/// Re-tracks and labels a take by fitting `skeleton`: labels of the skeleton's markers in
/// the first `seed_secs` (at least one frame) are seeds.
pub fn relabel_with_skeleton(
    t: &MarkerTake,
    skeleton: &Skeleton,
    args: &LabelArgs,
    link_config: &LinkConfig,
) -> Result<MarkerTake> {
    let seed_frames = ((args.seed_secs * t.rate_hz).round() as usize).max(1);
    let to_skeleton: Vec<Option<u32>> = t
        .names
        .iter()
        .map(|n| {
            skeleton
                .marker(n)
                .or_else(|| skeleton.marker(strip_subject(n)))
                .map(|i| i as u32)
        })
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
    let progress = CliProgress::new();
    let (tracks, lr) = link_with_progress(&cloud, link_config, &progress)?;
    let out = label_with_skeleton_with_progress(
        &cloud,
        &tracks,
        skeleton,
        &SkeletonLabelConfig::default(),
        &IkConfig::default(),
        &progress,
    )?;
    let r = out.report;
    say!(
        "{} trajectories: {} seeded, {} pieces labelled by the skeleton, {} unlabelled, {} cut at a label change",
        lr.trajectories, r.seeded, r.by_model, r.unlabelled, r.swaps_fixed
    );
    Ok(finish_labelling(
        &cloud,
        &tracks,
        &out.point_labels,
        out.take,
        args,
    ))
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

/// A C3D source kept to write its parameters and sections back.
#[derive(Clone)]
pub struct C3dSource {
    path: PathBuf,
    file: C3dFile,
    up: UpAxis,
}

/// Reads a take (.c3d, .trc or points.csv at [`DEFAULT_CSV_RATE_HZ`]) as a
/// [`MarkerTake`] (metres, Z up).
pub fn load_take(path: &Path) -> Result<(MarkerTake, Option<C3dSource>)> {
    load_take_at(path, DEFAULT_CSV_RATE_HZ)
}

/// Reads a take (.c3d, .trc, or points.csv at `csv_rate_hz`) as a [`MarkerTake`]
/// (metres, Z up); a C3D source is kept to write its parameters back.
pub fn load_take_at(path: &Path, csv_rate_hz: f64) -> Result<(MarkerTake, Option<C3dSource>)> {
    match extension(path).as_str() {
        "c3d" => {
            let mut file = c3d::read_c3d(path)?;
            let up = UpAxis::from_parameters(&file.parameters).unwrap_or(UpAxis::Z);
            let mut m = file
                .markers(up)
                .with_context(|| format!("{}", path.display()))?;
            merge_duplicate_columns(path, &mut file, &mut m);
            let mut t = take_from_c3d(&m)?;
            apply_fill_table(path, &mut t, true)?;
            Ok((
                t,
                Some(C3dSource {
                    path: path.to_owned(),
                    file,
                    up,
                }),
            ))
        }
        "trc" => {
            let text = cio::read_text(path)?;
            let t = trc::parse_trc(&text, &path.display().to_string())?;
            let mut t = take_from_c3d(&C3dMarkers::from_trc(&t))?;
            apply_fill_table(path, &mut t, false)?;
            Ok((t, None))
        }
        "csv" => {
            if !(csv_rate_hz.is_finite() && csv_rate_hz > 0.0) {
                bail!("--rate-hz must be positive, got {csv_rate_hz}");
            }
            let text = cio::read_text(path)?;
            let mut t =
                cio::points::read_points_take(&text, &path.display().to_string(), csv_rate_hz)?;
            apply_fill_table(path, &mut t, false)?;
            Ok((t, None))
        }
        other => bail!(
            "{}: unknown take format {other:?} (expected .c3d, .trc or points.csv)",
            path.display()
        ),
    }
}

/// Writes a take (.c3d, .trc or .csv as points.csv). A C3D output made from a C3D `source`
/// carries its parameters, header events, analog samples and rotation section
/// (frame-aligned, see [`C3dFile::set_markers`]); whatever of the source is not carried
/// (sections that cannot be mapped onto the output's frames, everything beside the points
/// in a TRC or points.csv output) is named in a warning on stderr.
pub fn save_take(path: &Path, take: &MarkerTake, source: Option<&C3dSource>) -> Result<()> {
    let m = c3d_from_take(take);
    let mut dropped = Vec::new();
    let ext = extension(path);
    match ext.as_str() {
        "c3d" => {
            let file = match source {
                Some(s) => {
                    let mut f = s.file.clone();
                    dropped = f.set_markers(&m, s.up)?;
                    dropped.extend(c3d::drop_rotations_that_do_not_fit(&mut f)?);
                    f
                }
                None => C3dFile::from_markers(&m, UpAxis::Z)?,
            };
            c3d::write_c3d(path, &file)?;
        }
        "trc" | "csv" => {
            if let Some(s) = source {
                let why = if ext == "trc" {
                    "a TRC file holds marker positions only"
                } else {
                    "points.csv holds marker positions only"
                };
                dropped = c3d::beyond_points(&s.file, why);
            }
            if ext == "trc" {
                write_text_atomic(path, &trc::write_trc(&m.to_trc(), TrcUnits::Mm))?;
            } else {
                cio::write_atomic(path, |w| cio::points::write_take_csv(w, take))?;
            }
        }
        other => bail!(
            "{}: unknown take format {other:?} (expected .c3d, .trc or .csv)",
            path.display()
        ),
    }
    if let Some(s) = source {
        for d in &dropped {
            eprintln!("{}", d.warning(&s.path, path));
        }
    }
    write_fill_table(path, take)
}

/// Saves `take` as a new C3D file at `path` (Z up) with `rotations` as its `ROTATION`
/// section, and its fill table. Returns a warning when the section cannot be written (it
/// would start past the last block `ROTATION:DATA_START` can name): the points are written
/// without it.
pub fn save_take_with_rotations(
    path: &Path,
    take: &MarkerTake,
    rotations: impl FnOnce(f64) -> c3d::RotationData,
) -> Result<Option<String>> {
    let mut file = C3dFile::from_markers(&c3d_from_take(take), UpAxis::Z)?;
    let k = c3d::metres_per_unit(&file.points.units).unwrap_or(1e-3);
    file.rotations = rotations(k);
    let mut warning = None;
    if !c3d::rotations_fit(&file)? {
        warning = Some(format!(
            "{}: the ROTATION section would start past block {}; the props' poses are in \
             their _poses.csv and the points only",
            path.display(),
            c3d::MAX_ROTATION_BLOCK
        ));
        file.rotations = c3d::RotationData::default();
    }
    c3d::write_c3d(path, &file)?;
    write_fill_table(path, take)?;
    Ok(warning)
}

/// A written take file for a "wrote …" line: the file and, when there is one, its fill table.
pub fn written_take(path: &Path) -> String {
    let side = fill_table_path(path);
    if side.is_file() {
        format!("{} and {}", path.display(), side.display())
    } else {
        path.display().to_string()
    }
}

/// The side table of a take file that keeps how each filled sample was made
/// (`<file>.fills.csv`): C3D, TRC and points.csv hold only that a sample was filled.
pub fn fill_table_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!("{name}.fills.csv"))
}

/// Writes the fill methods of `take` as runs
/// `marker,first_index,frames,method,estimated_error_mm` (frame indices from the take's
/// first frame; the estimate blank when unknown) beside `path`; a take with no fill of a
/// known method removes a stale table instead.
fn write_fill_table(path: &Path, take: &MarkerTake) -> Result<()> {
    write_fill_table_rows(path, &fill_table_rows(take, 0))
}

/// The fill table's rows of `take` (no header), frame indices offset by `offset` (the
/// take's first frame's index in the whole take).
pub fn fill_table_rows(take: &MarkerTake, offset: usize) -> String {
    let mut rows = String::new();
    for m in 0..take.markers() {
        let prov = take.trajectory_provenance(m);
        let run_key = |f: usize| {
            (
                prov[f].fill_method(),
                take.fill_error_m(m, f).map(f64::to_bits),
            )
        };
        let mut f = 0;
        while f < prov.len() {
            let Some(method) = prov[f].fill_method().filter(|&x| x != FillMethod::Imported) else {
                f += 1;
                continue;
            };
            let start = f;
            let key = run_key(f);
            while f < prov.len() && run_key(f) == key {
                f += 1;
            }
            let estimate = take
                .fill_error_m(m, start)
                .map_or_else(String::new, |e| format!("{:.3}", e * 1e3));
            let _ = writeln!(
                rows,
                "{},{},{},{},{estimate}",
                take.names[m],
                offset + start,
                f - start,
                method.name()
            );
        }
    }
    rows
}

/// Writes a fill table of `rows` beside `path` (or removes a stale one when there are none).
pub fn write_fill_table_rows(path: &Path, rows: &str) -> Result<()> {
    let side = fill_table_path(path);
    if rows.is_empty() {
        match std::fs::remove_file(&side) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(cio::IoError::os(&side, e).into()),
        }
        return Ok(());
    }
    write_text_atomic(
        &side,
        &format!("{FILL_TABLE_HEADER},estimated_error_mm\n{rows}"),
    )?;
    Ok(())
}

/// The first four columns of a fill side table (older tables have only these).
const FILL_TABLE_HEADER: &str = "marker,first_index,frames,method";

/// Restores the fill methods of `take` (read from `path`) from its side table, when there
/// is one: a run's present samples take the run's method — only those the file itself
/// holds as filled when it can say so (`file_marks_fills`: C3D), since TRC and points.csv
/// cannot.
fn apply_fill_table(path: &Path, take: &mut MarkerTake, file_marks_fills: bool) -> Result<()> {
    let side = fill_table_path(path);
    if !side.is_file() {
        return Ok(());
    }
    let text = cio::read_text(&side)?;
    let mut lines = text.lines();
    let header = lines.next().map(str::trim).unwrap_or_default();
    let with_estimate = header == format!("{FILL_TABLE_HEADER},estimated_error_mm");
    if !(with_estimate || header == FILL_TABLE_HEADER) {
        bail!(
            "{}: line 1: header is not {FILL_TABLE_HEADER}[,estimated_error_mm]",
            side.display()
        );
    }
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = |what: &str| anyhow::anyhow!("{}: line {n}: {what}", side.display());
        let (marker, first, frames, method, estimate) = match cells[..] {
            [m, a, n, x] if !with_estimate => (m, a, n, x, ""),
            [m, a, n, x, e] if with_estimate => (m, a, n, x, e),
            _ => {
                return Err(bad(&format!(
                    "expected {} cells",
                    4 + usize::from(with_estimate)
                )))
            }
        };
        let estimate_m = if estimate.is_empty() {
            None
        } else {
            let mm: f64 = estimate
                .parse()
                .ok()
                .filter(|e: &f64| e.is_finite() && *e >= 0.0)
                .ok_or_else(|| bad("estimated_error_mm is not a non-negative number"))?;
            Some(mm * 1e-3)
        };
        let m = take
            .marker(marker)
            .ok_or_else(|| bad(&format!("marker {marker:?} is not in {}", path.display())))?;
        let first: usize = first
            .parse()
            .map_err(|_| bad("first_index is not a number"))?;
        let frames: usize = frames.parse().map_err(|_| bad("frames is not a number"))?;
        let method = FillMethod::ALL
            .into_iter()
            .find(|x| x.name() == method)
            .ok_or_else(|| bad(&format!("unknown fill method {method:?}")))?;
        if first.saturating_add(frames) > take.frames {
            return Err(bad(&format!(
                "frames {first}..{} are beyond the take's {}",
                first.saturating_add(frames),
                take.frames
            )));
        }
        for f in first..first + frames {
            let filled_here = take.provenance(m, f) == Provenance::Filled(FillMethod::Imported);
            if let Some(p) = take
                .position(m, f)
                .filter(|_| filled_here || !file_marks_fills)
            {
                take.set_filled(m, f, p, method, estimate_m);
            }
        }
    }
    Ok(())
}

fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Merges the exact duplicate columns of the markers `m` of `file`, read from `path`
/// ([`C3dMarkers::merge_duplicates`]; none when `file` was written from a merged take),
/// records that in `file` so that takes written through it are not merged again
/// ([`C3dFile::record_merged_duplicates`]), and names the merged columns in one line on
/// stdout.
fn merge_duplicate_columns(path: &Path, file: &mut C3dFile, m: &mut C3dMarkers) {
    if file.duplicates_merged() {
        return;
    }
    let merged = m.merge_duplicates();
    file.record_merged_duplicates(&merged);
    if !merged.is_empty() {
        println!(
            "{}: merged {} duplicate columns (the same samples as an earlier column in every \
             frame): {}",
            path.display(),
            merged.len(),
            c3d::describe_duplicates(&merged)
        );
    }
}

/// C3D markers as a take: C3D's filled samples (residual 0) become
/// [`FillMethod::Imported`]; measured samples without residual or cameras (a file that
/// stores no residuals, TRC) become [`Provenance::MEASURED_UNKNOWN`].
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
/// filled take, the same with what no label fits kept as `*N` (nothing dropped), the model
/// and the summary lines.
pub fn demo_stage(
    scene: &Scene,
    points: &[PointFrame],
    report: &mut Report,
) -> Result<(MarkerTake, MarkerTake, LabelModel, Vec<StageLine>)> {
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
    report.gap_fill = gap_fill_against_truth(&fr, &take, scene);
    let mut cleaned = take.clone();
    let unnamed =
        crate::track::unnamed::keep_unnamed(&cloud, &tracks, &out.point_labels, &mut cleaned);
    report.labelling.unnamed_samples = Some(unnamed.samples);
    report.labelling.swaps_fixed = Some(named_swaps(&out.swaps_fixed, &model));
    report.labelling.unnamed_trajectories = Some(unnamed.trajectories);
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
                "{} gaps, {} samples filled, RMS {} mm (estimated {}), {} gaps left",
                fr.gaps,
                fr.filled_samples(),
                report
                    .gap_fill
                    .rmse_mm
                    .map_or("-".to_owned(), |r| format!("{r:.2}")),
                fr.estimated_rmse_m()
                    .map_or("-".to_owned(), |r| format!("{:.2}", r * 1e3)),
                fr.gaps_unfilled
            ),
            Some(fill_secs),
        ),
    ];
    Ok((take, cleaned, model, lines))
}

/// `gap_fill` of a fill run on a take of the scene's markers: its counts and estimates,
/// and against the scene's truth the RMS error overall and per method and the share of
/// filled gaps whose estimate is within a factor of 2 of their real RMS error.
pub fn gap_fill_against_truth(
    fr: &FillReport,
    take: &MarkerTake,
    scene: &Scene,
) -> crate::io::report::GapFillSection {
    let mut g = crate::io::report::GapFillSection::from_fill(fr);
    g.rmse_mm = filled_rmse_mm(take, scene, None).1;
    if let Some(per) = g.per_method.as_mut() {
        for pm in per {
            let m = FillMethod::ALL.into_iter().find(|m| m.name() == pm.method);
            pm.rmse_mm = m.and_then(|m| filled_rmse_mm(take, scene, Some(m)).1);
        }
    }
    let (mut within, mut n) = (0usize, 0usize);
    for o in &fr.outcomes {
        let (Some(_), Some(e)) = (o.method, o.estimated_error_m) else {
            continue;
        };
        let (mut s2, mut k) = (0.0, 0usize);
        for f in o.gap.first..o.gap.first + o.gap.len {
            if let (Some(p), Some(x)) = (
                take.position(o.gap.marker, f),
                scene.truth_at(f).get(o.gap.marker),
            ) {
                s2 += p.distance_squared(*x);
                k += 1;
            }
        }
        if k > 0 {
            let real = (s2 / k as f64).sqrt();
            n += 1;
            within += usize::from(e <= 2.0 * real && real <= 2.0 * e);
        }
    }
    g.estimate_within_2x = (n > 0).then(|| within as f64 / n as f64);
    g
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

/// The whole pipeline of tracking mode on one synthetic take, for `bench`: unlabelled
/// reconstruction, linking and labelling with the distance model (seeds found from the
/// model, as `process` does on an unlabelled take), and IK of the default skeleton on the
/// labelled markers. Made once ([`PipelineBench::new`]), timed with any thread count.
pub struct PipelineBench {
    scene: Scene,
    model: LabelModel,
    skeleton: Skeleton,
    reconstruct: ReconstructConfig,
    link: LinkConfig,
}

/// Best wall times of the parts of [`PipelineBench::time`], seconds.
#[derive(Debug, Clone, Copy)]
pub struct PipelineTimes {
    /// Unlabelled reconstruction of every frame.
    pub reconstruct_secs: f64,
    /// Linking and labelling the reconstructed points.
    pub track_label_secs: f64,
    /// IK of the labelled take.
    pub ik_secs: f64,
    /// The three in one run (the best run's sum, not the sum of the bests).
    pub total_secs: f64,
    /// Points reconstructed over the take.
    pub points: usize,
}

/// One frame through the pipeline with no state from earlier frames, microseconds.
#[derive(Debug, Clone, Copy)]
pub struct ColdFrame {
    /// Reconstruction by a new reconstructor (made before the clock starts).
    pub reconstruct_us: f64,
    /// Seeds found from the model on the frame alone, linked and labelled.
    pub track_label_us: f64,
    /// IK from the skeleton's rest pose.
    pub ik_us: f64,
    /// Whether the labelling named any point (a frame the model cannot seed on is timed
    /// up to the refusal).
    pub labelled: bool,
}

impl PipelineBench {
    /// The take (default scene: 39 markers, ghosts, occlusion) at `cameras` and `frames`,
    /// the distance model trained on another seed, and the default skeleton of its motion.
    pub fn new(cameras: usize, frames: usize) -> Result<Self> {
        let mut cfg = synthetic::SceneConfig {
            duration_secs: frames as f64 / 120.0,
            ..synthetic::SceneConfig::default()
        };
        cfg.rig.cameras = cameras;
        let scene = synthetic::generate(&cfg, None)?;
        let model = training_model(&scene)?;
        let skeleton =
            crate::skeleton::default::from_motion(&scene.motion, &scene.markers)?.skeleton;
        let reconstruct = ReconstructConfig {
            mode: Mode::Unlabelled,
            ..ReconstructConfig::default()
        }
        .with_sigma(cfg.noise.centroid_sigma_px);
        Ok(Self {
            scene,
            model,
            skeleton,
            reconstruct,
            link: TrackArgs::default().config()?,
        })
    }

    /// Frames of the take.
    pub fn frames(&self) -> usize {
        self.scene.frames.len()
    }

    /// Markers of the take's marker set.
    pub fn markers(&self) -> usize {
        self.scene.markers.len()
    }

    /// The labelled markers of `take` in the skeleton's marker order, for IK (a filled
    /// sample flagged as such).
    fn ik_take(&self, take: &MarkerTake) -> crate::skeleton::ik::MarkerTake {
        let count = self.skeleton.markers.len();
        let frames = take.frames;
        let mut out = crate::skeleton::ik::MarkerTake {
            marker_count: count,
            rate_hz: take.rate_hz,
            positions_m: vec![None; frames * count],
            filled: vec![false; frames * count],
        };
        for (m, name) in take.names.iter().enumerate() {
            let Some(k) = self.skeleton.marker(strip_subject(name)) else {
                continue;
            };
            for f in 0..frames {
                if let (Some(p), Some(slot)) =
                    (take.position(m, f), out.positions_m.get_mut(f * count + k))
                {
                    *slot = Some(p);
                    if let Some(x) = out.filled.get_mut(f * count + k) {
                        *x = take.provenance(m, f).fill_method().is_some();
                    }
                }
            }
        }
        out
    }

    /// Best wall times of `repeats` runs of the pipeline on a pool of `threads`.
    pub fn time(&self, threads: usize, repeats: usize) -> Result<PipelineTimes> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .context("building the thread pool")?;
        let ik_config = IkConfig {
            chunk_frames: self.frames().div_ceil(threads.max(1)).max(1),
            ..IkConfig::default()
        };
        let mut best: Option<PipelineTimes> = None;
        for _ in 0..repeats.max(1) {
            let r = pool.install(|| -> Result<PipelineTimes> {
                // As in the reconstruct figures, copying the input frames is the reader's
                // work and is done before the clock starts.
                let mut input = self.scene.frames.clone().into_iter();
                let swaps = RefCell::default();
                let t0 = Instant::now();
                let mut pts = Vec::with_capacity(self.frames());
                crate::reconstruct::pipeline::reconstruct_stream(
                    &self.scene.rig,
                    &self.scene.info,
                    || Ok::<_, std::convert::Infallible>(input.next()),
                    &self.reconstruct,
                    |_, p| {
                        pts.push(p);
                        Ok(())
                    },
                )
                .map_err(|e| anyhow::anyhow!("{e}"))?;
                let t1 = Instant::now();
                let points = pts.iter().map(PointFrame::len).sum();
                let take = crate::track::cloud::take_from_point_frames(
                    &pts,
                    Vec::new(),
                    self.scene.config.rate_hz,
                );
                drop(pts);
                let labelled = relabel(
                    &take,
                    &self.model,
                    &LabelArgs::default(),
                    &self.link,
                    &swaps,
                )?;
                let t2 = Instant::now();
                let solved = crate::skeleton::ik::solve_take(
                    &self.skeleton,
                    &self.ik_take(&labelled),
                    &ik_config,
                );
                let t3 = Instant::now();
                std::hint::black_box(solved);
                Ok(PipelineTimes {
                    reconstruct_secs: (t1 - t0).as_secs_f64(),
                    track_label_secs: (t2 - t1).as_secs_f64(),
                    ik_secs: (t3 - t2).as_secs_f64(),
                    total_secs: (t3 - t0).as_secs_f64(),
                    points,
                })
            })?;
            best = Some(match best {
                Some(b) if b.total_secs <= r.total_secs => b,
                _ => r,
            });
        }
        best.context("no run")
    }

    /// `samples` frames spread over the take, each put through the pipeline with no state
    /// from the frames before it (a new reconstructor, seeds found on the frame alone, IK
    /// from the rest pose): the cost of a first frame, or of a frame after the track was
    /// lost. One thread.
    pub fn cold_frames(&self, samples: usize) -> Result<Vec<ColdFrame>> {
        let n = self.frames();
        let samples = samples.clamp(1, n.max(1));
        let ik_config = IkConfig::default();
        let rate_hz = self.scene.config.rate_hz;
        let swaps = RefCell::default();
        let mut out = Vec::with_capacity(samples);
        for s in 0..samples {
            let Some(frame) = self.scene.frames.get(s * n / samples) else {
                continue;
            };
            let mut r = crate::reconstruct::pipeline::FrameReconstructor::new(
                &self.scene.rig,
                &self.scene.info,
                &self.reconstruct,
            )
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut solver = crate::skeleton::ik::Solver::new(&self.skeleton, &ik_config);
            let t0 = Instant::now();
            let points = r.push(frame);
            let t1 = Instant::now();
            let take = crate::track::cloud::take_from_point_frames(&[points], Vec::new(), rate_hz);
            let labelled = relabel(
                &take,
                &self.model,
                &LabelArgs::default(),
                &self.link,
                &swaps,
            );
            let t2 = Instant::now();
            let named = labelled.as_ref().ok().map(|t| self.ik_take(t));
            if let Some(t) = &named {
                let (positions, filled) = t.frame(0);
                std::hint::black_box(solver.solve_frame(0, positions, filled, None));
            }
            let t3 = Instant::now();
            out.push(ColdFrame {
                reconstruct_us: (t1 - t0).as_secs_f64() * 1e6,
                track_label_us: (t2 - t1).as_secs_f64() * 1e6,
                ik_us: (t3 - t2).as_secs_f64() * 1e6,
                labelled: named.is_some_and(|t| t.positions_m.iter().any(Option::is_some)),
            });
        }
        Ok(out)
    }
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

    /// A track command from its command line (after `capture-solver`).
    fn command(args: &[&str]) -> TrackCommand {
        #[derive(clap::Parser)]
        struct Wrapper {
            #[command(subcommand)]
            command: TrackCommand,
        }
        let argv = std::iter::once("capture-solver").chain(args.iter().copied());
        <Wrapper as clap::Parser>::try_parse_from(argv)
            .expect("parses")
            .command
    }

    fn s(p: &Path) -> &str {
        p.to_str().expect("utf-8 path")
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
        run(command(&[
            "label",
            s(&take),
            "--skeleton",
            s(&sk),
            "--out",
            s(&dir),
            "--format",
            "trc",
        ]))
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
        run(command(&[
            "fill",
            s(&out),
            "--skeleton",
            s(&sk),
            "--out",
            s(&dir),
            "--format",
            "trc",
        ]))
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
        run(command(&[
            "label",
            s(&take),
            "--model",
            s(&m),
            "--out",
            s(&dir),
            "--format",
            "trc",
            "--from-scratch",
        ]))
        .expect("labels");
        let (input, _) = load_take(&take).expect("reads");
        let (labelled, _) = load_take(&out).expect("reads");
        assert_same_samples(&labelled, &input);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn fill_methods_survive_a_c3d_hop_in_the_side_table() {
        let mut t = MarkerTake::new(vec!["A".into(), "B".into()], 6, 100.0);
        for f in 0..6 {
            t.set(0, f, DVec3::X * f as f64, Provenance::MEASURED_UNKNOWN);
            t.set(1, f, DVec3::Y * f as f64, Provenance::MEASURED_UNKNOWN);
        }
        t.set_filled(0, 2, DVec3::Z, FillMethod::RigidBody, Some(0.0012));
        t.set_filled(0, 3, DVec3::Z, FillMethod::RigidBody, Some(0.0012));
        t.set(1, 4, DVec3::Z, Provenance::Filled(FillMethod::Spline));
        let dir = std::env::temp_dir().join(format!("fill-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        for ext in ["c3d", "trc", "csv"] {
            let path = dir.join(format!("take.{ext}"));
            save_take(&path, &t, None).expect("writes");
            let (back, _) = load_take(&path).expect("reads");
            for (m, f) in [(0, 2), (0, 3), (1, 4), (0, 0)] {
                assert_eq!(
                    back.provenance(m, f).fill_method(),
                    t.provenance(m, f).fill_method(),
                    "{ext} {m} {f}"
                );
                // The estimate survives to the micrometre the table writes.
                let (e, want) = (back.fill_error_m(m, f), t.fill_error_m(m, f));
                assert_eq!(e.is_some(), want.is_some(), "{ext} {m} {f}");
                if let (Some(e), Some(w)) = (e, want) {
                    assert!((e - w).abs() < 1e-6, "{ext} {m} {f}: {e} vs {w}");
                }
            }
            // A table written before estimates were kept (four columns) still reads.
            let side = fill_table_path(&path);
            let mut old = String::new();
            for l in std::fs::read_to_string(&side).expect("table").lines() {
                old.push_str(l.rsplit_once(',').map_or(l, |(head, _)| head));
                old.push('\n');
            }
            std::fs::write(&side, old).expect("writes");
            let (four, _) = load_take(&path).expect("reads a four-column table");
            assert_eq!(
                four.provenance(0, 2).fill_method(),
                Some(FillMethod::RigidBody)
            );
            assert_eq!(four.fill_error_m(0, 2), None);
            // Without the table a C3D only says "filled"; TRC and points.csv cannot say it.
            std::fs::remove_file(fill_table_path(&path)).expect("table written");
            let (bare, _) = load_take(&path).expect("reads");
            let expected = if ext == "c3d" {
                Provenance::Filled(FillMethod::Imported)
            } else {
                Provenance::MEASURED_UNKNOWN
            };
            assert_eq!(
                bare.provenance(0, 2).fill_method(),
                expected.fill_method(),
                "{ext}"
            );
        }
        // A take without fills removes a stale table.
        let path = dir.join("take.c3d");
        save_take(&path, &t, None).expect("writes");
        let mut plain = t.clone();
        plain.set(0, 2, DVec3::Z, Provenance::MEASURED_UNKNOWN);
        plain.set(0, 3, DVec3::Z, Provenance::MEASURED_UNKNOWN);
        plain.set(1, 4, DVec3::Z, Provenance::MEASURED_UNKNOWN);
        save_take(&path, &plain, None).expect("writes");
        assert!(!fill_table_path(&path).exists());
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
