//! OpenSim's scale setup (`Setup_Scale.xml`, a `<ScaleTool>`), its marker-set files, and
//! the scale factors as OpenSim computes them from it.
//!
//! Read: `GenericModelMaker` (`model_file`, `marker_set_file`); `ModelScaler` (`apply`,
//! `scaling_order` of `measurements` and `manualScale`, the `MeasurementSet` — per
//! measurement its marker pairs and the bodies and axes it scales — the `ScaleSet` of manual
//! factors, `marker_file`, `time_range`, `output_model_file`, `output_scale_file`);
//! `MarkerPlacer` (`apply`, its `IKTaskSet`, `marker_file`, `time_range`,
//! `output_model_file`, `output_marker_file`). Paths are relative to the setup's folder.
//! Whatever else it holds is named in [`ScaleSetup::warnings`].
//!
//! A measurement's factor ([`measurement_scales`], as OpenSim's `ModelScaler`): for each of
//! its marker pairs, the distance between the two markers' positions averaged over the time
//! range, divided by the distance between the same markers on the unscaled model in its
//! default pose; the factor is the mean over the pairs, and every body of the measurement
//! takes it on the listed axes. The scaling order decides which of measurements and manual
//! factors wins when both name a body (the later one).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::DVec3;

use super::setup::{parse_task_set, CoordinateTask, IkSetup, MarkerTask};
use super::{child, child_bool, child_text, elements, node_error, numbers, parse_xml};
use super::{set_objects, OsimModel, GROUND};
use crate::io::IoError;
use crate::skeleton::model::MarkerSpec;
use crate::skeleton::Skeleton;

/// A measurement: marker pairs whose distance ratio scales some bodies.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Its name.
    pub name: String,
    /// `apply`.
    pub apply: bool,
    /// Marker pairs.
    pub pairs: Vec<(String, String)>,
    /// Bodies scaled, with the axes (X, Y, Z of the body frame) it scales.
    pub bodies: Vec<(String, [bool; 3])>,
}

/// A manual scale (`<Scale>` of the `ScaleSet`).
#[derive(Debug, Clone, PartialEq)]
pub struct ManualScale {
    /// Body name.
    pub segment: String,
    /// Factors along the body's X, Y, Z.
    pub scales: DVec3,
    /// `apply`.
    pub apply: bool,
}

/// The `MarkerPlacer` part.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerPlacer {
    /// `apply`.
    pub apply: bool,
    /// Its IK tasks, as an IK setup (marker file and time range included).
    pub ik: IkSetup,
    /// `output_model_file`.
    pub output_model_file: Option<String>,
    /// `output_marker_file`.
    pub output_marker_file: Option<String>,
}

/// A `<ScaleTool>` setup.
#[derive(Debug, Clone, PartialEq)]
pub struct ScaleSetup {
    /// The tool's name (the subject).
    pub name: String,
    /// `mass`, kg (not used by the kinematics).
    pub mass_kg: Option<f64>,
    /// `height`, mm (informational in OpenSim too).
    pub height_mm: Option<f64>,
    /// `GenericModelMaker/model_file`.
    pub model_file: Option<PathBuf>,
    /// `GenericModelMaker/marker_set_file`.
    pub marker_set_file: Option<PathBuf>,
    /// `ModelScaler/apply`.
    pub scaler_apply: bool,
    /// `scaling_order`: `measurements`, `manualScale` in the order given.
    pub scaling_order: Vec<String>,
    /// The measurements.
    pub measurements: Vec<Measurement>,
    /// The manual scales.
    pub manual: Vec<ManualScale>,
    /// `ModelScaler/marker_file`.
    pub scaler_marker_file: Option<PathBuf>,
    /// `ModelScaler/time_range`, seconds.
    pub scaler_time_range_s: Option<(f64, f64)>,
    /// `ModelScaler/output_model_file`.
    pub output_model_file: Option<String>,
    /// `ModelScaler/output_scale_file`.
    pub output_scale_file: Option<String>,
    /// The marker placer.
    pub placer: Option<MarkerPlacer>,
    /// What was read but not used.
    pub warnings: Vec<String>,
}

/// A marker of a marker-set file.
#[derive(Debug, Clone, PartialEq)]
pub struct SetMarker {
    /// Name.
    pub name: String,
    /// Body it is on.
    pub body: String,
    /// Location in the body frame, metres.
    pub location_m: DVec3,
    /// `fixed`: kept where it is by the marker placer.
    pub fixed: bool,
}

/// Reads a setup file; relative paths in it are resolved against its folder.
pub fn read_scale_setup(path: &Path) -> Result<ScaleSetup, IoError> {
    let text = crate::io::read_text(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    parse_scale_setup(&text, &path.display().to_string(), dir)
}

fn time_range(what: &str, node: roxmltree::Node) -> Result<Option<(f64, f64)>, IoError> {
    match child(node, "time_range") {
        Some(t) => {
            let v = numbers(what, t)?;
            match v.as_slice() {
                [a, b] if a <= b => Ok(Some((*a, *b))),
                _ => Err(node_error(
                    what,
                    t,
                    format!("<time_range>: expected start ≤ end, got {v:?}"),
                )),
            }
        }
        None => Ok(None),
    }
}

fn file_text(node: roxmltree::Node, name: &str) -> Option<String> {
    child_text(node, name)
        .filter(|t| !t.is_empty() && *t != "Unassigned")
        .map(str::to_owned)
}

/// Parses setup text; `dir` is the folder relative paths are resolved against.
#[allow(clippy::too_many_lines)]
pub fn parse_scale_setup(text: &str, what: &str, dir: &Path) -> Result<ScaleSetup, IoError> {
    let doc = parse_xml(text, what)?;
    let root = doc.root_element();
    let tool = if root.has_tag_name("ScaleTool") {
        root
    } else {
        child(root, "ScaleTool")
            .ok_or_else(|| node_error(what, root, "no <ScaleTool> element: not a scale setup"))?
    };
    let mut warnings = Vec::new();
    let number = |node: roxmltree::Node, name: &str| -> Result<Option<f64>, IoError> {
        super::child_number(what, node, name)
    };
    let maker = child(tool, "GenericModelMaker");
    let model_file = maker
        .and_then(|m| file_text(m, "model_file"))
        .map(|f| dir.join(f));
    let marker_set_file = maker
        .and_then(|m| file_text(m, "marker_set_file"))
        .map(|f| dir.join(f));
    let mut setup = ScaleSetup {
        name: tool.attribute("name").unwrap_or("scale").to_owned(),
        mass_kg: number(tool, "mass")?,
        height_mm: number(tool, "height")?,
        model_file,
        marker_set_file,
        scaler_apply: false,
        scaling_order: Vec::new(),
        measurements: Vec::new(),
        manual: Vec::new(),
        scaler_marker_file: None,
        scaler_time_range_s: None,
        output_model_file: None,
        output_scale_file: None,
        placer: None,
        warnings: Vec::new(),
    };
    if let Some(scaler) = child(tool, "ModelScaler") {
        setup.scaler_apply = child_bool(what, scaler, "apply")?.unwrap_or(true);
        setup.scaling_order = child_text(scaler, "scaling_order")
            .unwrap_or("")
            .split_whitespace()
            .map(str::to_owned)
            .collect();
        for o in &setup.scaling_order {
            if o != "measurements" && o != "manualScale" {
                return Err(node_error(
                    what,
                    scaler,
                    format!("<scaling_order>: unknown step {o:?} (measurements or manualScale)"),
                ));
            }
        }
        if let Some(set) = child(scaler, "MeasurementSet") {
            for m in set_objects(set) {
                let name = m.attribute("name").unwrap_or("").to_owned();
                let apply = child_bool(what, m, "apply")?.unwrap_or(true);
                let mut pairs = Vec::new();
                for p in child(m, "MarkerPairSet").into_iter().flat_map(set_objects) {
                    let names: Vec<&str> = child_text(p, "markers")
                        .unwrap_or("")
                        .split_whitespace()
                        .collect();
                    match names.as_slice() {
                        [a, b] => pairs.push(((*a).to_owned(), (*b).to_owned())),
                        _ => {
                            return Err(node_error(
                                what,
                                p,
                                format!(
                                    "measurement {name:?}: a <MarkerPair> needs two marker names, got {names:?}"
                                ),
                            ))
                        }
                    }
                }
                let mut bodies = Vec::new();
                for b in child(m, "BodyScaleSet").into_iter().flat_map(set_objects) {
                    let body = b.attribute("name").unwrap_or("").to_owned();
                    let mut axes = [false; 3];
                    for a in child_text(b, "axes").unwrap_or("X Y Z").split_whitespace() {
                        match a {
                            "X" | "x" => axes[0] = true,
                            "Y" | "y" => axes[1] = true,
                            "Z" | "z" => axes[2] = true,
                            other => {
                                return Err(node_error(
                                    what,
                                    b,
                                    format!(
                                        "body scale {body:?}: unknown axis {other:?} (X, Y or Z)"
                                    ),
                                ))
                            }
                        }
                    }
                    bodies.push((body, axes));
                }
                setup.measurements.push(Measurement {
                    name,
                    apply,
                    pairs,
                    bodies,
                });
            }
        }
        if let Some(set) = child(scaler, "ScaleSet") {
            for s in set_objects(set) {
                let segment = child_text(s, "segment").unwrap_or("").to_owned();
                let v = match child(s, "scales") {
                    Some(n) => numbers(what, n)?,
                    None => vec![1.0; 3],
                };
                let [x, y, z] = v.as_slice() else {
                    return Err(node_error(
                        what,
                        s,
                        format!("scale of {segment:?}: <scales> needs three numbers, got {v:?}"),
                    ));
                };
                if [x, y, z].iter().any(|f| !(f.is_finite() && **f > 0.0)) {
                    return Err(node_error(
                        what,
                        s,
                        format!("scale of {segment:?}: factors must be positive, got {v:?}"),
                    ));
                }
                setup.manual.push(ManualScale {
                    segment,
                    scales: DVec3::new(*x, *y, *z),
                    apply: child_bool(what, s, "apply")?.unwrap_or(true),
                });
            }
        }
        setup.scaler_marker_file = file_text(scaler, "marker_file").map(|f| dir.join(f));
        setup.scaler_time_range_s = time_range(what, scaler)?;
        setup.output_model_file = file_text(scaler, "output_model_file");
        setup.output_scale_file = file_text(scaler, "output_scale_file");
        if child_bool(what, scaler, "preserve_mass_distribution")? == Some(true) {
            warnings.push("ModelScaler: preserve_mass_distribution (mass is not modelled)".into());
        }
    }
    if let Some(placer) = child(tool, "MarkerPlacer") {
        let (marker_tasks, coordinate_tasks): (Vec<MarkerTask>, Vec<CoordinateTask>) =
            match child(placer, "IKTaskSet") {
                Some(set) => parse_task_set(what, set)?,
                None => (Vec::new(), Vec::new()),
            };
        for e in elements(placer) {
            let n = e.tag_name().name();
            if matches!(n, "coordinate_file" | "output_motion_file")
                && file_text(placer, n).is_some()
            {
                warnings.push(format!("MarkerPlacer: not used: <{n}>"));
            }
        }
        setup.placer = Some(MarkerPlacer {
            apply: child_bool(what, placer, "apply")?.unwrap_or(true),
            ik: IkSetup {
                name: setup.name.clone(),
                model_file: None,
                marker_file: file_text(placer, "marker_file").map(|f| dir.join(f)),
                time_range_s: time_range(what, placer)?,
                accuracy: None,
                output_motion_file: None,
                marker_tasks,
                coordinate_tasks,
                warnings: Vec::new(),
            },
            output_model_file: file_text(placer, "output_model_file"),
            output_marker_file: file_text(placer, "output_marker_file"),
        });
    }
    setup.warnings = warnings;
    Ok(setup)
}

/// Reads a marker-set file (`<MarkerSet>` of `<Marker>`s, alone or in an
/// `<OpenSimDocument>`).
pub fn read_marker_set(path: &Path) -> Result<Vec<SetMarker>, IoError> {
    let text = crate::io::read_text(path)?;
    parse_marker_set(&text, &path.display().to_string())
}

/// Parses marker-set text.
pub fn parse_marker_set(text: &str, what: &str) -> Result<Vec<SetMarker>, IoError> {
    let doc = parse_xml(text, what)?;
    let root = doc.root_element();
    let set = if root.has_tag_name("MarkerSet") {
        root
    } else {
        child(root, "MarkerSet")
            .ok_or_else(|| node_error(what, root, "no <MarkerSet> element: not a marker set"))?
    };
    let mut out = Vec::new();
    for m in set_objects(set).filter(|m| m.has_tag_name("Marker")) {
        let name = m.attribute("name").unwrap_or("").to_owned();
        let frame = child_text(m, "socket_parent_frame")
            .or_else(|| child_text(m, "body"))
            .unwrap_or("");
        let location = match child(m, "location") {
            Some(l) => numbers(what, l)?,
            None => vec![0.0; 3],
        };
        let [x, y, z] = location.as_slice() else {
            return Err(node_error(
                what,
                m,
                format!("marker {name:?}: <location> needs three numbers, got {location:?}"),
            ));
        };
        out.push(SetMarker {
            name,
            body: frame.rsplit('/').next().unwrap_or("").to_owned(),
            location_m: DVec3::new(*x, *y, *z),
            fixed: child_bool(what, m, "fixed")?.unwrap_or(false),
        });
    }
    Ok(out)
}

/// The model with its markers replaced by (or, for names it has, moved to) those of a
/// marker set, as OpenSim's `GenericModelMaker` does; `Err` names a marker on a body the
/// model lacks.
pub fn with_marker_set(model: &OsimModel, set: &[SetMarker]) -> Result<OsimModel, String> {
    let mut file = model.skeleton.to_file();
    for m in set {
        if m.body == GROUND {
            continue;
        }
        if model.skeleton.segment(&m.body).is_none() {
            return Err(format!(
                "marker {:?} is on {:?}, which is not a body of the model",
                m.name, m.body
            ));
        }
        let spec = MarkerSpec {
            name: m.name.clone(),
            segment: m.body.clone(),
            segment_from_marker_m: m.location_m,
            weight: 1.0,
        };
        match file.markers.iter_mut().find(|x| x.name == m.name) {
            Some(x) => *x = spec,
            None => file.markers.push(spec),
        }
    }
    let skeleton = Skeleton::new(&file).map_err(|e| e.to_string())?;
    Ok(OsimModel {
        skeleton,
        ..model.clone()
    })
}

/// Per segment of `skeleton`, the scale factors the setup's `scaling_order` gives (1 where
/// nothing names the body), from `averaged` (each marker's position averaged over the
/// scaler's time range, `None` when never measured, in the skeleton's marker order) and the
/// model markers at the default pose (`model_markers`, same order). Returns the factors and
/// the measurements that could not be computed (a marker missing), by name.
pub fn measurement_scales(
    setup: &ScaleSetup,
    skeleton: &Skeleton,
    model_markers: &[DVec3],
    averaged: &[Option<DVec3>],
) -> (Vec<DVec3>, Vec<String>) {
    let mut scales = vec![DVec3::ONE; skeleton.segments.len()];
    let mut failed = Vec::new();
    for step in &setup.scaling_order {
        if step == "manualScale" {
            for m in setup.manual.iter().filter(|m| m.apply) {
                if let Some(s) = skeleton.segment(&m.segment) {
                    scales[s] = m.scales;
                }
            }
            continue;
        }
        for meas in setup.measurements.iter().filter(|m| m.apply) {
            let mut sum = 0.0;
            let mut n = 0usize;
            for (a, b) in &meas.pairs {
                let (Some(ia), Some(ib)) = (skeleton.marker(a), skeleton.marker(b)) else {
                    continue;
                };
                let (Some(Some(ea)), Some(Some(eb))) = (averaged.get(ia), averaged.get(ib)) else {
                    continue;
                };
                let (Some(ma), Some(mb)) = (model_markers.get(ia), model_markers.get(ib)) else {
                    continue;
                };
                let model = (*ma - *mb).length();
                if model > 0.0 {
                    sum += (*ea - *eb).length() / model;
                    n += 1;
                }
            }
            if n == 0 || n < meas.pairs.len() {
                failed.push(meas.name.clone());
                if n == 0 {
                    continue;
                }
            }
            let factor = sum / n as f64;
            for (body, axes) in &meas.bodies {
                if let Some(s) = skeleton.segment(body) {
                    for (k, on) in axes.iter().enumerate() {
                        if *on {
                            scales[s][k] = factor;
                        }
                    }
                }
            }
        }
    }
    (scales, failed)
}

/// OpenSim's `ScaleSet` XML of the factors (the `output_scale_file`).
pub fn write_scale_set(skeleton: &Skeleton, scales: &[DVec3]) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\" ?>\n<OpenSimDocument Version=\"40000\">\n\t<ScaleSet name=\"ScaleSet\">\n\t\t<objects>\n",
    );
    for (seg, f) in skeleton.segments.iter().zip(scales) {
        let _ = write!(
            s,
            "\t\t\t<Scale>\n\t\t\t\t<scales> {} {} {}</scales>\n\t\t\t\t<segment>{}</segment>\n\t\t\t\t<apply>true</apply>\n\t\t\t</Scale>\n",
            f.x, f.y, f.z, seg.name
        );
    }
    s.push_str("\t\t</objects>\n\t\t<groups/>\n\t</ScaleSet>\n</OpenSimDocument>\n");
    s
}

/// OpenSim's `MarkerSet` XML of a skeleton's markers (the `output_marker_file`).
pub fn write_marker_set(skeleton: &Skeleton, fixed: &[bool]) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\" ?>\n<OpenSimDocument Version=\"40000\">\n\t<MarkerSet name=\"markerset\">\n\t\t<objects>\n",
    );
    for (i, m) in skeleton.markers.iter().enumerate() {
        let body = skeleton
            .segments
            .get(m.segment)
            .map_or("", |x| x.name.as_str());
        let p = m.segment_from_marker_m;
        let _ = write!(
            s,
            "\t\t\t<Marker name=\"{}\">\n\t\t\t\t<socket_parent_frame>/bodyset/{body}</socket_parent_frame>\n\t\t\t\t<location>{} {} {}</location>\n\t\t\t\t<fixed>{}</fixed>\n\t\t\t</Marker>\n",
            m.name,
            p.x,
            p.y,
            p.z,
            fixed.get(i).copied().unwrap_or(false)
        );
    }
    s.push_str("\t\t</objects>\n\t\t<groups/>\n\t</MarkerSet>\n</OpenSimDocument>\n");
    s
}

/// What [`scale_model`] found.
#[derive(Debug, Clone)]
pub struct ScaleResult {
    /// Per segment, the factors along its X, Y, Z.
    pub scales: Vec<DVec3>,
    /// The scaled model, markers placed.
    pub skeleton: Skeleton,
    /// Markers moved by the marker placer.
    pub markers_placed: usize,
    /// RMS of the tracked markers at the placer's pose before placing, metres.
    pub placement_rms_m: Option<f64>,
    /// The placer's pose (the skeleton's coordinates).
    pub placement_pose: Vec<f64>,
    /// What could not be done as asked, and bodies that scale far from the others.
    pub warnings: Vec<String>,
}

/// Each marker's position averaged over the frames of `range` (all frames with `None`),
/// `None` when it is never measured there: `columns[m]` is marker `m`'s column in
/// `positions` (frames × `names` markers).
fn averaged(
    columns: &[Option<usize>],
    width: usize,
    time_s: &[f64],
    positions: &[Option<DVec3>],
    range: Option<(f64, f64)>,
) -> Vec<Option<DVec3>> {
    let eps = 1e-6;
    // As OpenSim's `MarkerData::findFrameRange`: from the first frame at or after the start
    // to the first at or after the end (a range between two frames reaches the later one).
    let frames: Vec<usize> = match range {
        None => (0..time_s.len()).collect(),
        Some((a, b)) => {
            let first = time_s.iter().position(|&t| t >= a - eps);
            let last = time_s
                .iter()
                .position(|&t| t >= b - eps)
                .unwrap_or(time_s.len().saturating_sub(1));
            first.map_or_else(Vec::new, |f| (f..=last.max(f)).collect())
        }
    };
    columns
        .iter()
        .map(|c| {
            let c = (*c)?;
            let (mut s, mut n) = (DVec3::ZERO, 0.0);
            for &f in &frames {
                if let Some(p) = positions.get(f * width + c).copied().flatten() {
                    s += p;
                    n += 1.0;
                }
            }
            (n > 0.0).then(|| s / n)
        })
        .collect()
}

/// Runs the scale tool as OpenSim does: the model scaled by [`measurement_scales`] (with
/// the scaler's time range), then the marker placer — one IK solve of the scaled model (its
/// IK tasks' weights and coordinate tasks) on the marker positions averaged over the
/// placer's time range, after which every marker that is not `fixed` and was measured moves
/// to its measured place in its body. `names`, `time_s` and `positions` are the static
/// trial (frames × `names`, Z-up world, metres); `fixed` is per model marker.
pub fn scale_model(
    setup: &ScaleSetup,
    model: &OsimModel,
    fixed: &[bool],
    names: &[String],
    time_s: &[f64],
    positions: &[Option<DVec3>],
) -> Result<ScaleResult, String> {
    let sk = &model.skeleton;
    let columns: Vec<Option<usize>> = sk
        .markers
        .iter()
        .map(|m| names.iter().position(|n| *n == m.name))
        .collect();
    let width = names.len();
    let mut warnings = Vec::new();
    let mut world = Vec::new();
    sk.forward(&model.default_coordinates(), &mut world);
    let model_markers = sk.markers_in_world(&world);
    let scales = if setup.scaler_apply {
        let avg = averaged(
            &columns,
            width,
            time_s,
            positions,
            setup.scaler_time_range_s,
        );
        let (scales, failed) = measurement_scales(setup, sk, &model_markers, &avg);
        for f in failed {
            warnings.push(format!(
                "measurement {f:?}: a marker of one of its pairs is missing from the model or the trial"
            ));
        }
        scales
    } else {
        vec![DVec3::ONE; sk.segments.len()]
    };
    let mut spread: Vec<f64> = scales
        .iter()
        .zip(&sk.segments)
        .filter(|(_, s)| s.name != GROUND)
        .map(|(f, _)| (f.x + f.y + f.z) / 3.0)
        .collect();
    spread.sort_by(f64::total_cmp);
    if let Some(&med) = spread.get(spread.len() / 2) {
        for (f, s) in scales.iter().zip(&sk.segments) {
            let mean = (f.x + f.y + f.z) / 3.0;
            if s.name != GROUND && (mean / med - 1.0).abs() > 0.15 {
                warnings.push(format!(
                    "body {}: scale {mean:.3} is {:+.0} % from the median body scale {med:.3}",
                    s.name,
                    (mean / med - 1.0) * 100.0
                ));
            }
        }
    }
    let mut skeleton = crate::skeleton::calibrate::scale_skeleton(sk, &scales);
    let mut markers_placed = 0;
    let mut placement_rms_m = None;
    let mut placement_pose = model.default_coordinates();
    if let Some(placer) = setup.placer.as_ref().filter(|p| p.apply) {
        let scaled = OsimModel {
            skeleton: skeleton.clone(),
            ..model.clone()
        };
        let (tracked, tcols, missing) = super::setup::tracked_skeleton(&scaled, &placer.ik, names)
            .map_err(|e| e.to_string())?;
        for m in missing {
            warnings.push(format!(
                "marker placer: marker {m:?} has a task but is not in the trial"
            ));
        }
        let targets = super::setup::coordinate_targets(&placer.ik, &scaled)
            .map_err(|n| format!("marker placer: coordinate task {n:?}: no such coordinate"))?;
        let tcols: Vec<Option<usize>> = tcols.into_iter().map(Some).collect();
        let frame = averaged(&tcols, width, time_s, positions, placer.ik.time_range_s);
        let config = crate::skeleton::ik::IkConfig {
            max_iterations: 200,
            coordinate_tasks: targets,
            always_cold: true,
            ..crate::skeleton::ik::IkConfig::default()
        };
        let mut solver = crate::skeleton::ik::Solver::new(&tracked, &config);
        let filled = vec![false; frame.len()];
        let (q, report) = solver.solve_frame(0, &frame, &filled, None);
        placement_rms_m = report.rms_m;
        let all = averaged(&columns, width, time_s, positions, placer.ik.time_range_s);
        skeleton.forward(&q, &mut world);
        for (m, mk) in skeleton.markers.iter_mut().enumerate() {
            if fixed.get(m).copied().unwrap_or(false) {
                continue;
            }
            if let (Some(Some(y)), Some(w)) = (all.get(m), world.get(mk.segment)) {
                mk.segment_from_marker_m = w.inverse().transform_point3(*y);
                markers_placed += 1;
            }
        }
        placement_pose = q;
    }
    Ok(ScaleResult {
        scales,
        skeleton,
        markers_placed,
        placement_rms_m,
        placement_pose,
        warnings,
    })
}
