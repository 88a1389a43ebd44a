//! `capture-solver rigid`: rigid-body (prop) definitions, and the prop stage of `process`
//! (`[rigid]` of its config): poses CSV, the prop's markers in the cleaned take, and
//! report.json's `rigid_bodies`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::io::{self, report::RigidBodyEntry, write_text_atomic};
use crate::reconstruct::labelled::PointFrame;
use crate::rigid::{PropStage, PropTrack, RigidBodyDef, RigidConfig};
use crate::track::take::MarkerTake;

/// `rigid` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum RigidCommand {
    /// Makes a rigid-body definition (prop.json) from a static stretch of a labelled take.
    #[command(
        after_help = "Example:\n  capture-solver rigid define labelled/labelled.c3d --markers A,B,C,D --frames 0:120 --out prop.json"
    )]
    Define(DefineArgs),
}

/// `rigid define` arguments.
#[derive(Debug, clap::Args)]
pub struct DefineArgs {
    /// Labelled take (.c3d, .trc or points.csv) holding the prop's markers.
    pub take: PathBuf,
    /// The prop's markers, comma-separated, as the take names them (a `Subject:` prefix is
    /// matched too).
    #[arg(long, value_delimiter = ',', required = true)]
    pub markers: Vec<String>,
    /// Frames of the static stretch, `first:end` (end excluded), counted from the take's
    /// first frame.
    #[arg(long, default_value = "0:120")]
    pub frames: String,
    /// The prop's name (default: the output file's stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Distance tolerance of the symmetry check and of identification, millimetres.
    #[arg(long, default_value_t = 4.0)]
    pub tolerance_mm: f64,
    /// Output file (prop.json).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs a `rigid` subcommand.
pub fn run(cmd: &RigidCommand) -> Result<()> {
    match cmd {
        RigidCommand::Define(args) => define(args),
    }
}

fn parse_range(text: &str) -> Result<(usize, usize)> {
    let Some((a, b)) = text.split_once(':') else {
        bail!("--frames {text:?}: expected first:end, e.g. 0:120");
    };
    let a: usize = a
        .trim()
        .parse()
        .with_context(|| format!("--frames {text:?}: first frame"))?;
    let b: usize = b
        .trim()
        .parse()
        .with_context(|| format!("--frames {text:?}: end frame"))?;
    if b <= a {
        bail!("--frames {text:?}: the end must be after the first frame");
    }
    Ok((a, b))
}

fn define(args: &DefineArgs) -> Result<()> {
    if args.out == args.take {
        bail!("--out {} would overwrite the take", args.out.display());
    }
    if !(args.tolerance_mm.is_finite() && args.tolerance_mm > 0.0) {
        bail!("--tolerance-mm must be positive, got {}", args.tolerance_mm);
    }
    let (first, end) = parse_range(&args.frames)?;
    let (take, _) = super::track::load_take(&args.take)?;
    let columns: Vec<usize> = args
        .markers
        .iter()
        .map(|m| {
            (0..take.markers())
                .find(|&k| {
                    let n = &take.names[k];
                    n == m || n.rsplit_once(':').is_some_and(|(_, tail)| tail == m)
                })
                .with_context(|| {
                    format!(
                        "{}: no marker {m} (the take has {})",
                        args.take.display(),
                        take.names.join(", ")
                    )
                })
        })
        .collect::<Result<_>>()?;
    if first >= take.frames {
        bail!(
            "{}: --frames {}: the take has {} frames",
            args.take.display(),
            args.frames,
            take.frames
        );
    }
    let end = end.min(take.frames);
    let stretch: Vec<Vec<Option<glam::DVec3>>> = (first..end)
        .map(|f| columns.iter().map(|&m| take.position(m, f)).collect())
        .collect();
    let name = args.name.clone().unwrap_or_else(|| {
        args.out
            .file_stem()
            .map_or_else(|| "prop".into(), |s| s.to_string_lossy().into_owned())
    });
    let def = RigidBodyDef::from_static(
        &name,
        args.markers.clone(),
        &stretch,
        args.tolerance_mm * 1e-3,
    )
    .with_context(|| format!("{} frames {first}..{end}", args.take.display()))?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    write_text_atomic(&args.out, &def.to_json())?;
    let used = stretch
        .iter()
        .filter(|f| f.iter().all(Option::is_some))
        .count();
    println!(
        "defined {name} from {used} of frames {first}..{end} ({} markers); wrote {}",
        def.markers.len(),
        args.out.display()
    );
    Ok(())
}

/// `[rigid]` of `process`'s config.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigidSection {
    /// Rigid-body definitions (prop.json), relative to the config file.
    pub definitions: Vec<String>,
    /// True poses (truth_prop.csv) of each definition, in the same order, for the accuracy
    /// figures of report.json; empty when there is no truth.
    pub truth: Vec<String>,
    /// Tracker settings (`[rigid.tracker]`).
    pub tracker: RigidConfig,
}

/// The props of a `process` run, resolved against the config's folder.
pub struct Props {
    stage: PropStage,
    truth: Vec<Option<PathBuf>>,
}

impl Props {
    /// Loads the definitions and checks the settings; `None` when none is named.
    pub fn load(section: &RigidSection, base: &Path) -> Result<Option<Self>> {
        if section.definitions.is_empty() {
            if !section.truth.is_empty() {
                bail!("[rigid] truth is given without definitions");
            }
            return Ok(None);
        }
        if !section.truth.is_empty() && section.truth.len() != section.definitions.len() {
            bail!(
                "[rigid] truth names {} files for {} definitions",
                section.truth.len(),
                section.definitions.len()
            );
        }
        section
            .tracker
            .validate()
            .map_err(|e| anyhow::anyhow!("[rigid]: {e}"))?;
        let defs = section
            .definitions
            .iter()
            .map(|d| {
                let path = base.join(d);
                RigidBodyDef::from_json(
                    &io::read_text(&path)?,
                    section.tracker.distance_tolerance_m,
                )
                .with_context(|| format!("[rigid] definitions: {}", path.display()))
            })
            .collect::<Result<Vec<_>>>()?;
        let stage = PropStage::new(defs, &section.tracker).context("[rigid]")?;
        let truth = (0..section.definitions.len())
            .map(|i| section.truth.get(i).map(|t| base.join(t)))
            .collect();
        Ok(Some(Self { stage, truth }))
    }

    /// The stage, for the reconstruction's per-frame hook.
    pub fn stage_mut(&mut self) -> &mut PropStage {
        &mut self.stage
    }

    /// Writes each prop's `<name>_poses.csv` into `out`, adds its markers to `take` as
    /// measured samples named `prop:marker`, and returns report.json's entries and the
    /// files written.
    pub fn finish(
        self,
        take: &mut MarkerTake,
        out: &Path,
    ) -> Result<(Vec<RigidBodyEntry>, Vec<PathBuf>, Vec<PropTrack>)> {
        let tracks = self.stage.finish();
        let mut entries = Vec::new();
        let mut written = Vec::new();
        for (track, truth) in tracks.iter().zip(&self.truth) {
            let file = format!("{}_poses.csv", track.def.name);
            let path = out.join(&file);
            write_text_atomic(
                &path,
                &io::rigid::poses_csv(&track.def, &track.poses, track.first_frame, take.rate_hz),
            )?;
            written.push(path);
            append_markers(take, track);
            let accuracy = match truth {
                Some(p) => {
                    let text = io::read_text(p)?;
                    let poses = io::rigid::read_truth_csv(&text, &p.display().to_string())?;
                    track.accuracy(&poses)
                }
                None => None,
            };
            entries.push(RigidBodyEntry {
                name: track.def.name.clone(),
                frames_tracked: track.frames_tracked(),
                frames_searched: track.report.searched,
                outliers_dropped: track.report.outliers,
                position_rmse_mm: accuracy.map(|a| a.position_rmse_m * 1e3),
                position_crlb_mm: accuracy.map(|a| a.position_crlb_m * 1e3),
                rotation_rmse_deg: accuracy.map(|a| a.rotation_rmse_rad.to_degrees()),
                rotation_crlb_deg: accuracy.map(|a| a.rotation_crlb_rad.to_degrees()),
                poses_file: file,
            });
        }
        Ok((entries, written, tracks))
    }
}

/// For a synthetic scene with a prop: writes its definition `prop.json` (the generator's
/// frame, so poses compare with `truth_prop.csv` as they are) and a `process.toml` that
/// names the take, the rig, the definition and the truth. Returns the files written.
/// With a face, also writes the face model, its head GLB, its markers and true weights
/// (see [`super::face::write_synthetic_face`]) and names them in `[face]`.
pub fn write_synthetic_prop(
    out: &Path,
    scene: &crate::synthetic::SceneSource,
) -> Result<Vec<PathBuf>> {
    let face = super::face::write_synthetic_face(out, scene)?;
    if scene.prop.is_none() && face.is_none() {
        return Ok(Vec::new());
    }
    let mut written = Vec::new();
    let mut config = super::process::ProcessConfig::default();
    config.input.centroids = Some("centroids.cst".into());
    config.input.rig = Some("rig.json".into());
    config.reconstruct.mode = "unlabelled".into();
    if let Some(prop) = &scene.prop {
        let tracker = RigidConfig::default();
        let def = RigidBodyDef::new(
            &prop.config.name,
            prop.config.markers.iter().map(|m| m.name.clone()).collect(),
            &prop.marker_in_prop_m(),
            tracker.distance_tolerance_m,
        )
        .context("the scene's prop")?;
        let def_path = out.join("prop.json");
        write_text_atomic(&def_path, &def.to_json())?;
        written.push(def_path);
        config.rigid.definitions = vec!["prop.json".into()];
        config.rigid.truth = vec!["truth_prop.csv".into()];
    }
    if let Some((section, files)) = face {
        config.face = section;
        written.extend(files);
    }
    let text = toml::to_string(&config).context("serialising process.toml")?;
    let config_path = out.join("process.toml");
    write_text_atomic(
        &config_path,
        &format!(
            "# `capture-solver process --config {} --out RUN` solves this synthetic take.\n{text}",
            config_path.display()
        ),
    )?;
    written.push(config_path);
    Ok(written)
}

/// Adds each prop as an animated node to this run's `solved.glb` when `solved` (the
/// skeleton was solved into `out`), else writes them alone to `props.glb`; returns the path.
pub fn write_glb(out: &Path, tracks: &[PropTrack], rate_hz: f64, solved: bool) -> Result<String> {
    let (path, base) = if solved {
        let p = out.join("solved.glb");
        let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
        (p, Some(bytes))
    } else {
        (out.join("props.glb"), None)
    };
    let glb = io::gltf_props::add_props(base.as_deref(), tracks, rate_hz)
        .with_context(|| format!("{}", path.display()))?;
    io::write_atomic(&path, |w| std::io::Write::write_all(w, &glb))?;
    Ok(path.display().to_string())
}

/// Adds a prop's taken points to `take` as measured samples of `prop:marker` columns.
fn append_markers(take: &mut MarkerTake, track: &PropTrack) {
    let names = track.take_names();
    let part = crate::track::cloud::take_from_point_frames(&track.points, names, take.rate_hz);
    for m in 0..track.def.markers.len() {
        let column = take.push_marker(part.names[m].clone());
        for f in 0..part.frames {
            let frame = part.first_frame as usize + f;
            let Some(at) = frame.checked_sub(take.first_frame as usize) else {
                continue;
            };
            if at >= take.frames {
                continue;
            }
            if let Some(p) = part.position(m, f) {
                take.set(column, at, p, part.provenance(m, f));
            }
        }
    }
}

/// Best time of solving the default prop (5 markers) in every frame of a seeded synthetic
/// walk (12 cameras, σ 0.25 px, unlabelled reconstruction made before the clock starts),
/// seconds, with the frames and the points per frame offered. `search`: every frame from a
/// pattern search (a new tracker per frame) instead of tracking on.
pub fn bench_rigid(frames: usize, repeats: usize, search: bool) -> Result<(f64, usize, usize)> {
    use crate::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
    let mut cfg = crate::synthetic::SceneConfig {
        duration_secs: frames as f64 / 120.0,
        prop: Some(crate::synthetic::prop::PropConfig::default()),
        ..crate::synthetic::SceneConfig::default()
    };
    cfg.noise.centroid_sigma_px = 0.25;
    let scene = crate::synthetic::generate(&cfg, None).context("generating the prop scene")?;
    let config = ReconstructConfig {
        mode: Mode::Unlabelled,
        ..ReconstructConfig::default()
    }
    .with_sigma(0.25);
    let mut points = Vec::new();
    let mut input = scene.frames.iter();
    reconstruct_stream(
        &scene.rig,
        &scene.info,
        || Ok::<_, std::convert::Infallible>(input.next().cloned()),
        &config,
        |_, p| {
            points.push(p);
            Ok(())
        },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let prop = scene.prop.as_ref().context("the scene's prop")?;
    let def = RigidBodyDef::new(
        &prop.config.name,
        prop.config.markers.iter().map(|m| m.name.clone()).collect(),
        &prop.marker_in_prop_m(),
        RigidConfig::default().distance_tolerance_m,
    )?;
    let mut best = f64::INFINITY;
    let mut found = 0usize;
    for _ in 0..repeats.max(1) {
        let mut tracker = crate::rigid::RigidTracker::new(def.clone(), RigidConfig::default())?;
        let t = std::time::Instant::now();
        found = 0;
        for p in &points {
            if search {
                tracker = crate::rigid::RigidTracker::new(def.clone(), RigidConfig::default())?;
            }
            found += usize::from(
                tracker
                    .push(p.frame, &p.positions_m, &p.covariance_m2, &[])
                    .is_some(),
            );
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    if found * 100 < points.len() * 99 {
        bail!(
            "the benchmark prop was found in {found} of {} frames",
            points.len()
        );
    }
    let offered: usize = points.iter().map(PointFrame::len).sum();
    Ok((best, points.len(), offered))
}

/// The props' poses as a C3D `ROTATION` section over the `frames` frames of a take from
/// `first_frame`: per frame and prop the `world_from_pivot` matrix (the pose the CSV
/// gives), translation in file units (`metres_per_unit`), Z up, reliability the pose's
/// marker residual in file units; untracked frames are left invalid.
pub fn rotation_data(
    tracks: &[PropTrack],
    first_frame: u32,
    frames: usize,
    metres_per_unit: f64,
) -> io::c3d::RotationData {
    let labels = tracks.iter().map(|t| t.def.name.clone()).collect();
    let mut rot = io::c3d::RotationData::new(labels, frames);
    for (body, t) in tracks.iter().enumerate() {
        for (i, pose) in t.poses.iter().enumerate() {
            let Some(p) = pose else { continue };
            let frame = i64::from(t.first_frame) + i as i64 - i64::from(first_frame);
            let Ok(frame) = usize::try_from(frame) else {
                continue;
            };
            if frame >= frames {
                continue;
            }
            let (q, x) = p.world_from_pivot(&t.def);
            let m = glam::DMat3::from_quat(q);
            let rows = [0, 1, 2].map(|r| [0, 1, 2].map(|c| m.col(c)[r]));
            let x = x / metres_per_unit;
            rot.set(
                frame,
                body,
                rows,
                [x.x, x.y, x.z],
                p.residual_rms_m / metres_per_unit,
            );
        }
    }
    rot
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges_are_checked() {
        assert_eq!(parse_range("0:120").expect("ok"), (0, 120));
        assert!(parse_range("120:0").is_err());
        assert!(parse_range("12").is_err());
        assert!(parse_range("a:3").is_err());
    }
}
