//! The face stage of `process` (`[face]` of its config): facial markers solved to
//! blend-shape weights, written as `face_weights.csv`, `face_residuals.csv` and the head GLB
//! with a morph-target `weights` animation (`head.glb`), with report.json's `face`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::face::{FaceConfig, FaceFrame, FaceModel, FaceSolver};
use crate::io::face::{FaceMarkerSpec, FaceSpec, FACE_SCHEMA};
use crate::io::report::FaceEntry;
use crate::io::{self, write_text_atomic};
use crate::track::take::MarkerTake;

/// `[face]` of `process`'s config.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaceSection {
    /// The face model (face.json), relative to the config file; the face is solved when given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// A labelled take holding the face's markers (.c3d, .trc, points.csv), relative to the
    /// config; this run's cleaned take when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub markers: Option<String>,
    /// True weights (truth_face.csv) for report.json's `weights_rmse`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<String>,
    /// Solver settings (`[face.solver]`).
    pub solver: FaceConfig,
}

/// A loaded face model with its head GLB (when it has one).
pub struct LoadedFace {
    /// The model.
    pub model: FaceModel,
    /// The head GLB's bytes and the nodes that instance its mesh.
    pub head: Option<(Vec<u8>, Vec<usize>)>,
}

/// Reads face.json and, when it names one, its head GLB (relative to face.json).
pub fn load_face(path: &Path) -> Result<LoadedFace> {
    let what = path.display().to_string();
    let spec = FaceSpec::from_json(&io::read_text(path)?, &what)?;
    let (mesh, head) = match &spec.head_glb {
        Some(glb) => {
            let glb_path = path.parent().unwrap_or(Path::new("")).join(glb);
            let bytes = std::fs::read(&glb_path)
                .with_context(|| format!("{what}: head_glb: reading {}", glb_path.display()))?;
            let mesh = io::gltf_face::read_morph_mesh(
                &bytes,
                &glb_path.display().to_string(),
                spec.mesh.as_deref(),
                spec.primitive,
            )?;
            let nodes = mesh.nodes.clone();
            if nodes.is_empty() {
                bail!(
                    "{}: no node instances mesh {:?}, so its weights cannot be animated",
                    glb_path.display(),
                    mesh.name
                );
            }
            (Some(mesh), Some((bytes, nodes)))
        }
        None => (None, None),
    };
    let model = spec.model(mesh.as_ref(), &what)?;
    Ok(LoadedFace { model, head })
}

/// The columns of `take` holding the model's markers: a marker matches a column of its
/// name or one ending in `:name`.
fn marker_columns(model: &FaceModel, take: &MarkerTake, what: &str) -> Result<Vec<Option<usize>>> {
    let columns: Vec<Option<usize>> = model
        .markers
        .iter()
        .map(|m| {
            (0..take.markers()).find(|&k| {
                let n = &take.names[k];
                n == m || n.rsplit_once(':').is_some_and(|(_, tail)| tail == m)
            })
        })
        .collect();
    let found = columns.iter().filter(|c| c.is_some()).count();
    if found == 0 {
        bail!(
            "{what}: none of the face model's markers ({}...) is in the take (it has {})",
            model
                .markers
                .iter()
                .take(3)
                .cloned()
                .collect::<Vec<_>>()
                .join(", "),
            take.names
                .iter()
                .take(6)
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(columns)
}

/// Solves every frame of `take` (in order: the smoothness term carries the previous frame).
pub fn solve_take(
    model: &FaceModel,
    config: &FaceConfig,
    take: &MarkerTake,
    what: &str,
) -> Result<(Vec<FaceFrame>, crate::face::FaceReport)> {
    let columns = marker_columns(model, take, what)?;
    let mut solver = FaceSolver::new(model.clone(), config.clone())?;
    let mut markers = vec![None; columns.len()];
    let frames = (0..take.frames)
        .map(|f| {
            for (slot, c) in markers.iter_mut().zip(&columns) {
                *slot = c.and_then(|c| take.position(c, f));
            }
            solver.push(&markers)
        })
        .collect();
    Ok((frames, solver.report()))
}

/// The face of a `process` run, loaded and checked before any work starts.
pub struct PreparedFace {
    loaded: LoadedFace,
    model_path: PathBuf,
}

/// Reads and checks `[face]`'s model and settings; `None` when no model is named.
pub fn prepare_face(section: &FaceSection, base: &Path) -> Result<Option<PreparedFace>> {
    let Some(model_path) = &section.model else {
        if section.markers.is_some() || section.truth.is_some() {
            bail!("[face] markers or truth is given without a model");
        }
        return Ok(None);
    };
    section.solver.validate().context("process config")?;
    let model_path = base.join(model_path);
    let loaded = load_face(&model_path).context("[face] model")?;
    Ok(Some(PreparedFace { loaded, model_path }))
}

/// Runs `[face]` for a `process` run: reads the markers (or `cleaned`), solves, writes the
/// tables and the head GLB into `out`, and returns report.json's `face` and the files
/// written.
pub fn run_face(
    prepared: PreparedFace,
    section: &FaceSection,
    base: &Path,
    cleaned: &Path,
    out: &Path,
) -> Result<(FaceEntry, Vec<PathBuf>)> {
    let PreparedFace { loaded, model_path } = prepared;
    let markers_path = section
        .markers
        .as_ref()
        .map_or_else(|| cleaned.to_path_buf(), |m| base.join(m));
    let (take, _) = super::track::load_take(&markers_path)
        .with_context(|| format!("[face] markers: {}", markers_path.display()))?;
    let (frames, counts) = solve_take(
        &loaded.model,
        &section.solver,
        &take,
        &markers_path.display().to_string(),
    )?;
    let model = &loaded.model;
    let mut written = Vec::new();
    let weights_path = out.join("face_weights.csv");
    write_text_atomic(
        &weights_path,
        &io::face::weights_csv(model, &frames, take.first_frame, take.rate_hz),
    )?;
    written.push(weights_path);
    let residuals_path = out.join("face_residuals.csv");
    write_text_atomic(
        &residuals_path,
        &io::face::residuals_csv(model, &frames, take.first_frame),
    )?;
    written.push(residuals_path);
    if let Some((bytes, nodes)) = &loaded.head {
        let (times, weights): (Vec<f32>, Vec<Vec<f32>>) = frames
            .iter()
            .enumerate()
            .filter(|(_, f)| !f.weights.is_empty())
            .map(|(i, f)| {
                (
                    (i as f64 / take.rate_hz) as f32,
                    f.weights.iter().map(|w| *w as f32).collect(),
                )
            })
            .unzip();
        if times.is_empty() {
            println!(
                "face {}: no frame was solved; head.glb not written",
                model.name
            );
        } else {
            let glb_path = super::out_file(out, "head.glb", &[&model_path, &markers_path])?;
            let glb = io::gltf_face::glb_with_weights_animation(
                bytes,
                &glb_path.display().to_string(),
                &format!("{} weights", model.name),
                nodes,
                &times,
                &weights.concat(),
            )?;
            io::write_atomic(&glb_path, |w| std::io::Write::write_all(w, &glb))?;
            written.push(glb_path);
        }
    }
    let (sum2, count) = frames
        .iter()
        .flat_map(|f| f.residual_m.iter().flatten())
        .fold((0.0, 0usize), |(s, c), r| (s + r * r, c + 1));
    let weights_rmse = match &section.truth {
        Some(t) => {
            let path = base.join(t);
            Some(weights_rmse(model, &frames, take.first_frame, &path)?)
        }
        None => None,
    };
    let entry = FaceEntry {
        name: model.name.clone(),
        shapes: model.shapes.len(),
        markers: model.markers.len(),
        frames_solved: counts.solved,
        frames_too_few_stabilising: counts.too_few_stabilising,
        weights_rmse,
        marker_rms_mm: (count > 0).then(|| (sum2 / count as f64).sqrt() * 1e3),
        weights_file: "face_weights.csv".into(),
    };
    println!(
        "face {}: {} of {} frames solved ({} shapes, {} markers), marker RMS {} mm{}",
        model.name,
        counts.solved,
        counts.frames,
        model.shapes.len(),
        model.markers.len(),
        entry
            .marker_rms_mm
            .map_or("-".into(), |r| format!("{r:.3}")),
        weights_rmse.map_or(String::new(), |r| format!(", weights RMSE {r:.4}"))
    );
    Ok((entry, written))
}

/// RMS of the solved weights against `truth_face.csv`, over the solved frames and every
/// shape of the model (matched by name).
fn weights_rmse(
    model: &FaceModel,
    frames: &[FaceFrame],
    first_frame: u32,
    path: &Path,
) -> Result<f64> {
    let what = path.display().to_string();
    let (shapes, rows) = io::face::read_truth_csv(&io::read_text(path)?, &what)?;
    let columns: Vec<usize> = model
        .shapes
        .iter()
        .map(|s| {
            shapes
                .iter()
                .position(|t| t == s)
                .with_context(|| format!("{what}: no column for shape {s}"))
        })
        .collect::<Result<_>>()?;
    let by_frame: std::collections::BTreeMap<u64, &Vec<f64>> =
        rows.iter().map(|(f, w)| (*f, w)).collect();
    let (mut sum2, mut count) = (0.0, 0usize);
    for (i, f) in frames.iter().enumerate() {
        if f.weights.is_empty() {
            continue;
        }
        let Some(truth) = by_frame.get(&(u64::from(first_frame) + i as u64)) else {
            continue;
        };
        for (s, &c) in columns.iter().enumerate() {
            let e = f.weights[s] - truth[c];
            sum2 += e * e;
            count += 1;
        }
    }
    if count == 0 {
        bail!("{what}: no frame of the truth matches a solved frame");
    }
    Ok((sum2 / count as f64).sqrt())
}

/// For a synthetic scene with a face: writes `head.glb` (the procedural head with its 12
/// morph targets), `face.json` (its markers' vertices), `face_markers.c3d` (the measured
/// markers, `face:marker`) and `truth_face.csv`; returns the `[face]` section naming them
/// and the files written.
pub fn write_synthetic_face(
    out: &Path,
    scene: &crate::synthetic::SceneSource,
) -> Result<Option<(FaceSection, Vec<PathBuf>)>> {
    let Some(face) = &scene.face else {
        return Ok(None);
    };
    let glb_path = out.join("head.glb");
    let glb = io::gltf_face::head_glb(&face.mesh)?;
    io::write_atomic(&glb_path, |w| std::io::Write::write_all(w, &glb))?;
    let spec = FaceSpec {
        schema: FACE_SCHEMA.into(),
        name: face.config.name.clone(),
        head_glb: Some("head.glb".into()),
        mesh: Some(face.mesh.name.clone()),
        primitive: 0,
        markers: face
            .markers
            .iter()
            .map(|(name, vertex, stabilising)| FaceMarkerSpec {
                name: name.clone(),
                stabilising: *stabilising,
                vertex: Some(*vertex),
                triangle: None,
                barycentric: None,
            })
            .collect(),
        table: None,
    };
    let spec_path = out.join("face.json");
    write_text_atomic(&spec_path, &spec.to_json())?;
    let frames = face.world_from_head.len();
    let n = face.markers.len();
    let mut take = MarkerTake::new(face.take_names(), frames, scene.config.rate_hz);
    for f in 0..frames {
        for k in 0..n {
            if let Some(p) = face.measured_m.get(f * n + k) {
                take.set(
                    k,
                    f,
                    *p,
                    crate::track::take::Provenance::Measured {
                        cameras: 0,
                        camera_mask: 0,
                        residual_px: None,
                        residual_m: None,
                    },
                );
            }
        }
    }
    let markers_path = out.join("face_markers.c3d");
    super::track::save_take(&markers_path, &take, None)?;
    let truth_path = out.join("truth_face.csv");
    write_text_atomic(
        &truth_path,
        &io::face::truth_csv(face.shapes(), &face.weights, scene.config.rate_hz),
    )?;
    let section = FaceSection {
        model: Some("face.json".into()),
        markers: Some("face_markers.c3d".into()),
        truth: Some("truth_face.csv".into()),
        solver: FaceConfig::default(),
    };
    Ok(Some((
        section,
        vec![glb_path, spec_path, markers_path, truth_path],
    )))
}

/// The benchmark face: the synthetic head (40 markers, 12 shapes, 0.2 mm noise) on a
/// seeded walk of `frames` frames.
pub fn bench_scene(frames: usize) -> Result<(FaceModel, Vec<Vec<Option<glam::DVec3>>>)> {
    let cfg = crate::synthetic::SceneConfig {
        duration_secs: frames as f64 / 120.0,
        face: Some(crate::synthetic::face::FaceSceneConfig::default()),
        ..crate::synthetic::SceneConfig::default()
    };
    let motion = crate::synthetic::body::procedural_walk(cfg.duration_secs, cfg.rate_hz);
    let face = crate::synthetic::face::generate(
        cfg.face.as_ref().context("face config")?,
        &motion,
        cfg.seed,
        cfg.frame_count(),
        cfg.rate_hz,
    )?;
    let glb = io::gltf_face::head_glb(&face.mesh)?;
    let mesh = io::gltf_face::read_morph_mesh(&glb, "bench head", None, 0)?;
    let spec = FaceSpec {
        schema: FACE_SCHEMA.into(),
        name: "head".into(),
        head_glb: Some("head.glb".into()),
        mesh: None,
        primitive: 0,
        markers: face
            .markers
            .iter()
            .map(|(name, vertex, stabilising)| FaceMarkerSpec {
                name: name.clone(),
                stabilising: *stabilising,
                vertex: Some(*vertex),
                triangle: None,
                barycentric: None,
            })
            .collect(),
        table: None,
    };
    let model = spec.model(Some(&mesh), "bench face")?;
    let n = face.markers.len();
    let observed = face
        .measured_m
        .chunks(n)
        .map(|c| c.iter().copied().map(Some).collect())
        .collect();
    Ok((model, observed))
}

/// Best time of solving every frame of the benchmark face (one thread), seconds, with the
/// frames solved.
pub fn bench_face(frames: usize, repeats: usize) -> Result<(f64, usize)> {
    let (model, observed) = bench_scene(frames)?;
    let mut best = f64::INFINITY;
    let mut solved = 0;
    for _ in 0..repeats.max(1) {
        let mut solver = FaceSolver::new(model.clone(), FaceConfig::default())?;
        let t = std::time::Instant::now();
        solved = 0;
        for m in &observed {
            solved += usize::from(!solver.push(m).weights.is_empty());
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    if solved != observed.len() {
        bail!(
            "the benchmark face was solved in {solved} of {} frames",
            observed.len()
        );
    }
    Ok((best, solved))
}
