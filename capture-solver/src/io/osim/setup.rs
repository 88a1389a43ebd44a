//! OpenSim's inverse-kinematics setup (`Setup_IK.xml`, an `<InverseKinematicsTool>`) and the
//! files the tool writes.
//!
//! Read: `model_file`, `marker_file`, `time_range`, `accuracy`, `output_motion_file`,
//! `results_directory`, and the `IKTaskSet`: `IKMarkerTask` (apply, weight) and
//! `IKCoordinateTask` (apply, weight, `value_type` `default_value` or `manual_value` with
//! `value`). Paths are relative to the setup file's folder, as OpenSim resolves them. A
//! marker is tracked when its task applies with a positive weight, as OpenSim does; a
//! coordinate task adds `w (q − value)²` to the objective (radians or metres).
//!
//! Written ([`write_ik_mot`], [`write_marker_errors_sto`]): the `.mot` of the coordinates in
//! the model's order (rotations in degrees, translations in metres, OpenSim's
//! `inDegrees=yes`), and `<name>_ik_marker_errors.sto` with, per frame,
//! `total_squared_error` (Σ‖e‖², unweighted, m²), `marker_error_RMS` and `marker_error_max`
//! (m) over the tracked markers.

use std::path::{Path, PathBuf};

use super::{child, child_bool, child_number, child_text, elements, node_error, parse_xml};
use super::{numbers, set_objects, OsimModel};
use crate::io::mot::{write_mot, MotTable};
use crate::io::IoError;
use crate::skeleton::ik::CoordinateTarget;
use crate::skeleton::{Skeleton, SkeletonError};

/// A marker task.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerTask {
    /// Marker name.
    pub name: String,
    /// `apply`.
    pub apply: bool,
    /// `weight`.
    pub weight: f64,
}

/// Where a coordinate task's target comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoordinateValue {
    /// The model's default value of the coordinate.
    Default,
    /// This value (radians or metres).
    Manual(f64),
}

/// A coordinate task.
#[derive(Debug, Clone, PartialEq)]
pub struct CoordinateTask {
    /// Coordinate name.
    pub name: String,
    /// `apply`.
    pub apply: bool,
    /// `weight`.
    pub weight: f64,
    /// The target.
    pub value: CoordinateValue,
}

/// An `<InverseKinematicsTool>` setup.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSetup {
    /// The tool's name (prefix of the marker-errors file).
    pub name: String,
    /// `model_file`, resolved against the setup's folder (`None` when empty).
    pub model_file: Option<PathBuf>,
    /// `marker_file`, resolved likewise.
    pub marker_file: Option<PathBuf>,
    /// `time_range` (start, end), seconds.
    pub time_range_s: Option<(f64, f64)>,
    /// `accuracy` (OpenSim's assembler tolerance).
    pub accuracy: Option<f64>,
    /// `output_motion_file` (its file name only is used).
    pub output_motion_file: Option<String>,
    /// Marker tasks in file order.
    pub marker_tasks: Vec<MarkerTask>,
    /// Coordinate tasks in file order.
    pub coordinate_tasks: Vec<CoordinateTask>,
    /// What was read but not used.
    pub warnings: Vec<String>,
}

impl IkSetup {
    /// The name of the `.mot` OpenSim would write: `output_motion_file`'s file name, or
    /// `<name>_ik.mot`.
    pub fn motion_file_name(&self) -> String {
        self.output_motion_file
            .as_deref()
            .and_then(|f| Path::new(f).file_name())
            .map_or_else(
                || format!("{}_ik.mot", self.name),
                |n| n.to_string_lossy().into_owned(),
            )
    }

    /// `<name>_ik_marker_errors.sto`.
    pub fn marker_errors_file_name(&self) -> String {
        format!("{}_ik_marker_errors.sto", self.name)
    }

    /// The weight of each of the model's markers (`None`: not tracked), in the skeleton's
    /// marker order.
    pub fn marker_weights(&self, model: &OsimModel) -> Vec<Option<f64>> {
        model
            .skeleton
            .markers
            .iter()
            .map(|m| {
                self.marker_tasks
                    .iter()
                    .rev()
                    .find(|t| t.name == m.name)
                    .filter(|t| t.apply && t.weight > 0.0)
                    .map(|t| t.weight)
            })
            .collect()
    }
}

/// Reads a setup file; relative paths in it are resolved against its folder.
pub fn read_ik_setup(path: &Path) -> Result<IkSetup, IoError> {
    let text = crate::io::read_text(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    parse_ik_setup(&text, &path.display().to_string(), dir)
}

/// Parses setup text; `dir` is the folder relative paths are resolved against.
pub fn parse_ik_setup(text: &str, what: &str, dir: &Path) -> Result<IkSetup, IoError> {
    let doc = parse_xml(text, what)?;
    let root = doc.root_element();
    let tool = if root.has_tag_name("InverseKinematicsTool") {
        root
    } else {
        child(root, "InverseKinematicsTool").ok_or_else(|| {
            node_error(
                what,
                root,
                "no <InverseKinematicsTool> element: not an IK setup",
            )
        })?
    };
    let path_of = |name: &str| {
        child_text(tool, name)
            .filter(|t| !t.is_empty() && *t != "Unassigned")
            .map(|t| dir.join(t))
    };
    let time_range_s = match child(tool, "time_range") {
        Some(t) => {
            let v = numbers(what, t)?;
            match v.as_slice() {
                [a, b] if a <= b => Some((*a, *b)),
                _ => {
                    return Err(node_error(
                        what,
                        t,
                        format!("<time_range>: expected start ≤ end, got {v:?}"),
                    ))
                }
            }
        }
        None => None,
    };
    let mut warnings = Vec::new();
    let (marker_tasks, coordinate_tasks) = match child(tool, "IKTaskSet") {
        Some(set) => parse_task_set(what, set)?,
        None => (Vec::new(), Vec::new()),
    };
    for e in elements(tool) {
        let n = e.tag_name().name();
        let used = matches!(
            n,
            "model_file"
                | "marker_file"
                | "time_range"
                | "accuracy"
                | "output_motion_file"
                | "IKTaskSet"
                | "results_directory"
                | "input_directory"
        );
        let empty = e.text().is_none_or(|t| t.trim().is_empty()) && elements(e).next().is_none();
        let default_off = matches!(text_trim(e), "false" | "Unassigned");
        if !used && !empty && !default_off {
            warnings.push(format!("not used: <{n}> {:?}", text_trim(e)));
        }
    }
    Ok(IkSetup {
        name: tool.attribute("name").unwrap_or("ik").to_owned(),
        model_file: path_of("model_file"),
        marker_file: path_of("marker_file"),
        time_range_s,
        accuracy: child_number(what, tool, "accuracy")?,
        output_motion_file: child_text(tool, "output_motion_file")
            .filter(|t| !t.is_empty() && *t != "Unassigned")
            .map(str::to_owned),
        marker_tasks,
        coordinate_tasks,
        warnings,
    })
}

/// The marker and coordinate tasks of an `<IKTaskSet>` (as in `Setup_IK.xml` and the scale
/// tool's `MarkerPlacer`).
pub(crate) fn parse_task_set(
    what: &str,
    set: roxmltree::Node,
) -> Result<(Vec<MarkerTask>, Vec<CoordinateTask>), IoError> {
    let mut marker_tasks = Vec::new();
    let mut coordinate_tasks = Vec::new();
    for t in set_objects(set) {
        let name = t.attribute("name").unwrap_or("").to_owned();
        let apply = child_bool(what, t, "apply")?.unwrap_or(true);
        let weight = child_number(what, t, "weight")?.unwrap_or(1.0);
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(node_error(
                what,
                t,
                format!("task {name:?}: weight must be ≥ 0, got {weight}"),
            ));
        }
        match t.tag_name().name() {
            "IKMarkerTask" => marker_tasks.push(MarkerTask {
                name,
                apply,
                weight,
            }),
            "IKCoordinateTask" => {
                let kind = child_text(t, "value_type").unwrap_or("default_value");
                let value = match kind {
                    "default_value" => CoordinateValue::Default,
                    "manual_value" => {
                        CoordinateValue::Manual(child_number(what, t, "value")?.unwrap_or(0.0))
                    }
                    other => {
                        if apply {
                            return Err(node_error(
                                what,
                                t,
                                format!(
                                    "coordinate task {name:?}: value_type {other:?} is not \
                                     supported (default_value or manual_value)"
                                ),
                            ));
                        }
                        CoordinateValue::Default
                    }
                };
                coordinate_tasks.push(CoordinateTask {
                    name,
                    apply,
                    weight,
                    value,
                });
            }
            other => {
                return Err(node_error(
                    what,
                    t,
                    format!("unknown task <{other}> in <IKTaskSet>"),
                ))
            }
        }
    }
    Ok((marker_tasks, coordinate_tasks))
}

fn text_trim<'a>(n: roxmltree::Node<'a, '_>) -> &'a str {
    n.text().unwrap_or("").trim()
}

/// The IK `.mot`: `values` is frames × the skeleton's coordinates (radians, metres), written
/// in the model's coordinate order, rotations in degrees.
pub fn write_ik_mot(model: &OsimModel, time_s: &[f64], values: &[f64]) -> String {
    let n = model.skeleton.dof_count();
    let rows = time_s
        .iter()
        .enumerate()
        .map(|(f, _)| {
            model
                .coordinates
                .iter()
                .map(|c| {
                    let v = values.get(f * n + c.dof).copied().unwrap_or(0.0);
                    if c.rotational {
                        v.to_degrees()
                    } else {
                        v
                    }
                })
                .collect()
        })
        .collect();
    write_mot(&MotTable {
        name: "Coordinates".to_owned(),
        in_degrees: true,
        columns: model.coordinates.iter().map(|c| c.name.clone()).collect(),
        time_s: time_s.to_vec(),
        rows,
    })
}

/// Per-frame marker errors of the tracked markers, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerErrors {
    /// Σ‖e‖² (unweighted), m².
    pub total_squared_m2: f64,
    /// √(Σ‖e‖² / n).
    pub rms_m: f64,
    /// max ‖e‖.
    pub max_m: f64,
}

/// `_ik_marker_errors.sto` text.
pub fn write_marker_errors_sto(time_s: &[f64], errors: &[MarkerErrors]) -> String {
    write_mot(&MotTable {
        name: "Model Marker Errors from IK".to_owned(),
        in_degrees: false,
        columns: vec![
            "total_squared_error".into(),
            "marker_error_RMS".into(),
            "marker_error_max".into(),
        ],
        time_s: time_s.to_vec(),
        rows: errors
            .iter()
            .map(|e| vec![e.total_squared_m2, e.rms_m, e.max_m])
            .collect(),
    })
}

/// The model's skeleton with only the markers the setup tracks (weight from their tasks)
/// that the take has (`take_names`), and for each of them its column in the take; also the
/// names of tracked markers the take lacks.
pub fn tracked_skeleton(
    model: &OsimModel,
    setup: &IkSetup,
    take_names: &[String],
) -> Result<(Skeleton, Vec<usize>, Vec<String>), SkeletonError> {
    let weights = setup.marker_weights(model);
    let mut file = model.skeleton.to_file();
    let mut columns = Vec::new();
    let mut kept = Vec::new();
    let mut missing = Vec::new();
    for (spec, w) in file.markers.iter().zip(&weights) {
        let Some(w) = *w else { continue };
        match take_names.iter().position(|n| *n == spec.name) {
            Some(c) => {
                let mut s = spec.clone();
                s.weight = w;
                kept.push(s);
                columns.push(c);
            }
            None => missing.push(spec.name.clone()),
        }
    }
    file.markers = kept;
    Ok((Skeleton::new(&file)?, columns, missing))
}

/// The applied coordinate tasks as IK targets (the skeleton's coordinate indices); `Err`
/// names a task whose coordinate the model lacks.
pub fn coordinate_targets(
    setup: &IkSetup,
    model: &OsimModel,
) -> Result<Vec<CoordinateTarget>, String> {
    let mut out = Vec::new();
    for t in setup
        .coordinate_tasks
        .iter()
        .filter(|t| t.apply && t.weight > 0.0)
    {
        let Some(c) = model.coordinate(&t.name) else {
            return Err(t.name.clone());
        };
        out.push(CoordinateTarget {
            coordinate: c.dof,
            weight: t.weight,
            value: match t.value {
                CoordinateValue::Default => c.default_value,
                CoordinateValue::Manual(v) => v,
            },
        });
    }
    Ok(out)
}
