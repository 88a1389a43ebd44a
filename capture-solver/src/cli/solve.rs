//! `capture-solver solve`: fits a skeleton to a labelled marker take (`.c3d`, `.trc` or
//! `points.csv`) and writes, into the output folder, `solved.bvh`, `solved.glb`, the
//! per-frame report `ik_frames.csv` (marker RMS and max in mm, worst marker, iterations,
//! termination), `solved_joints.csv` (world joint positions, metres, Z up), the joint
//! angles as an OpenSim motion `solved.mot` and as `joint_angles.csv` (see
//! [`crate::io::mot`]), and `skeleton_calibrated.json` when calibrating; the demo's IK
//! stage; the IK benchmark figure.
//!
//! Before solving, the take's marker names are matched to the skeleton's: subject prefixes
//! (`Subject:LASI`) are stripped unless asked not to, a `--marker-map` renames, and markers
//! the skeleton lacks (and unlabelled `*N` trajectories) are ignored with one warning. The
//! take's scale is checked against the skeleton's rest pose ([`SCALE_RATIO_LIMIT`]) so that
//! a take in millimetres is refused with a hint instead of being solved into nonsense; after
//! solving, a marker RMS above [`RMS_WARNING_MM`] is warned about.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use glam::DVec3;

use crate::io::{self, report::Report, write_text_atomic};
use crate::skeleton::animation::{AnimJoint, Animation};
use crate::skeleton::calibrate::{self, CalibrationConfig};
use crate::skeleton::default::{self, BodySkeleton};
use crate::skeleton::ik::{self, IkConfig, MarkerTake, SkeletonTake};
use crate::skeleton::Skeleton;
use crate::synthetic::{self, Motion, Scene};
use crate::track::fill;
use crate::track::take::{FillMethod, MarkerTake as TrackTake, Provenance};

/// Marker RMS over the whole take above which `solve` warns, millimetres.
///
/// OpenSim's inverse-kinematics guidance ("Getting Started with Inverse Kinematics",
/// best practices) asks for an RMS marker error under about 1–2 cm and a maximum under
/// 2–4 cm; we warn at the top of the RMS range. A subject-calibrated skeleton on a clean
/// take solves to a few millimetres, so 20 mm means a skeleton that does not fit the
/// subject (not calibrated, wrong subject) or mislabelled or swapped markers.
pub const RMS_WARNING_MM: f64 = 20.0;

/// The take's size relative to the skeleton's must lie within
/// `[1 / SCALE_RATIO_LIMIT, SCALE_RATIO_LIMIT]`, or `solve` refuses the take.
///
/// The ratio is the median over sampled frames of the per-frame median of
/// `|p_a − p_b|_take / |p_a − p_b|_rest` over pairs of markers present in the frame, with
/// the rest pose the skeleton's forward kinematics at zero coordinates. People differ in
/// size by well under 2×, and pose changes the distances between markers on different
/// segments by less than that in the median; a wrong unit is a factor of 10, 100 or 1000.
/// 5 leaves room for children and unusual poses and still catches every unit error.
pub const SCALE_RATIO_LIMIT: f64 = 5.0;

/// Most frames sampled (evenly) for the scale check.
pub const SCALE_SAMPLE_FRAMES: usize = 200;

/// Marker pairs closer than this in the rest pose are left out of the scale check, metres
/// (their ratio is dominated by placement noise).
const SCALE_MIN_PAIR_M: f64 = 0.02;

/// Length unit of a `points.csv` take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Units {
    /// Metres.
    #[default]
    M,
    /// Millimetres.
    Mm,
    /// Centimetres.
    Cm,
}

impl Units {
    /// Metres per unit.
    pub fn metres_per_unit(self) -> f64 {
        match self {
            Self::M => 1.0,
            Self::Mm => 1e-3,
            Self::Cm => 1e-2,
        }
    }
}

/// The calibration settings a user tunes, as the TOML/JSON table `[solve.calibration]`
/// (field names below, millimetres where a length; every field optional, unknown fields
/// rejected). Defaults are [`CalibrationConfig::default`]'s; see
/// [`crate::skeleton::calibrate`] for what each one weighs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationArgs {
    /// Frames used, spread over the calibration frames.
    pub frames: usize,
    /// One scale per axis of each segment (else one per segment).
    pub per_axis: bool,
    /// σ_y: spread of a measured marker about the model's (noise, skin motion), mm.
    pub measurement_sigma_mm: f64,
    /// σ_S: spread of a segment's scale about the subject's overall scale (fraction).
    pub scale_sigma: f64,
    /// σ_sym: spread of the difference of left and right scales (fraction).
    pub symmetry_sigma: f64,
    /// σ_x: spread of a marker's offset about its nominal place, mm.
    pub marker_sigma_mm: f64,
    /// The subject's overall scale, fixed (estimated when absent).
    pub overall_scale: Option<f64>,
    /// Warn when a segment's scale departs from the overall scale by more than this fraction.
    pub warn_ratio: f64,
    /// Warn when a marker is placed farther than this from its nominal place, mm.
    pub warn_marker_mm: f64,
}

impl Default for CalibrationArgs {
    fn default() -> Self {
        let c = CalibrationConfig::default();
        Self {
            frames: c.frames,
            per_axis: c.per_axis,
            measurement_sigma_mm: c.measurement_sigma_m * 1e3,
            scale_sigma: c.scale_sigma,
            symmetry_sigma: c.symmetry_sigma,
            marker_sigma_mm: c.marker_sigma_m * 1e3,
            overall_scale: c.overall_scale,
            warn_ratio: c.warn_ratio,
            warn_marker_mm: c.warn_marker_m * 1e3,
        }
    }
}

impl CalibrationArgs {
    /// The library settings.
    pub fn config(&self) -> CalibrationConfig {
        CalibrationConfig {
            frames: self.frames,
            per_axis: self.per_axis,
            measurement_sigma_m: self.measurement_sigma_mm * 1e-3,
            scale_sigma: self.scale_sigma,
            symmetry_sigma: self.symmetry_sigma,
            marker_sigma_m: self.marker_sigma_mm * 1e-3,
            overall_scale: self.overall_scale,
            warn_ratio: self.warn_ratio,
            warn_marker_m: self.warn_marker_mm * 1e-3,
            ..CalibrationConfig::default()
        }
    }
}

/// The IK settings a user tunes, as command-line flags (`--ik-…`) and as a TOML/JSON table
/// (field names below; every field optional, unknown fields rejected). Defaults are
/// [`IkConfig::default`]'s.
#[derive(Debug, Clone, PartialEq, clap::Args, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IkArgs {
    /// Most Levenberg–Marquardt iterations per frame.
    #[arg(long = "ik-max-iterations", default_value_t = IkConfig::default().max_iterations)]
    pub max_iterations: usize,
    /// A warm-started frame whose marker RMS exceeds 1.25 × the previous frame's RMS plus
    /// this allowance (or that stops at the iteration cap) is solved again from a cold start
    /// (the better fit is kept), millimetres.
    #[arg(
        long = "ik-cold-restart-mm",
        default_value_t = IkConfig::default().cold_restart_rms_m * 1e3
    )]
    pub cold_restart_mm: f64,
    /// Weight of the temporal smoothness term towards the previous frame's solution (per
    /// rad² or m² of coordinate change, against m² of marker residual); 0 disables it.
    #[arg(long = "ik-smoothness", default_value_t = IkConfig::default().smoothness_weight)]
    pub smoothness_weight: f64,
    /// Weight factor of gap-filled marker samples (measured ones weigh 1).
    #[arg(long = "ik-filled-weight", default_value_t = IkConfig::default().filled_weight)]
    pub filled_weight: f64,
}

impl Default for IkArgs {
    fn default() -> Self {
        let c = IkConfig::default();
        Self {
            max_iterations: c.max_iterations,
            cold_restart_mm: c.cold_restart_rms_m * 1e3,
            smoothness_weight: c.smoothness_weight,
            filled_weight: c.filled_weight,
        }
    }
}

impl IkArgs {
    /// The IK configuration: [`IkConfig::default`] with these settings.
    pub fn config(&self) -> IkConfig {
        IkConfig {
            max_iterations: self.max_iterations,
            cold_restart_rms_m: self.cold_restart_mm / 1e3,
            smoothness_weight: self.smoothness_weight,
            filled_weight: self.filled_weight,
            ..IkConfig::default()
        }
    }
}

/// `capture-solver solve` arguments.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  capture-solver solve --markers filtered/filtered.c3d --skeleton demo-out/skeleton.json --out solved\n  capture-solver solve --markers take.csv --units mm --marker-map names.toml --skeleton skeleton.json --calibrate-frames 60 --out solved"
)]
pub struct SolveArgs {
    /// Labelled markers: a `.c3d`, a `.trc`, or `points.csv` (from `reconstruct --mode
    /// labelled`).
    #[arg(long)]
    pub markers: PathBuf,
    /// Skeleton (skeleton.json).
    #[arg(long)]
    pub skeleton: PathBuf,
    /// Output folder (created with its parents).
    #[arg(long)]
    pub out: PathBuf,
    /// Frame rate of a points.csv take, Hz (C3D and TRC carry their own).
    #[arg(long, default_value_t = 120.0)]
    pub rate_hz: f64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Calibrate the skeleton to the subject on the first N frames first (writes
    /// skeleton_calibrated.json).
    #[arg(long)]
    pub calibrate_frames: Option<usize>,
    /// TOML table renaming the take's markers, old name = new name (`"LASIS" = "LASI"`).
    /// A key matches the full name or the name without its subject prefix.
    #[arg(long)]
    pub marker_map: Option<PathBuf>,
    /// Keep subject prefixes (`Subject:LASI`); by default everything up to the last `:` is
    /// stripped.
    #[arg(long)]
    pub keep_prefixes: bool,
    /// Length unit of a points.csv take's coordinates. Applies to points.csv only: C3D
    /// (POINT:UNITS) and TRC (its Units field) carry their own units and ignore this.
    #[arg(long, value_enum, default_value_t = Units::M)]
    pub units: Units,
    /// Also draw the markers in solved.glb, as animated points (hidden where missing).
    #[arg(long)]
    pub glb_markers: bool,
    /// IK settings.
    #[command(flatten)]
    pub ik: IkArgs,
}

/// What [`solve_take`] does besides solving.
#[derive(Debug, Clone, Default)]
pub struct SolveOptions {
    /// Renames of the take's markers, old name → new name (matched against the full name
    /// first, then against the name without its subject prefix).
    pub marker_map: Option<BTreeMap<String, String>>,
    /// Keep subject prefixes (`Subject:LASI`) instead of stripping up to the last `:`.
    pub keep_prefixes: bool,
    /// Calibrate the skeleton on the first N frames first.
    pub calibrate_frames: Option<usize>,
    /// Calibration settings (used with `calibrate_frames`).
    pub calibration: CalibrationConfig,
    /// IK settings.
    pub ik: IkConfig,
    /// Worker threads (`None`: all cores).
    pub threads: Option<usize>,
    /// Draw the markers in solved.glb.
    pub glb_markers: bool,
}

/// What [`solve_take`] did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SolveSummary {
    /// Frames solved.
    pub frames: usize,
    /// Coordinates of the skeleton.
    pub dof: usize,
    /// Marker RMS over every used sample of the take, millimetres (`None`: no frame solved).
    pub marker_rms_mm: Option<f64>,
    /// Largest marker residual of the take, millimetres.
    pub marker_max_mm: Option<f64>,
    /// The take's markers left out: names the skeleton lacks (after prefix stripping and
    /// renaming) and unlabelled `*N` trajectories, in the take's order.
    pub ignored_markers: Vec<String>,
    /// Warnings (each also printed on stderr once).
    pub warnings: Vec<String>,
    /// Every file written, in the order written.
    pub written: Vec<PathBuf>,
    /// Seconds spent in IK.
    pub secs: f64,
}

/// Labelled marker samples by name, as read from a points.csv file.
#[derive(Debug)]
struct NamedTake {
    names: Vec<String>,
    frames: usize,
    /// frames × names.
    positions_m: Vec<Option<DVec3>>,
}

/// Reads `points.csv` (as `reconstruct` writes it; unlabelled rows are skipped).
fn read_points_csv(path: &Path, rate_hz: f64) -> Result<NamedTake> {
    let text = io::read_text(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .with_context(|| format!("{}: line 1: no column {name:?}", path.display()))
    };
    let (cf, cl, cx, cy, cz) = (
        col("frame")?,
        col("label")?,
        col("x_m")?,
        col("y_m")?,
        col("z_m")?,
    );
    // (frame, label, position, line)
    let mut rows: Vec<(usize, String, DVec3, usize)> = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        let get = |c: usize, what: &str| {
            fields
                .get(c)
                .copied()
                .with_context(|| format!("{}: line {}: missing {what}", path.display(), i + 2))
        };
        let label = get(cl, "label")?.trim();
        if label.is_empty() {
            continue;
        }
        let num = |c: usize, what: &str| -> Result<f64> {
            let s = get(c, what)?;
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| {
                    format!(
                        "{}: line {}: {what} {s:?} is not a finite number",
                        path.display(),
                        i + 2
                    )
                })
        };
        let frame = get(cf, "frame")?
            .trim()
            .parse::<usize>()
            .with_context(|| format!("{}: line {}: bad frame number", path.display(), i + 2))?;
        rows.push((
            frame,
            label.to_owned(),
            DVec3::new(num(cx, "x_m")?, num(cy, "y_m")?, num(cz, "z_m")?),
            i + 2,
        ));
    }
    // Solve's take starts at frame 0: the span checked is from 0.
    let frame_lines: Vec<(u64, usize)> = std::iter::once((0, 0))
        .chain(rows.iter().map(|r| (r.0 as u64, r.3)))
        .collect();
    io::points::check_frame_span(&frame_lines, &path.display().to_string(), rate_hz)?;
    drop(frame_lines);
    let mut names: Vec<String> = rows.iter().map(|r| r.1.clone()).collect();
    names.sort();
    names.dedup();
    let frames = rows.iter().map(|r| r.0 + 1).max().unwrap_or(0);
    let mut positions_m = vec![None; frames * names.len()];
    for (f, label, p, _) in rows {
        if let Ok(m) = names.binary_search(&label) {
            if let Some(slot) = positions_m.get_mut(f * names.len() + m) {
                *slot = Some(p);
            }
        }
    }
    Ok(NamedTake {
        names,
        frames,
        positions_m,
    })
}

/// A points.csv take as a [`TrackTake`], coordinates scaled by `metres_per_unit`, every
/// sample measured with unknown cameras.
fn track_take_from_named(named: &NamedTake, rate_hz: f64, metres_per_unit: f64) -> TrackTake {
    let mut take = TrackTake::new(named.names.clone(), named.frames, rate_hz);
    let n = named.names.len();
    for f in 0..named.frames {
        for m in 0..n {
            if let Some(Some(p)) = named.positions_m.get(f * n + m) {
                take.set(m, f, *p * metres_per_unit, Provenance::MEASURED_UNKNOWN);
            }
        }
    }
    take
}

/// Reads a marker take: `.c3d` and `.trc` through [`super::track::load_take`] (their own
/// units, Z up), `.csv` as points.csv in `units` at `rate_hz`.
fn read_markers(path: &Path, units: Units, rate_hz: f64) -> Result<TrackTake> {
    let source = path.display().to_string();
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "c3d" | "trc" => {
            if units != Units::M {
                eprintln!(
                    "warning: --units applies to points.csv only; {source} carries its own units"
                );
            }
            let (take, _) = super::track::load_take(path).map_err(|e| {
                if format!("{e:#}").contains(&source) {
                    e
                } else {
                    e.context(source.clone())
                }
            })?;
            Ok(take)
        }
        "csv" => {
            if !(rate_hz.is_finite() && rate_hz > 0.0) {
                bail!("--rate-hz must be positive, got {rate_hz}");
            }
            let named = read_points_csv(path, rate_hz)?;
            if named.frames == 0 || named.names.is_empty() {
                bail!(
                    "{source}: no labelled markers (reconstruct with --mode labelled, or label the take first)"
                );
            }
            Ok(track_take_from_named(
                &named,
                rate_hz,
                units.metres_per_unit(),
            ))
        }
        other => bail!(
            "{source}: unknown marker file type {other:?} (expected .c3d, .trc or points.csv)"
        ),
    }
}

/// Reads a `--marker-map` TOML file: a table of old name = new name.
pub fn read_marker_map(path: &Path) -> Result<BTreeMap<String, String>> {
    let text = io::read_text(path)?;
    let map: BTreeMap<String, String> = toml::from_str(&text).map_err(|e| {
        let line = e
            .span()
            .map_or(1, |s| text.get(..s.start).unwrap_or("").matches('\n').count() + 1);
        anyhow::anyhow!(
            "{}: line {line}: {} (expected a table of old name = new name, e.g. \"LASIS\" = \"LASI\")",
            path.display(),
            e.message().trim()
        )
    })?;
    if let Some((old, _)) = map.iter().find(|(_, new)| new.trim().is_empty()) {
        bail!("{}: {old:?} is renamed to an empty name", path.display());
    }
    Ok(map)
}

/// Whether a take name is an unlabelled trajectory (`*N`, or empty).
fn is_unlabelled(name: &str) -> bool {
    let name = name.trim();
    name.is_empty()
        || name
            .strip_prefix('*')
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// The name a take marker has for the skeleton: the map's entry for the full name, else the
/// name without its subject prefix (unless kept) and the map's entry for that.
fn skeleton_name<'a>(name: &'a str, options: &'a SolveOptions) -> &'a str {
    let map = options.marker_map.as_ref();
    if let Some(new) = map.and_then(|m| m.get(name)) {
        return new;
    }
    let base = if options.keep_prefixes {
        name
    } else {
        match name.rsplit_once(':') {
            Some((_, b)) if !b.is_empty() => b,
            _ => name,
        }
    };
    map.and_then(|m| m.get(base)).map_or(base, String::as_str)
}

/// The take matched to the skeleton: per take marker the skeleton marker it is, and the
/// names ignored.
struct Matched {
    target: Vec<Option<usize>>,
    ignored: Vec<String>,
}

fn match_markers(
    take: &TrackTake,
    skeleton: &Skeleton,
    options: &SolveOptions,
    source: &str,
) -> Result<Matched> {
    let mut target = Vec::with_capacity(take.names.len());
    let mut ignored = Vec::new();
    let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
    for orig in &take.names {
        if is_unlabelled(orig) {
            target.push(None);
            ignored.push(orig.clone());
            continue;
        }
        let new = skeleton_name(orig, options);
        if let Some(first) = seen.insert(new, orig) {
            bail!(
                "{source}: markers {first:?} and {orig:?} both become {new:?} (prefix stripping or --marker-map); \
                 pass --keep-prefixes or rename one with --marker-map"
            );
        }
        let s = skeleton.marker(new);
        if s.is_none() {
            ignored.push(if new == orig {
                orig.clone()
            } else {
                format!("{new} ({orig})")
            });
        }
        target.push(s);
    }
    Ok(Matched { target, ignored })
}

/// The matched samples in the skeleton's marker order (filled samples flagged).
fn ik_input(take: &TrackTake, skeleton: &Skeleton, target: &[Option<usize>]) -> MarkerTake {
    let count = skeleton.markers.len();
    let mut positions = vec![None; take.frames * count];
    let mut filled = vec![false; take.frames * count];
    for (m, s) in target.iter().enumerate() {
        let Some(s) = *s else { continue };
        for f in 0..take.frames {
            if let (Some(p), Some(slot), Some(fl)) = (
                take.position(m, f),
                positions.get_mut(f * count + s),
                filled.get_mut(f * count + s),
            ) {
                *slot = Some(p);
                *fl = take.provenance(m, f).fill_method().is_some();
            }
        }
    }
    MarkerTake {
        marker_count: count,
        rate_hz: take.rate_hz,
        positions_m: positions,
        filled,
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// The take's size relative to the skeleton's rest pose (see [`SCALE_RATIO_LIMIT`]), and
/// the frames it was measured on; `None` when no frame has two markers far enough apart.
fn scale_ratio(skeleton: &Skeleton, take: &MarkerTake) -> Option<(f64, usize)> {
    let mut world = Vec::new();
    skeleton.forward(&vec![0.0; skeleton.dof_count()], &mut world);
    let rest = skeleton.markers_in_world(&world);
    let frames = take.frame_count();
    let step = frames.div_ceil(SCALE_SAMPLE_FRAMES).max(1);
    let mut per_frame = Vec::new();
    let mut ratios = Vec::new();
    for f in (0..frames).step_by(step) {
        let (positions, _) = take.frame(f);
        ratios.clear();
        for (a, pa) in positions.iter().enumerate() {
            let Some(pa) = pa else { continue };
            for (b, pb) in positions.iter().enumerate().skip(a + 1) {
                let Some(pb) = pb else { continue };
                let (Some(ra), Some(rb)) = (rest.get(a), rest.get(b)) else {
                    continue;
                };
                let d_rest = ra.distance(*rb);
                if d_rest >= SCALE_MIN_PAIR_M {
                    ratios.push(pa.distance(*pb) / d_rest);
                }
            }
        }
        if let Some(m) = median(&mut ratios) {
            per_frame.push(m);
        }
    }
    let n = per_frame.len();
    median(&mut per_frame).map(|r| (r, n))
}

/// What a scale ratio outside the limits most likely means.
fn scale_hint(ratio: f64) -> &'static str {
    if (300.0..3000.0).contains(&ratio) {
        "the points look like millimetres: pass --units mm (or check the file's POINT:UNITS)"
    } else if (30.0..300.0).contains(&ratio) {
        "the points look like centimetres: pass --units cm (or check the file's POINT:UNITS)"
    } else if ratio > 1.0 {
        "the take is much larger than the skeleton: check the take's units and that the skeleton is this subject's"
    } else if (1.0 / 3000.0..1.0 / 300.0).contains(&ratio) {
        "the points look like kilometres, or the skeleton is in millimetres (skeleton.json is in metres)"
    } else if (1.0 / 300.0..1.0 / 30.0).contains(&ratio) {
        "the skeleton looks like centimetres (skeleton.json is in metres)"
    } else {
        "the take is much smaller than the skeleton: check the skeleton's units (metres) and that it is this subject's"
    }
}

fn check_ik_config(c: &IkConfig) -> Result<()> {
    if c.max_iterations == 0 {
        bail!("IK setting max_iterations (--ik-max-iterations) must be at least 1");
    }
    if !(c.cold_restart_rms_m.is_finite() && c.cold_restart_rms_m > 0.0) {
        bail!(
            "IK setting cold_restart_mm (--ik-cold-restart-mm) must be positive, got {}",
            c.cold_restart_rms_m * 1e3
        );
    }
    if !(c.smoothness_weight.is_finite() && c.smoothness_weight >= 0.0) {
        bail!(
            "IK setting smoothness_weight (--ik-smoothness) must be ≥ 0, got {}",
            c.smoothness_weight
        );
    }
    if !(c.filled_weight.is_finite() && c.filled_weight >= 0.0) {
        bail!(
            "IK setting filled_weight (--ik-filled-weight) must be ≥ 0, got {}",
            c.filled_weight
        );
    }
    Ok(())
}

fn warn(warnings: &mut Vec<String>, w: String) {
    eprintln!("warning: {w}");
    warnings.push(w);
}

/// Solves `take` (named markers, metres, Z up; filled samples weigh
/// [`IkConfig::filled_weight`]) with `skeleton` and writes every output into `out` (created
/// with its parents): `solved.bvh`, `solved.glb`, `ik_frames.csv`, `solved_joints.csv`,
/// `solved.mot`, `joint_angles.csv`, and `skeleton_calibrated.json` when calibrating.
/// `source` names the take in messages.
///
/// Names are matched as the module doc says; fewer than [`IkConfig::min_markers`] matched
/// markers with samples, a collision of names, or a take whose size is not within
/// [`SCALE_RATIO_LIMIT`] of the skeleton's is an error. Warnings (ignored markers, a
/// marker RMS above [`RMS_WARNING_MM`], frames too sparse to solve) are printed on stderr
/// and returned in the summary.
pub fn solve_take(
    take: &TrackTake,
    skeleton: Skeleton,
    options: &SolveOptions,
    out: &Path,
    source: &str,
) -> Result<SolveSummary> {
    solve_take_with_solution(take, skeleton, options, out, source).map(|(s, _, _)| s)
}

/// [`solve_take`], also returning the solution and the skeleton it was solved with (the
/// calibrated one with `calibrate_frames`): what the Python package hands back as arrays.
pub fn solve_take_with_solution(
    take: &TrackTake,
    skeleton: Skeleton,
    options: &SolveOptions,
    out: &Path,
    source: &str,
) -> Result<(SolveSummary, SkeletonTake, Skeleton)> {
    let mut stream = SolveStream::new(skeleton, options, out, source)?.keep_solution();
    stream.push(take.clone())?;
    stream.finish_with_solution()
}

/// Frames IK solves at a time in a [`SolveStream`], in [`IkConfig::chunk_frames`]: the
/// chunks of a block run in parallel, and blocks start on chunk boundaries of the take, so
/// the solution is the one [`ik::solve_take`] gives on the whole take.
const STREAM_BLOCK_CHUNKS: usize = 32;

/// [`solve_take`] on a take that arrives in runs of frames: the checks (markers matched,
/// scale) and the calibration run on the first block, IK on each block as it fills, and
/// the outputs are written as the blocks are solved ([`super::solve_output`]: the files are
/// renamed into place at [`SolveStream::finish`]). What it holds is one block of the take,
/// not the take nor its solution (unless [`SolveStream::keep_solution`]; with
/// `--glb-markers` the markers' samples are kept for solved.glb).
pub struct SolveStream<'a> {
    skeleton: Skeleton,
    options: &'a SolveOptions,
    out: PathBuf,
    source: String,
    rate_hz: f64,
    held: Vec<TrackTake>,
    held_frames: usize,
    prepared: bool,
    /// The outputs, written as blocks are solved (made on the first block, after the
    /// calibration).
    writer: Option<super::solve_output::SolveWriter>,
    /// Frames solved so far.
    solved_frames: usize,
    /// The whole solution, kept only when asked for ([`SolveStream::keep_solution`]).
    kept: Option<SkeletonTake>,
    ignored: Vec<String>,
    /// The IK's marker samples of every frame, kept only to draw them in solved.glb
    /// (`--glb-markers`).
    marker_positions: Option<Vec<Option<DVec3>>>,
    warnings: Vec<String>,
    written: Vec<PathBuf>,
    secs: f64,
}

impl<'a> SolveStream<'a> {
    /// A solve of a take to come with `skeleton` into `out`; `source` names it in messages.
    pub fn new(
        skeleton: Skeleton,
        options: &'a SolveOptions,
        out: &Path,
        source: &str,
    ) -> Result<Self> {
        check_ik_config(&options.ik)?;
        Ok(Self {
            skeleton,
            options,
            out: out.to_owned(),
            source: source.to_owned(),
            rate_hz: 0.0,
            held: Vec::new(),
            held_frames: 0,
            prepared: false,
            writer: None,
            solved_frames: 0,
            kept: None,
            ignored: Vec::new(),
            marker_positions: options.glb_markers.then(Vec::new),
            warnings: Vec::new(),
            written: Vec::new(),
            secs: 0.0,
        })
    }

    /// Keeps the whole solution for [`SolveStream::finish_with_solution`] (it grows with the
    /// take; without it only one block is held).
    pub fn keep_solution(mut self) -> Self {
        self.kept = Some(SkeletonTake {
            dof_count: self.skeleton.dof_count(),
            coordinates: Vec::new(),
            reports: Vec::new(),
        });
        self
    }

    fn block_frames(&self) -> usize {
        self.options.ik.chunk_frames.max(1) * STREAM_BLOCK_CHUNKS
    }

    /// Takes the next run of frames; solves every block that is complete.
    pub fn push(&mut self, run: TrackTake) -> Result<()> {
        if run.frames == 0 {
            return Ok(());
        }
        if self.held.is_empty() && self.solved_frames == 0 {
            self.rate_hz = run.rate_hz;
            if !(run.rate_hz.is_finite() && run.rate_hz > 0.0) {
                bail!(
                    "{}: frame rate {} Hz is not positive",
                    self.source,
                    run.rate_hz
                );
            }
        }
        self.held_frames += run.frames;
        self.held.push(run);
        let block = self.block_frames();
        let first = block.max(self.options.calibrate_frames.unwrap_or(0));
        if !self.prepared && self.held_frames < first {
            return Ok(());
        }
        while self.held_frames >= block {
            self.solve_held(block)?;
        }
        Ok(())
    }

    /// Solves the first `frames` held frames (all of them when more are asked for).
    fn solve_held(&mut self, frames: usize) -> Result<()> {
        let Some(all) = crate::pipeline::join(std::mem::take(&mut self.held))? else {
            return Ok(());
        };
        let frames = frames.min(all.frames);
        let block = if frames == all.frames {
            all
        } else {
            let rest = all.frames_range(frames, all.frames - frames);
            let block = all.frames_range(0, frames);
            self.held = vec![rest];
            block
        };
        self.held_frames -= block.frames;
        let matched = match_markers(&block, &self.skeleton, self.options, &self.source)?;
        for n in matched.ignored {
            if !self.ignored.contains(&n) {
                self.ignored.push(n);
            }
        }
        let input = ik_input(&block, &self.skeleton, &matched.target);
        if !self.prepared {
            self.prepare(&block, &matched.target, &input)?;
        }
        if let Some(p) = &mut self.marker_positions {
            p.extend_from_slice(&input.positions_m);
        }
        let config = &self.options.ik;
        let t = Instant::now();
        let solve = |progress: &dyn crate::progress::Progress| match self.options.threads {
            Some(n) => rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .context("building the thread pool")
                .map(|pool| {
                    pool.install(|| {
                        ik::solve_take_with_progress(&self.skeleton, &input, config, progress)
                    })
                }),
            None => Ok(ik::solve_take_with_progress(
                &self.skeleton,
                &input,
                config,
                progress,
            )),
        };
        let solved = if self.prepared_whole() {
            solve(&super::progress::CliProgress::new())?
        } else {
            solve(&crate::progress::NoProgress)?
        };
        self.secs += t.elapsed().as_secs_f64();
        let mut solved = solved;
        let offset = self.solved_frames;
        for r in &mut solved.reports {
            r.frame += offset;
        }
        self.solved_frames += solved.frame_count();
        let writer = match &mut self.writer {
            Some(w) => w,
            None => self.writer.insert(super::solve_output::SolveWriter::new(
                &self.out,
                &self.skeleton,
                self.rate_hz,
            )?),
        };
        writer.push(&solved)?;
        if let Some(kept) = &mut self.kept {
            kept.coordinates.extend(solved.coordinates);
            kept.reports.extend(solved.reports);
        }
        Ok(())
    }

    /// Whether a block is the whole take so far (a take solved at once shows a progress
    /// bar; a streamed one's progress is the reconstruction's).
    fn prepared_whole(&self) -> bool {
        self.solved_frames == 0 && self.held_frames == 0
    }

    /// The checks and the calibration, on the first block.
    fn prepare(
        &mut self,
        block: &TrackTake,
        target: &[Option<usize>],
        input: &MarkerTake,
    ) -> Result<()> {
        let (config, options, source) = (&self.options.ik, self.options, self.source.as_str());
        let skeleton = &self.skeleton;
        let present: Vec<&str> = block
            .names
            .iter()
            .enumerate()
            .zip(target)
            .filter(|((m, _), s)| s.is_some() && block.trajectory(*m).iter().any(Option::is_some))
            .map(|((_, n), _)| skeleton_name(n, options))
            .collect();
        if present.len() < config.min_markers {
            let has: Vec<&str> = block
                .names
                .iter()
                .map(|n| skeleton_name(n, options))
                .collect();
            bail!(
                "{source}: only {} of the take's markers are in the skeleton's marker set ({} needed); \
                 the take has {}; the skeleton has {} (rename with --marker-map{})",
                present.len(),
                config.min_markers,
                if has.is_empty() { "none".to_owned() } else { has.join(", ") },
                skeleton.marker_names().join(", "),
                if options.keep_prefixes { ", or drop --keep-prefixes" } else { "" }
            );
        }
        if let Some((ratio, frames)) = scale_ratio(skeleton, input) {
            if !(1.0 / SCALE_RATIO_LIMIT..=SCALE_RATIO_LIMIT).contains(&ratio) {
                bail!(
                    "{source}: the markers are {ratio:.4}× the size of the skeleton's rest pose \
                     (median marker-pair distance over {frames} frames; accepted 1/{SCALE_RATIO_LIMIT}–{SCALE_RATIO_LIMIT}×): {}",
                    scale_hint(ratio)
                );
            }
        }
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        if let Some(n) = options.calibrate_frames {
            let n = n.min(input.frame_count()).max(1);
            let k = n * input.marker_count;
            let first = MarkerTake {
                marker_count: input.marker_count,
                rate_hz: input.rate_hz,
                positions_m: input.positions_m.get(..k).unwrap_or(&[]).to_vec(),
                filled: input.filled.get(..k).unwrap_or(&[]).to_vec(),
            };
            options
                .calibration
                .validate()
                .map_err(|e| anyhow::anyhow!("{source}: {e}"))?;
            let (calibrated, report) = calibrate::calibrate(skeleton, &first, &options.calibration);
            let path = self.out.join("skeleton_calibrated.json");
            write_text_atomic(&path, &calibrated.to_json())?;
            self.written.push(path);
            println!(
                "calibrated on {} of the first {n} frames: overall scale {:.3}, {} markers placed, residual {} mm",
                report.frames,
                report.overall_scale,
                report.markers_placed,
                report
                    .rms_m
                    .map_or_else(|| "-".to_owned(), |r| format!("{:.3}", r * 1e3))
            );
            for w in report.warnings {
                warn(&mut self.warnings, format!("{source}: {w}"));
            }
            self.skeleton = calibrated;
        }
        self.prepared = true;
        Ok(())
    }

    /// Solves what is still held, writes every output, and sums up.
    pub fn finish(self) -> Result<SolveSummary> {
        self.finish_with_solution().map(|(s, _, _)| s)
    }

    /// [`Self::finish`], also returning the solution (empty unless [`Self::keep_solution`]) and
    /// the skeleton solved with.
    pub fn finish_with_solution(mut self) -> Result<(SolveSummary, SkeletonTake, Skeleton)> {
        let source = self.source.clone();
        if self.held_frames + self.solved_frames == 0 {
            bail!("{source}: the take has no frames");
        }
        while self.held_frames > 0 {
            let n = self.held_frames;
            self.solve_held(n)?;
        }
        let mut warnings = std::mem::take(&mut self.warnings);
        if !self.ignored.is_empty() {
            let labelled: Vec<&str> = self
                .ignored
                .iter()
                .filter(|n| !is_unlabelled(n))
                .map(String::as_str)
                .collect();
            let unlabelled: Vec<&str> = self
                .ignored
                .iter()
                .filter(|n| is_unlabelled(n))
                .map(String::as_str)
                .collect();
            let mut w = format!(
                "{source}: ignoring {} of the take's markers the skeleton lacks",
                self.ignored.len()
            );
            if !labelled.is_empty() {
                let _ = write!(w, ": {}", labelled.join(", "));
            }
            if !unlabelled.is_empty() {
                let shown: Vec<&str> = unlabelled.iter().take(10).copied().collect();
                let _ = write!(
                    w,
                    "{} {} unlabelled trajector{} ({}{})",
                    if labelled.is_empty() { ":" } else { " and" },
                    unlabelled.len(),
                    if unlabelled.len() == 1 { "y" } else { "ies" },
                    shown.join(", "),
                    if unlabelled.len() > shown.len() {
                        ", …"
                    } else {
                        ""
                    }
                );
            }
            warn(&mut warnings, w);
        }
        let config = &self.options.ik;
        let mut written = std::mem::take(&mut self.written);
        let Some(writer) = self.writer.take() else {
            bail!("{source}: the take has no frames");
        };
        let names: Vec<String> = self
            .skeleton
            .markers
            .iter()
            .map(|m| m.name.clone())
            .collect();
        let markers = self
            .marker_positions
            .as_ref()
            .map(|p| io::gltf_markers::MarkerPoints {
                names: &names,
                positions_m: p,
            });
        let (rms, max) = writer.marker_rms_max_m();
        let (frames, sparse) = (writer.frames(), writer.too_few_markers());
        // A non-finite fit is a failure, not a result: nothing of it is kept.
        if let Some(bad) = [rms, max].into_iter().flatten().find(|v| !v.is_finite()) {
            drop(writer);
            for p in &written {
                let _ = std::fs::remove_file(p);
            }
            bail!(
                "{source}: the solve did not give a finite result (marker error {bad} m): \
                 a skeleton or marker offset out of range, or markers far from the skeleton; no output written"
            );
        }
        written.extend(writer.finish(markers.as_ref())?);
        let (rms_mm, max_mm) = (rms.map(|r| r * 1e3), max.map(|r| r * 1e3));
        if sparse > 0 {
            warn(
                &mut warnings,
                format!(
                    "{source}: {sparse} of {frames} frames had fewer than {} markers and were not solved (they keep the previous pose; see ik_frames.csv)",
                    config.min_markers
                ),
            );
        }
        if let Some(r) = rms_mm.filter(|&r| r > RMS_WARNING_MM) {
            warn(
                &mut warnings,
                format!(
                    "{source}: marker RMS {r:.1} mm over the take is above {RMS_WARNING_MM} mm: the skeleton does not fit \
                     these markers; calibrate it to the subject (--calibrate-frames N on a static or calm stretch at the \
                     start) and check the marker labels (ik_frames.csv names the worst marker per frame)"
                ),
            );
        }
        let summary = SolveSummary {
            frames,
            dof: self.skeleton.dof_count(),
            marker_rms_mm: rms_mm,
            marker_max_mm: max_mm,
            ignored_markers: std::mem::take(&mut self.ignored),
            warnings,
            written,
            secs: self.secs,
        };
        let solved = self.kept.take().unwrap_or(SkeletonTake {
            dof_count: self.skeleton.dof_count(),
            coordinates: Vec::new(),
            reports: Vec::new(),
        });
        Ok((summary, solved, self.skeleton))
    }
}

/// Writes `solved.bvh`, `solved.glb` (with `markers` as animated points when given),
/// `ik_frames.csv`, `solved_joints.csv`, `solved.mot` and `joint_angles.csv` into `out`;
/// returns their paths in that order.
pub fn write_outputs(
    out: &Path,
    skeleton: &Skeleton,
    solved: &SkeletonTake,
    rate_hz: f64,
    markers: Option<&io::gltf_markers::MarkerPoints>,
) -> Result<Vec<PathBuf>> {
    let mut w = super::solve_output::SolveWriter::new(out, skeleton, rate_hz)?;
    w.push(solved)?;
    w.finish(markers)
}

/// Reads the take and the skeleton of `args` and solves (what `run` prints).
fn solve_file(args: &SolveArgs) -> Result<SolveSummary> {
    let skeleton = super::track::load_skeleton(&args.skeleton)?;
    let marker_map = args
        .marker_map
        .as_deref()
        .map(read_marker_map)
        .transpose()?;
    let take = read_markers(&args.markers, args.units, args.rate_hz)?;
    let options = SolveOptions {
        marker_map,
        keep_prefixes: args.keep_prefixes,
        calibrate_frames: args.calibrate_frames,
        calibration: CalibrationConfig::default(),
        ik: args.ik.config(),
        threads: args.threads,
        glb_markers: args.glb_markers,
    };
    solve_take(
        &take,
        skeleton,
        &options,
        &args.out,
        &args.markers.display().to_string(),
    )
}

/// `capture-solver solve`.
pub fn run(args: &SolveArgs) -> Result<()> {
    let start = Instant::now();
    let mut inputs: Vec<&Path> = vec![&args.markers, &args.skeleton];
    inputs.extend(args.marker_map.as_deref());
    let report_path = super::out_file(&args.out, "report.json", &inputs)?;
    let mut s = solve_file(args)?;
    let mut report = Report::new();
    report.input.frames = Some(s.frames);
    report.ik.marker_rms_mm = s.marker_rms_mm;
    report.ik.marker_max_mm = s.marker_max_mm;
    report.ik.frames_per_second = Some(s.frames as f64 / s.secs.max(1e-9));
    report.warnings.clone_from(&s.warnings);
    report.timing.total_seconds = Some(start.elapsed().as_secs_f64());
    write_text_atomic(&report_path, &report.to_json())?;
    s.written.push(report_path);
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"));
    println!(
        "solved {} frames ({} coordinates) in {:.2} s: marker RMS {} mm, max {} mm{}",
        s.frames,
        s.dof,
        s.secs,
        fmt(s.marker_rms_mm),
        fmt(s.marker_max_mm),
        match s.warnings.len() {
            0 => String::new(),
            n => format!(" ({n} warning{} above)", if n == 1 { "" } else { "s" }),
        }
    );
    let names: Vec<String> = s
        .written
        .iter()
        .map(|p| {
            p.file_name().map_or_else(
                || p.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            )
        })
        .collect();
    println!("wrote {} in {}", names.join(" "), args.out.display());
    Ok(())
}

/// The default skeleton of a synthetic scene's body and marker set.
pub fn scene_skeleton(motion: &Motion, markers: &[synthetic::MarkerDef]) -> Result<BodySkeleton> {
    default::from_motion(motion, markers).context("building the default skeleton")
}

/// A body motion as an [`Animation`] (for exporting the ground truth).
pub fn animation_from_motion(motion: &Motion) -> Animation {
    let joints = motion
        .joints
        .iter()
        .map(|j| AnimJoint {
            name: j.name.clone(),
            parent: j.parent,
            offset_m: j.offset_m,
            end_site_m: j.end_site_m,
        })
        .collect();
    let mut local_translations_m = Vec::with_capacity(motion.local_rotations.len());
    for f in 0..motion.frame_count() {
        for j in &motion.joints {
            local_translations_m.push(match j.parent {
                None => motion
                    .root_translation_m
                    .get(f)
                    .copied()
                    .unwrap_or_default(),
                Some(_) => j.offset_m,
            });
        }
    }
    Animation {
        joints,
        rate_hz: motion.rate_hz,
        local_rotations: motion.local_rotations.clone(),
        local_translations_m,
    }
}

/// The demo's IK stage on the take the demo's tracking, labelling and gap filling made
/// (`take`, named by the scene's labels; its filled samples weigh
/// [`IkConfig::filled_weight`]): IK of the default skeleton, `skeleton.json`,
/// `solved.bvh`, `solved.glb`, `ik_frames.csv` in `out` and `report.ik`; then the gaps
/// left are filled from the solution ([`FillMethod::Skeleton`]) and `report.gap_fill` is
/// measured again over every filled sample. Returns the IK and the skeleton-fill summary
/// lines and the fill's seconds.
pub fn demo_stage(
    out: &Path,
    scene: &Scene,
    take: &TrackTake,
    report: &mut Report,
) -> Result<(String, String, f64)> {
    let body = scene_skeleton(&scene.motion, &scene.markers)?;
    // The demo solves with the skeleton.json it hands on (as `process` reads it), so its
    // figures are the ones a user reproduces from its files.
    let text = body.skeleton.to_json();
    write_text_atomic(&out.join("skeleton.json"), &text)?;
    let skeleton = &Skeleton::from_json(&text).context("reading back skeleton.json")?;
    let ik_config = IkConfig::default();
    let ik_input = fill::ik_take(skeleton, take, 0..take.frames);
    let t = Instant::now();
    let solved = ik::solve_take(skeleton, &ik_input, &ik_config);
    let secs = t.elapsed().as_secs_f64();
    write_outputs(out, skeleton, &solved, scene.config.rate_hz, None)?;
    let truth: Vec<f64> = (0..solved.frame_count())
        .flat_map(|f| default::truth_coordinates(&body, &scene.motion, f))
        .collect();
    let (rmse, _) = ik::joint_angle_errors(skeleton, &solved, &truth);
    let (rms, max) = solved.marker_rms_max_m();
    let fps = solved.frame_count() as f64 / secs.max(1e-9);
    report.ik.joint_angle_rmse_deg = Some(rmse.to_degrees());
    report.ik.marker_rms_mm = rms.map(|r| r * 1e3);
    report.ik.marker_max_mm = max.map(|r| r * 1e3);
    report.ik.frames_per_second = Some(fps);
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{:.2}", v * 1e3));
    let ik_line = format!(
        "{} DOF: angles {:.2}° RMSE, markers {} mm RMS ({} max), {fps:.0} frames/s",
        skeleton.dof_count(),
        rmse.to_degrees(),
        fmt(rms),
        fmt(max)
    );
    let t = Instant::now();
    let solution = fill::SkeletonSolution {
        skeleton: skeleton.clone(),
        solution: solved,
        first_frame: 0,
        ik: ik_config,
    };
    let mut filled = take.clone();
    let fr = fill::fill_gaps_with(
        &mut filled,
        &fill::FillConfig {
            methods: vec![FillMethod::Skeleton],
            ..fill::FillConfig::default()
        },
        Some(&solution),
    )?;
    let fill_secs = t.elapsed().as_secs_f64();
    let (n, rmse_mm) = super::track::filled_rmse_mm(&filled, scene, None);
    report.gap_fill.filled_samples = Some(n);
    report.gap_fill.rmse_mm = rmse_mm;
    // The skeleton fill's gaps are those the first fill left: its own counts replace the
    // left-open ones, and its method joins the per-method figures.
    let skeleton = super::track::gap_fill_against_truth(&fr, &filled, scene);
    let g = &mut report.gap_fill;
    g.gaps_filled = g.gaps_filled.map(|k| k + (fr.gaps - fr.gaps_unfilled));
    g.gaps_left_open = skeleton.gaps_left_open;
    if let (Some(per), Some(more)) = (g.per_method.as_mut(), skeleton.per_method) {
        per.extend(
            more.into_iter()
                .filter(|m| m.method == FillMethod::Skeleton.name()),
        );
    }
    let skeleton_rmse = super::track::filled_rmse_mm(&filled, scene, Some(FillMethod::Skeleton));
    let fill_line = format!(
        "{} gaps left, {} filled from the solution ({} samples, RMS {} mm), {} still open",
        fr.gaps,
        fr.gaps - fr.gaps_unfilled,
        fr.filled_samples(),
        skeleton_rmse
            .1
            .map_or("-".to_owned(), |r| format!("{r:.2}")),
        fr.gaps_unfilled
    );
    Ok((ik_line, fill_line, fill_secs))
}

/// Seconds to solve `frames` frames of the walk (0.5 mm marker noise, warm-started) on
/// `threads` threads, best of `repeats`, and the marker and coordinate counts.
pub fn bench_ik(frames: usize, threads: usize, repeats: usize) -> Result<(f64, usize, usize)> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let motion = synthetic::body::procedural_walk(frames as f64 / 120.0, 120.0);
    let markers = synthetic::markers::plug_in_gait(&motion)?;
    let body = scene_skeleton(&motion, &markers)?;
    let normal = rand_distr::Normal::new(0.0, 0.5e-3)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut positions = Vec::with_capacity(frames * markers.len());
    for f in 0..motion.frame_count() {
        let w = motion.world_from_joints(f);
        for m in &markers {
            let noise = DVec3::new(
                normal.sample(&mut rng),
                normal.sample(&mut rng),
                normal.sample(&mut rng),
            );
            positions.push(
                w.get(m.joint)
                    .map(|w| w.transform_point3(m.joint_from_marker_m) + noise),
            );
        }
    }
    let take = MarkerTake::measured(markers.len(), 120.0, positions);
    let config = IkConfig {
        chunk_frames: frames.div_ceil(threads.max(1)).max(1),
        ..IkConfig::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let solved = pool.install(|| ik::solve_take(&body.skeleton, &take, &config));
        best = best.min(t.elapsed().as_secs_f64());
        std::hint::black_box(solved);
    }
    Ok((best, markers.len(), body.skeleton.dof_count()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::body::procedural_walk;

    /// A fresh folder under the temp dir, named for the test and the process.
    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("solve-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("dir");
        d
    }

    /// A procedural walk's default skeleton and its exact markers as a take.
    fn walk(secs: f64, rate_hz: f64) -> (BodySkeleton, TrackTake) {
        let motion = procedural_walk(secs, rate_hz);
        let markers = synthetic::markers::plug_in_gait(&motion).expect("places");
        let body = scene_skeleton(&motion, &markers).expect("builds");
        let names = markers.iter().map(|m| m.name.clone()).collect();
        let mut t = TrackTake::new(names, motion.frame_count(), rate_hz);
        for f in 0..t.frames {
            let w = motion.world_from_joints(f);
            for (k, m) in markers.iter().enumerate() {
                let p = w[m.joint].transform_point3(m.joint_from_marker_m);
                t.set(k, f, p, Provenance::MEASURED_UNKNOWN);
            }
        }
        (body, t)
    }

    /// `take` with one more marker `name` at `offset_m` from marker 0.
    fn with_extra(take: &TrackTake, name: &str, offset_m: DVec3) -> TrackTake {
        let mut names = take.names.clone();
        names.push(name.to_owned());
        let mut t = TrackTake::new(names, take.frames, take.rate_hz);
        for m in 0..take.markers() {
            for f in 0..take.frames {
                if let Some(p) = take.position(m, f) {
                    t.set(m, f, p, take.provenance(m, f));
                }
            }
        }
        for f in 0..take.frames {
            if let Some(p) = take.position(0, f) {
                t.set(
                    take.markers(),
                    f,
                    p + offset_m,
                    Provenance::MEASURED_UNKNOWN,
                );
            }
        }
        t
    }

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: SolveArgs,
    }

    fn args(flags: &[&str]) -> SolveArgs {
        use clap::Parser;
        Cli::try_parse_from(std::iter::once("solve").chain(flags.iter().copied()))
            .expect("parses")
            .args
    }

    fn path_str(p: &Path) -> &str {
        p.to_str().expect("utf-8 temp path")
    }

    #[test]
    fn ik_args_default_to_the_ik_config_and_read_from_toml() {
        assert_eq!(IkArgs::default().config(), IkConfig::default());
        let parsed = args(&["--markers", "a.c3d", "--skeleton", "s.json", "--out", "o"]);
        assert_eq!(parsed.ik, IkArgs::default());
        assert_eq!(parsed.units, Units::M);
        assert!(!parsed.keep_prefixes);
        let tuned = args(&[
            "--markers",
            "a.c3d",
            "--skeleton",
            "s.json",
            "--out",
            "o",
            "--ik-max-iterations",
            "7",
            "--ik-cold-restart-mm",
            "30",
            "--ik-smoothness",
            "0.5",
            "--ik-filled-weight",
            "0.1",
            "--units",
            "mm",
        ]);
        let c = tuned.ik.config();
        assert_eq!(c.max_iterations, 7);
        assert!((c.cold_restart_rms_m - 0.030).abs() < 1e-15);
        assert_eq!(c.smoothness_weight, 0.5);
        assert_eq!(c.filled_weight, 0.1);
        assert_eq!(tuned.units, Units::Mm);
        let from_toml: IkArgs =
            toml::from_str("cold_restart_mm = 10.0\nmax_iterations = 9\n").expect("parses");
        assert_eq!(from_toml.cold_restart_mm, 10.0);
        assert_eq!(from_toml.max_iterations, 9);
        assert_eq!(from_toml.filled_weight, IkArgs::default().filled_weight);
        let back: IkArgs =
            toml::from_str(&toml::to_string(&tuned.ik).expect("writes")).expect("round-trips");
        assert_eq!(back, tuned.ik);
        assert!(toml::from_str::<IkArgs>("cold_restart_m = 0.01").is_err());
        let bad = SolveOptions {
            ik: IkConfig {
                smoothness_weight: -1.0,
                ..IkConfig::default()
            },
            ..SolveOptions::default()
        };
        let (body, take) = walk(0.1, 60.0);
        let dir = temp_dir("bad-ik");
        let e = solve_take(&take, body.skeleton, &bad, &dir, "t")
            .expect_err("negative smoothness")
            .to_string();
        std::fs::remove_dir_all(&dir).ok();
        assert!(e.contains("--ik-smoothness"), "{e}");
    }

    #[test]
    fn a_take_solved_as_it_streams_is_the_take_solved_at_once() {
        // 4.5 blocks of frames (small chunks so the test is quick), with a marker that
        // appears only later and one the skeleton lacks in the last runs.
        let (body, take) = walk(2.5, 120.0);
        let options = SolveOptions {
            marker_map: None,
            keep_prefixes: false,
            calibrate_frames: Some(30),
            calibration: CalibrationConfig::default(),
            ik: IkConfig {
                chunk_frames: 2,
                ..IkConfig::default()
            },
            threads: Some(2),
            glb_markers: true,
        };
        let dir = temp_dir("stream");
        let (once, streamed) = (dir.join("once"), dir.join("streamed"));
        let a = solve_take(&take, body.skeleton.clone(), &options, &once, "walk").expect("solves");
        let mut stream =
            SolveStream::new(body.skeleton.clone(), &options, &streamed, "walk").expect("starts");
        let mut f = 0;
        for (i, n) in [1usize, 7, 64, 3, 100].iter().cycle().enumerate() {
            if f >= take.frames {
                break;
            }
            let n = (*n).min(take.frames - f);
            let mut run = take.frames_range(f, n);
            if i % 2 == 1 {
                // A run may name markers in another order.
                run.names.reverse();
                let mut r = TrackTake::new(run.names.clone(), run.frames, run.rate_hz);
                r.first_frame = run.first_frame;
                for (m, name) in run.names.iter().enumerate() {
                    let k = take.marker(name).expect("marker");
                    for g in 0..n {
                        if let Some(p) = take.position(k, f + g) {
                            r.set(m, g, p, take.provenance(k, f + g));
                        }
                    }
                }
                run = r;
            }
            stream.push(run).expect("pushes");
            f += n;
        }
        let b = stream.finish().expect("finishes");
        assert!(2 * 32 * 4 < take.frames, "the take spans several blocks");
        assert_eq!(
            (a.frames, a.marker_rms_mm, a.marker_max_mm),
            (b.frames, b.marker_rms_mm, b.marker_max_mm)
        );
        for name in [
            "solved.bvh",
            "solved.glb",
            "ik_frames.csv",
            "solved_joints.csv",
            "solved.mot",
            "joint_angles.csv",
            "skeleton_calibrated.json",
        ] {
            let (x, y) = (
                std::fs::read(once.join(name)).expect("reads"),
                std::fs::read(streamed.join(name)).expect("reads"),
            );
            assert!(
                x == y,
                "{name} differs between the streamed and the whole-take solve"
            );
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn c3d_takes_solve_and_the_mot_holds_the_solution() {
        let (body, mut take) = walk(1.0, 60.0);
        // A few gap-filled samples: they must reach the IK flagged as filled.
        let knee = take.marker("LKNE").expect("LKNE");
        for f in 20..25 {
            let p = take.position(knee, f).expect("present");
            take.set(knee, f, p, Provenance::Filled(FillMethod::Spline));
        }
        let dir = temp_dir("c3d");
        let c3d = dir.join("walk.c3d");
        super::super::track::save_take(&c3d, &take, None).expect("writes c3d");
        let skeleton_path = dir.join("skeleton.json");
        std::fs::write(&skeleton_path, body.skeleton.to_json()).expect("write");
        let out = dir.join("out").join("nested");
        let a = args(&[
            "--markers",
            path_str(&c3d),
            "--skeleton",
            path_str(&skeleton_path),
            "--out",
            path_str(&out),
        ]);
        let s = solve_file(&a).expect("solves");
        assert_eq!(s.frames, 60);
        assert_eq!(s.dof, body.skeleton.dof_count());
        assert!(s.ignored_markers.is_empty(), "{:?}", s.ignored_markers);
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
        let rms = s.marker_rms_mm.expect("solved");
        assert!(rms < 1.0, "{rms} mm");
        let names: Vec<String> = s
            .written
            .iter()
            .map(|p| {
                assert!(p.is_file(), "{}", p.display());
                p.file_name().expect("name").to_string_lossy().into_owned()
            })
            .collect();
        assert_eq!(
            names,
            [
                "solved.bvh",
                "solved.glb",
                "ik_frames.csv",
                "solved_joints.csv",
                "solved.mot",
                "joint_angles.csv"
            ]
        );
        // The same solve by hand, from the take as read back from the C3D.
        let (back, _) = super::super::track::load_take(&c3d).expect("reads");
        let matched =
            match_markers(&back, &body.skeleton, &SolveOptions::default(), "t").expect("matches");
        let input = ik_input(&back, &body.skeleton, &matched.target);
        let s_knee = body.skeleton.marker("LKNE").expect("LKNE");
        let count = body.skeleton.markers.len();
        assert!(input.filled[22 * count + s_knee]);
        assert_eq!(input.filled.iter().filter(|&&f| f).count(), 5);
        let solved = ik::solve_take(&body.skeleton, &input, &IkConfig::default());
        for (file, table) in [
            (
                "solved.mot",
                io::mot::parse_mot(
                    &std::fs::read_to_string(out.join("solved.mot")).expect("reads"),
                    "solved.mot",
                ),
            ),
            (
                "joint_angles.csv",
                io::mot::parse_joint_angles_csv(
                    &std::fs::read_to_string(out.join("joint_angles.csv")).expect("reads"),
                    "joint_angles.csv",
                ),
            ),
        ] {
            let table = table.expect("parses");
            assert!(table.in_degrees, "{file}");
            assert_eq!(table.rows.len(), 60, "{file}");
            assert!((table.time_s[6] - 0.1).abs() < 1e-12, "{file}");
            let q = io::mot::coordinates_from_mot(&body.skeleton, &table, file).expect("maps");
            assert_eq!(q.len(), solved.coordinates.len());
            for (i, (a, b)) in q.iter().zip(&solved.coordinates).enumerate() {
                assert!((a - b).abs() < 1e-9, "{file}: coordinate {i}: {a} vs {b}");
            }
        }
        // A file that is not a C3D is an error naming it (not a UTF-8 complaint).
        let bad = dir.join("not_a_take.c3d");
        std::fs::write(&bad, [0xffu8, 0xfe, 0x00, 0x01]).expect("write");
        let e = run(&args(&[
            "--markers",
            path_str(&bad),
            "--skeleton",
            path_str(&skeleton_path),
            "--out",
            path_str(&out),
        ]))
        .expect_err("garbage");
        let e = format!("{e:#}");
        std::fs::remove_dir_all(&dir).ok();
        assert!(e.contains("not_a_take.c3d"), "{e}");
        assert!(!e.contains("UTF-8"), "{e}");
    }

    #[test]
    fn subject_prefixes_are_stripped_unless_kept_and_collisions_are_errors() {
        let (body, take) = walk(0.3, 60.0);
        let mut prefixed = take.clone();
        for n in &mut prefixed.names {
            *n = format!("Subject:{n}");
        }
        let dir = temp_dir("prefixes");
        let s = solve_take(
            &prefixed,
            body.skeleton.clone(),
            &SolveOptions::default(),
            &dir,
            "walk.c3d",
        )
        .expect("solves");
        assert!(s.ignored_markers.is_empty(), "{:?}", s.ignored_markers);
        assert!(s.marker_rms_mm.is_some_and(|r| r < 1e-3));
        let keep = SolveOptions {
            keep_prefixes: true,
            ..SolveOptions::default()
        };
        let e = solve_take(&prefixed, body.skeleton.clone(), &keep, &dir, "walk.c3d")
            .expect_err("no names match")
            .to_string();
        assert!(
            e.contains("walk.c3d") && e.contains("Subject:LASI") && e.contains(", LASI,"),
            "{e}"
        );
        let mut twice = take.clone();
        twice.names[1] = format!("Other:{}", take.names[0]);
        let e = solve_take(
            &twice,
            body.skeleton,
            &SolveOptions::default(),
            &dir,
            "walk.c3d",
        )
        .expect_err("collision")
        .to_string();
        std::fs::remove_dir_all(&dir).ok();
        let (a, b) = (&take.names[0], &twice.names[1]);
        assert!(
            e.contains("walk.c3d")
                && e.contains(&format!("{a:?}"))
                && e.contains(&format!("{b:?}")),
            "{e}"
        );
    }

    #[test]
    fn a_marker_map_renames_and_bad_toml_names_the_line() {
        let (body, take) = walk(0.3, 60.0);
        let mut renamed = take.clone();
        for n in &mut renamed.names {
            if n == "LASI" || n == "RASI" {
                n.push('S');
            }
        }
        let dir = temp_dir("map");
        let s = solve_take(
            &renamed,
            body.skeleton.clone(),
            &SolveOptions::default(),
            &dir,
            "t.trc",
        )
        .expect("solves without the two");
        assert_eq!(s.ignored_markers, ["LASIS", "RASIS"]);
        let map_path = dir.join("map.toml");
        std::fs::write(
            &map_path,
            "# Vicon to ours\n\"LASIS\" = \"LASI\"\nRASIS = \"RASI\"\n",
        )
        .expect("write");
        let map = read_marker_map(&map_path).expect("reads");
        let options = SolveOptions {
            marker_map: Some(map),
            ..SolveOptions::default()
        };
        let s =
            solve_take(&renamed, body.skeleton.clone(), &options, &dir, "t.trc").expect("solves");
        assert!(s.ignored_markers.is_empty(), "{:?}", s.ignored_markers);
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
        // Map keys also match names without their subject prefix.
        let mut prefixed = renamed.clone();
        for n in &mut prefixed.names {
            *n = format!("S01:{n}");
        }
        let s = solve_take(&prefixed, body.skeleton, &options, &dir, "t.trc").expect("solves");
        assert!(s.ignored_markers.is_empty(), "{:?}", s.ignored_markers);
        std::fs::write(&map_path, "\"LASIS\" = \"LASI\"\nRASIS = \n").expect("write");
        let e = read_marker_map(&map_path)
            .expect_err("bad toml")
            .to_string();
        assert!(e.contains("map.toml") && e.contains("line 2"), "{e}");
        std::fs::write(&map_path, "\"LASIS\" = \"LASI\"\n\n\nRASIS = 3\n").expect("write");
        let e = read_marker_map(&map_path)
            .expect_err("not a string")
            .to_string();
        std::fs::remove_dir_all(&dir).ok();
        assert!(e.contains("map.toml") && e.contains("line 4"), "{e}");
    }

    #[test]
    fn markers_the_skeleton_lacks_are_ignored_with_one_warning() {
        let (body, take) = walk(0.3, 60.0);
        let extra = with_extra(&take, "HAT", DVec3::new(0.0, 0.0, 0.3));
        let extra = with_extra(&extra, "*12", DVec3::new(0.5, 0.0, 0.0));
        let dir = temp_dir("extra");
        let s = solve_take(
            &extra,
            body.skeleton.clone(),
            &SolveOptions::default(),
            &dir,
            "take.c3d",
        )
        .expect("solves");
        assert_eq!(s.ignored_markers, ["HAT", "*12"]);
        assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
        let w = &s.warnings[0];
        assert!(
            w.contains("take.c3d") && w.contains("HAT") && w.contains("*12"),
            "{w}"
        );
        assert!(s.marker_rms_mm.is_some_and(|r| r < 1e-3));
        // Too few of the skeleton's markers left: an error naming both sides.
        let mut few = TrackTake::new(vec!["HAT".into(), "LASI".into()], 3, 60.0);
        for f in 0..3 {
            few.set(0, f, DVec3::Z, Provenance::MEASURED_UNKNOWN);
            few.set(1, f, DVec3::X, Provenance::MEASURED_UNKNOWN);
        }
        let e = solve_take(
            &few,
            body.skeleton,
            &SolveOptions::default(),
            &dir,
            "few.c3d",
        )
        .expect_err("too few")
        .to_string();
        std::fs::remove_dir_all(&dir).ok();
        assert!(
            e.contains("few.c3d") && e.contains("HAT, LASI") && e.contains("RASI"),
            "{e}"
        );
    }

    fn write_points_csv(path: &Path, take: &TrackTake, scale: f64) {
        let mut s = String::from("frame,label,x_m,y_m,z_m\n");
        for f in 0..take.frames {
            for (m, name) in take.names.iter().enumerate() {
                if let Some(p) = take.position(m, f) {
                    let p = p * scale;
                    let _ = writeln!(s, "{f},{name},{},{},{}", p.x, p.y, p.z);
                }
            }
            // An unlabelled row, as reconstruct writes them.
            let _ = writeln!(s, "{f},,0,0,0");
        }
        std::fs::write(path, s).expect("write");
    }

    #[test]
    fn points_csv_in_millimetres_is_refused_with_a_hint_and_accepted_with_units_mm() {
        let (body, take) = walk(0.5, 60.0);
        let dir = temp_dir("units");
        let skeleton_path = dir.join("skeleton.json");
        std::fs::write(&skeleton_path, body.skeleton.to_json()).expect("write");
        let points = dir.join("points.csv");
        let out = dir.join("out");
        let flags = |units: &str| {
            args(&[
                "--markers",
                path_str(&points),
                "--skeleton",
                path_str(&skeleton_path),
                "--out",
                path_str(&out),
                "--rate-hz",
                "60",
                "--units",
                units,
            ])
        };
        write_points_csv(&points, &take, 1000.0);
        let e = format!("{:#}", run(&flags("m")).expect_err("millimetres"));
        assert!(
            e.contains("points.csv") && e.contains("millimetres") && e.contains("--units mm"),
            "{e}"
        );
        let ratio: f64 = e
            .split('×')
            .next()
            .and_then(|head| head.rsplit(' ').next())
            .and_then(|r| r.parse().ok())
            .expect("the error gives the ratio");
        assert!((900.0..1100.0).contains(&ratio), "{e}");
        assert!(!out.join("solved.bvh").exists(), "nothing is written");
        run(&flags("mm")).expect("accepted in mm");
        let s = solve_file(&flags("mm")).expect("solves");
        assert_eq!(s.frames, 30);
        assert!(s.marker_rms_mm.is_some_and(|r| r < 1e-3), "{s:?}");
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
        write_points_csv(&points, &take, 100.0);
        let e = format!("{:#}", run(&flags("m")).expect_err("centimetres"));
        assert!(e.contains("centimetres") && e.contains("--units cm"), "{e}");
        assert!(solve_file(&flags("cm")).is_ok());
        write_points_csv(&points, &take, 1e-3);
        let e = format!("{:#}", run(&flags("m")).expect_err("kilometres"));
        assert!(e.contains("kilometres") && e.contains("millimetres"), "{e}");
        // points.csv reader errors name the line and the field.
        std::fs::write(&points, "frame,label,x_m,y_m,z_m\n0,LASI,1,nan,3\n").expect("write");
        let e = read_points_csv(&points, 120.0)
            .expect_err("nan")
            .to_string();
        assert!(e.contains("line 2") && e.contains("y_m"), "{e}");
        std::fs::write(&points, "frame,label,x_m,y_m\n").expect("write");
        let e = read_points_csv(&points, 120.0)
            .expect_err("no z")
            .to_string();
        std::fs::remove_dir_all(&dir).ok();
        assert!(e.contains("z_m"), "{e}");
    }

    /// The skeleton with every length (joint offsets, markers, end sites) times `k`.
    fn scaled(skeleton: &Skeleton, k: f64) -> Skeleton {
        let mut file = skeleton.to_file();
        for s in &mut file.segments {
            s.joint.offset_m *= k;
            s.end_site_m = s.end_site_m.map(|e| e * k);
        }
        for m in &mut file.markers {
            m.segment_from_marker_m *= k;
        }
        Skeleton::new(&file).expect("valid")
    }

    #[test]
    fn a_skeleton_that_does_not_fit_warns_about_the_rms() {
        let (body, take) = walk(0.5, 60.0);
        let big = scaled(&body.skeleton, 1.3);
        let dir = temp_dir("rms");
        let s = solve_take(
            &take,
            big.clone(),
            &SolveOptions::default(),
            &dir,
            "walk.c3d",
        )
        .expect("solves");
        let rms = s.marker_rms_mm.expect("solved");
        assert!(rms > RMS_WARNING_MM, "{rms} mm");
        assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
        let w = &s.warnings[0];
        assert!(
            w.contains("walk.c3d") && w.contains("--calibrate-frames") && w.contains("labels"),
            "{w}"
        );
        // The same skeleton calibrated to the subject fits.
        let calibrated = SolveOptions {
            calibrate_frames: Some(10),
            ..SolveOptions::default()
        };
        let s = solve_take(&take, big, &calibrated, &dir, "walk.c3d").expect("solves");
        let has_calibrated = s
            .written
            .iter()
            .any(|p| p.ends_with("skeleton_calibrated.json"));
        std::fs::remove_dir_all(&dir).ok();
        assert!(has_calibrated, "{:?}", s.written);
        let rms = s.marker_rms_mm.expect("solved");
        assert!(rms < RMS_WARNING_MM, "{rms} mm");
        assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    }

    #[test]
    fn scale_hints_name_the_likely_unit() {
        assert!(scale_hint(1000.0).contains("--units mm"));
        assert!(scale_hint(25.4 * 40.0).contains("millimetres"));
        assert!(scale_hint(100.0).contains("--units cm"));
        assert!(scale_hint(1e-3).contains("kilometres"));
        assert!(scale_hint(1e-2).contains("centimetres"));
        assert!(scale_hint(10.0).contains("larger"));
    }

    #[test]
    fn demo_solves_the_tracked_take_and_fills_what_is_left_from_the_solution() {
        let cfg = synthetic::SceneConfig {
            duration_secs: 2.0,
            ..synthetic::SceneConfig::default()
        };
        let scene = synthetic::generate(&cfg, None).expect("generates");
        let config = crate::reconstruct::pipeline::ReconstructConfig::default()
            .with_sigma(cfg.noise.centroid_sigma_px);
        let mut points = Vec::new();
        let mut frames = scene.frames.iter();
        crate::reconstruct::pipeline::reconstruct_stream(
            &scene.rig,
            &scene.info,
            || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
            &config,
            |_, p| {
                points.push(p);
                Ok(())
            },
        )
        .expect("reconstructs");
        let mut report = Report::new();
        let (mut take, _, _, _) =
            super::super::track::demo_stage(&scene, &points, &mut report).expect("labels");
        // A 0.8 s occlusion of a knee: too long for pattern and spline, one rigid partner.
        let knee = take.marker("LKNE").expect("LKNE");
        let before = take.counts().filled();
        for f in 60..156 {
            take.clear(knee, f);
        }
        let dir = std::env::temp_dir().join(format!("skel-demo-stage-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let (ik_line, fill_line, _) = demo_stage(&dir, &scene, &take, &mut report).expect("solves");
        std::fs::remove_dir_all(&dir).ok();
        assert!(ik_line.contains("DOF"), "{ik_line}");
        assert!(report.ik.joint_angle_rmse_deg.is_some_and(|d| d < 1.0));
        assert_eq!(
            report.gap_fill.filled_samples,
            Some(before + 96),
            "{fill_line}"
        );
        let rmse = report.gap_fill.rmse_mm.expect("filled");
        println!("{fill_line}; gap_fill.rmse_mm {rmse}");
        assert!(rmse < 3.0, "{rmse} mm");
    }

    #[test]
    fn ground_truth_bvh_round_trips_through_the_reader() {
        let motion = procedural_walk(1.0, 60.0);
        let anim = animation_from_motion(&motion);
        let text = io::bvh::write_bvh(&io::bvh_export::bvh_from_animation(&anim));
        let bvh = io::bvh::parse_bvh(&text).expect("parses");
        let back =
            crate::io::bvh::motion_from_bvh(&bvh, 1.0, 0, usize::MAX, false).expect("converts");
        assert_eq!(back.frame_count(), motion.frame_count());
        assert!((back.rate_hz - motion.rate_hz).abs() < 1e-9);
        for f in 0..motion.frame_count() {
            let (a, b) = (motion.world_from_joints(f), back.world_from_joints(f));
            for (x, y) in a.iter().zip(&b) {
                assert!((x.translation - y.translation).length() < 1e-9);
                assert!(x.matrix3.abs_diff_eq(y.matrix3, 1e-9));
            }
        }
    }

    fn visit(n: &gltf::Node, parent: glam::Mat4, local: &[glam::Mat4], world: &mut [glam::Mat4]) {
        world[n.index()] = parent * local[n.index()];
        for c in n.children() {
            visit(&c, world[n.index()], local, world);
        }
    }

    #[test]
    fn solved_glb_reads_back_with_the_joint_positions() {
        let motion = procedural_walk(0.5, 60.0);
        let markers = synthetic::markers::plug_in_gait(&motion).expect("places");
        let body = scene_skeleton(&motion, &markers).expect("builds");
        let truth: Vec<f64> = (0..motion.frame_count())
            .flat_map(|f| default::truth_coordinates(&body, &motion, f))
            .collect();
        let take = SkeletonTake {
            dof_count: body.skeleton.dof_count(),
            coordinates: truth,
            reports: vec![
                ik::FrameReport {
                    frame: 0,
                    markers_used: 0,
                    rms_m: None,
                    max_m: None,
                    worst_marker: None,
                    iterations: 0,
                    termination: ik::Termination::TooFewMarkers,
                    final_cost: 0.0,
                    cold_start: true
                };
                motion.frame_count()
            ],
        };
        let anim = Animation::from_solution(&body.skeleton, &take, 60.0);
        let glb = io::gltf::glb_from_animation(&anim, "t").expect("writes");
        let doc = gltf::Gltf::from_slice(&glb).expect("valid glb");
        let bin = doc.blob.as_ref().expect("bin");
        assert_eq!(doc.animations().count(), 1);
        let segments = body.skeleton.segments.len();
        let names: Vec<String> = doc
            .nodes()
            .take(segments)
            .map(|n| n.name().unwrap_or("").to_owned())
            .collect();
        assert_eq!(names[0], "Hips");
        // One skin over every joint node (end sites included), bound to the preview mesh.
        let skin = doc.skins().next().expect("a skin");
        let ends = body
            .skeleton
            .segments
            .iter()
            .filter(|s| s.end_site_m.is_some())
            .count();
        assert_eq!(skin.joints().count(), segments + ends);
        let ibms = skin
            .reader(|_| Some(&bin[..]))
            .read_inverse_bind_matrices()
            .expect("ibm");
        assert_eq!(ibms.count(), segments + ends);
        let preview = doc
            .nodes()
            .find(|n| n.skin().is_some())
            .expect("skinned node");
        assert!(preview.mesh().is_some());
        // Sample the animation at the last frame and compare world joint positions (Y up).
        let last = motion.frame_count() - 1;
        let mut local = vec![glam::Mat4::IDENTITY; doc.nodes().count()];
        for n in doc.nodes() {
            let (t, r, _) = n.transform().decomposed();
            local[n.index()] = glam::Mat4::from_rotation_translation(
                glam::Quat::from_array(r),
                glam::Vec3::from_array(t),
            );
        }
        let anim_doc = doc.animations().next().expect("animation");
        for ch in anim_doc.channels() {
            let reader = ch.reader(|_| Some(&bin[..]));
            let node = ch.target().node().index();
            let (_, mut r, mut t) = local[node].to_scale_rotation_translation();
            match reader.read_outputs().expect("outputs") {
                gltf::animation::util::ReadOutputs::Rotations(rs) => {
                    r = glam::Quat::from_array(rs.into_f32().nth(last).expect("frame"));
                }
                gltf::animation::util::ReadOutputs::Translations(ts) => {
                    t = glam::Vec3::from_array(ts.clone().nth(last).expect("frame"));
                }
                _ => {}
            }
            local[node] = glam::Mat4::from_rotation_translation(r, t);
        }
        let mut world = vec![glam::Mat4::IDENTITY; local.len()];
        for n in doc.default_scene().expect("scene").nodes() {
            visit(&n, glam::Mat4::IDENTITY, &local, &mut world);
        }
        let truth_world = motion.world_from_joints(last);
        for (s, &j) in body.body_joint.iter().enumerate() {
            let ours = io::axes::vec_yup_from_zup(truth_world[j].translation);
            let theirs = world[s].w_axis.truncate().as_dvec3();
            assert!(
                (ours - theirs).length() < 1e-5,
                "{}: {ours} vs {theirs}",
                names[s]
            );
        }
    }
}
