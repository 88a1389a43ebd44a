//! Face models (`face.json`, schema `capture-solver/face/v1`) and the face's tables:
//! `face_weights.csv` (weights per frame), `face_residuals.csv` (per-marker residuals) and
//! `truth_face.csv` (true weights of a synthetic take).
//!
//! A face model is either a head GLB with morph targets plus each marker's place on its
//! surface (a vertex, or a barycentric point of a triangle), or a table of marker
//! displacements per shape:
//! ```json
//! { "schema": "capture-solver/face/v1", "name": "head",
//!   "head_glb": "head.glb", "mesh": "Head", "primitive": 0,
//!   "markers": [ { "name": "forehead", "vertex": 812, "stabilising": true },
//!                { "name": "lip_l", "triangle": [10, 11, 40], "barycentric": [0.2, 0.3, 0.5] } ] }
//! { "schema": "capture-solver/face/v1", "name": "head",
//!   "markers": [ { "name": "forehead", "stabilising": true }, { "name": "lip_l" } ],
//!   "table": { "shapes": ["jaw_open"], "neutral_m": [[0, 0.1, 0.09], [0.02, -0.03, 0.08]],
//!              "delta_m": [ [[0, 0, 0], [0, -0.01, 0]] ] } }
//! ```
//! Positions are metres in the head's frame (the GLB mesh's own frame).

use std::fmt::Write as _;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::gltf_face::MorphMesh;
use super::IoError;
use crate::face::{FaceFrame, FaceModel};

/// Schema tag of `face.json`.
pub const FACE_SCHEMA: &str = "capture-solver/face/v1";

/// One marker of `face.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceMarkerSpec {
    /// The marker's name, as the take names it.
    pub name: String,
    /// Moved by no shape (forehead, temples, nose bridge): used to remove the head's motion.
    #[serde(default)]
    pub stabilising: bool,
    /// The mesh vertex the marker sits on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vertex: Option<u32>,
    /// A triangle's three vertices, with `barycentric`, instead of `vertex`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub triangle: Option<[u32; 3]>,
    /// Barycentric weights on `triangle` (summing to 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub barycentric: Option<[f64; 3]>,
}

/// `table` of `face.json`: marker displacements per shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapeTable {
    /// Shape names.
    pub shapes: Vec<String>,
    /// Each marker at the neutral face, metres.
    pub neutral_m: Vec<[f64; 3]>,
    /// Per shape, each marker's displacement at full weight, metres.
    pub delta_m: Vec<Vec<[f64; 3]>>,
}

/// `face.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceSpec {
    /// Always [`FACE_SCHEMA`].
    pub schema: String,
    /// The face's name.
    pub name: String,
    /// The head GLB with morph targets, relative to face.json (absent with `table`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head_glb: Option<String>,
    /// The mesh's name in the GLB (the first mesh with morph targets when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<String>,
    /// The mesh's primitive holding the face.
    #[serde(default)]
    pub primitive: usize,
    /// The markers.
    pub markers: Vec<FaceMarkerSpec>,
    /// Displacements per shape, instead of a GLB.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table: Option<ShapeTable>,
}

/// Shape names, neutral positions and displacements of a model being built.
type ModelParts = (Vec<String>, Vec<DVec3>, Vec<DVec3>);

/// Shape names and, per row, the frame and its true weights.
pub type TruthRows = (Vec<String>, Vec<(u64, Vec<f64>)>);

fn bad(what: &str, msg: impl Into<String>) -> IoError {
    IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg: msg.into(),
    }
}

impl FaceSpec {
    /// Parses face.json text (`what` names the file); a syntax or field error names its line.
    pub fn from_json(text: &str, what: &str) -> Result<Self, IoError> {
        let spec: Self = serde_json::from_str(text).map_err(|e| IoError::Line {
            what: what.to_owned(),
            line: e.line(),
            msg: format!("not a face model ({FACE_SCHEMA}): {e}"),
        })?;
        if spec.schema != FACE_SCHEMA {
            return Err(bad(
                what,
                format!("schema: expected {FACE_SCHEMA:?}, got {:?}", spec.schema),
            ));
        }
        match (&spec.head_glb, &spec.table) {
            (Some(_), Some(_)) => {
                return Err(bad(what, "give head_glb or table, not both"));
            }
            (None, None) => {
                return Err(bad(
                    what,
                    "no shapes: give head_glb (a GLB with morph targets) or table",
                ));
            }
            _ => {}
        }
        Ok(spec)
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// The model: from `head` (the GLB's mesh, read by the caller from `head_glb`) or from
    /// the table. `what` names face.json in errors.
    pub fn model(&self, head: Option<&MorphMesh>, what: &str) -> Result<FaceModel, IoError> {
        let n = self.markers.len();
        let (shapes, neutral, delta) = match (&self.table, head) {
            (Some(t), _) => {
                if let Some(m) = self
                    .markers
                    .iter()
                    .find(|m| m.vertex.is_some() || m.triangle.is_some())
                {
                    return Err(bad(
                        what,
                        format!(
                            "markers {:?}: a vertex or triangle needs head_glb, not a table",
                            m.name
                        ),
                    ));
                }
                if t.neutral_m.len() != n {
                    return Err(bad(
                        what,
                        format!(
                            "table.neutral_m: {} positions for {n} markers",
                            t.neutral_m.len()
                        ),
                    ));
                }
                if t.delta_m.len() != t.shapes.len() {
                    return Err(bad(
                        what,
                        format!(
                            "table.delta_m: {} rows for {} shapes",
                            t.delta_m.len(),
                            t.shapes.len()
                        ),
                    ));
                }
                let mut delta = Vec::with_capacity(n * t.shapes.len());
                for (s, row) in t.delta_m.iter().enumerate() {
                    if row.len() != n {
                        return Err(bad(
                            what,
                            format!(
                                "table.delta_m[{s}]: {} displacements for {n} markers",
                                row.len()
                            ),
                        ));
                    }
                    delta.extend(row.iter().map(|d| DVec3::from_array(*d)));
                }
                (
                    t.shapes.clone(),
                    t.neutral_m.iter().map(|p| DVec3::from_array(*p)).collect(),
                    delta,
                )
            }
            (None, Some(mesh)) => self.mesh_model(mesh, what)?,
            (None, None) => return Err(bad(what, "head_glb was not read")),
        };
        let model = FaceModel {
            name: self.name.clone(),
            markers: self.markers.iter().map(|m| m.name.clone()).collect(),
            stabilising: self.markers.iter().map(|m| m.stabilising).collect(),
            neutral_in_head_m: neutral,
            shapes,
            delta_m: delta,
        };
        model.validate().map_err(|e| bad(what, e.to_string()))?;
        Ok(model)
    }

    fn mesh_model(&self, mesh: &MorphMesh, what: &str) -> Result<ModelParts, IoError> {
        let vertices = mesh.positions.len();
        // Each marker as (vertex, weight) triples.
        let mut places = Vec::with_capacity(self.markers.len());
        for (i, m) in self.markers.iter().enumerate() {
            let field = format!("markers[{i}] ({})", m.name);
            let check = |v: u32| -> Result<usize, IoError> {
                let v = v as usize;
                if v >= vertices {
                    Err(bad(
                        what,
                        format!(
                            "{field}: vertex {v} is out of range: mesh {:?} has {vertices} vertices",
                            mesh.name
                        ),
                    ))
                } else {
                    Ok(v)
                }
            };
            let place: Vec<(usize, f64)> = match (m.vertex, m.triangle, m.barycentric) {
                (Some(v), None, None) => vec![(check(v)?, 1.0)],
                (None, Some(t), Some(b)) => {
                    let sum: f64 = b.iter().sum();
                    if !(b.iter().all(|x| x.is_finite() && *x >= -1e-9) && (sum - 1.0).abs() < 1e-6)
                    {
                        return Err(bad(
                            what,
                            format!("{field}: barycentric {b:?} must be ≥ 0 and sum to 1"),
                        ));
                    }
                    vec![
                        (check(t[0])?, b[0]),
                        (check(t[1])?, b[1]),
                        (check(t[2])?, b[2]),
                    ]
                }
                _ => {
                    return Err(bad(
                        what,
                        format!("{field}: give either vertex, or triangle with barycentric"),
                    ))
                }
            };
            places.push(place);
        }
        let at = |values: &[[f32; 3]], place: &[(usize, f64)]| -> DVec3 {
            place
                .iter()
                .map(|&(v, w)| {
                    let p = values.get(v).copied().unwrap_or_default();
                    DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) * w
                })
                .sum()
        };
        let neutral = places.iter().map(|p| at(&mesh.positions, p)).collect();
        let mut delta = Vec::with_capacity(places.len() * mesh.targets.len());
        for t in &mesh.targets {
            delta.extend(places.iter().map(|p| at(t, p)));
        }
        Ok((mesh.target_names.clone(), neutral, delta))
    }
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(String::new, |x| format!("{x:.digits$}"))
}

/// `face_weights.csv`: `frame,time_s,<shape>...,marker_rms_mm`, one row per frame (empty
/// cells where the frame has no solve). `first_frame` is the take's first frame number;
/// time counts from it.
pub fn weights_csv(
    model: &FaceModel,
    frames: &[FaceFrame],
    first_frame: u32,
    rate_hz: f64,
) -> String {
    let mut out = format!("frame,time_s,{},marker_rms_mm\n", model.shapes.join(","));
    for (i, f) in frames.iter().enumerate() {
        let _ = write!(
            out,
            "{},{:.6}",
            u64::from(first_frame) + i as u64,
            i as f64 / rate_hz
        );
        for s in 0..model.shapes.len() {
            out.push(',');
            out.push_str(&cell(f.weights.get(s).copied(), 6));
        }
        out.push(',');
        out.push_str(&cell(f.rms_m.map(|r| r * 1e3), 4));
        out.push('\n');
    }
    out
}

/// `face_residuals.csv`: `frame,<marker>_mm...`, each marker's residual after the fit.
pub fn residuals_csv(model: &FaceModel, frames: &[FaceFrame], first_frame: u32) -> String {
    let header: Vec<String> = model.markers.iter().map(|m| format!("{m}_mm")).collect();
    let mut out = format!("frame,{}\n", header.join(","));
    for (i, f) in frames.iter().enumerate() {
        out.push_str(&(u64::from(first_frame) + i as u64).to_string());
        for k in 0..model.markers.len() {
            out.push(',');
            out.push_str(&cell(
                f.residual_m.get(k).copied().flatten().map(|r| r * 1e3),
                4,
            ));
        }
        out.push('\n');
    }
    out
}

/// `truth_face.csv`: `frame,time_s,<shape>...`, the true weights (`weights[frame * shapes + s]`).
pub fn truth_csv(shapes: &[String], weights: &[f64], rate_hz: f64) -> String {
    let mut out = format!("frame,time_s,{}\n", shapes.join(","));
    let s = shapes.len().max(1);
    for (f, row) in weights.chunks(s).enumerate() {
        let _ = write!(out, "{f},{:.6}", f as f64 / rate_hz);
        for w in row {
            let _ = write!(out, ",{w:.9}");
        }
        out.push('\n');
    }
    out
}

/// Reads `truth_face.csv`: shape names and, per row, the frame and its weights.
pub fn read_truth_csv(text: &str, what: &str) -> Result<TruthRows, IoError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((_, header)) = lines.next() else {
        return Err(IoError::Line {
            what: what.to_owned(),
            line: 1,
            msg: "empty file".into(),
        });
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if cols.len() < 3 || cols[0] != "frame" || cols[1] != "time_s" {
        return Err(IoError::Line {
            what: what.to_owned(),
            line: 1,
            msg: "expected the header frame,time_s,<shape>...".into(),
        });
    }
    let shapes: Vec<String> = cols[2..].iter().map(|s| (*s).to_owned()).collect();
    let mut rows = Vec::new();
    for (i, line) in lines {
        let line_no = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != cols.len() {
            return Err(IoError::Line {
                what: what.to_owned(),
                line: line_no,
                msg: format!("{} cells, the header has {}", cells.len(), cols.len()),
            });
        }
        let frame: u64 = cells[0].parse().map_err(|_| IoError::Line {
            what: what.to_owned(),
            line: line_no,
            msg: format!("frame {:?} is not a whole number", cells[0]),
        })?;
        let w = cells[2..]
            .iter()
            .zip(&shapes)
            .map(|(c, s)| {
                c.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| IoError::Line {
                        what: what.to_owned(),
                        line: line_no,
                        msg: format!("{s}: {c:?} is not a number"),
                    })
            })
            .collect::<Result<Vec<f64>, IoError>>()?;
        rows.push((frame, w));
    }
    Ok((shapes, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mesh() -> MorphMesh {
        MorphMesh {
            name: "Head".into(),
            positions: vec![
                [0.0, 0.1, 0.08],
                [0.05, 0.08, 0.06],
                [-0.05, 0.08, 0.06],
                [0.0, -0.03, 0.09],
                [0.02, -0.03, 0.09],
            ],
            target_names: vec!["jaw".into()],
            targets: vec![vec![
                [0.0; 3],
                [0.0; 3],
                [0.0; 3],
                [0.0, -0.01, 0.0],
                [0.0, -0.008, 0.0],
            ]],
            ..MorphMesh::default()
        }
    }

    fn spec_text(last_vertex: u32) -> String {
        format!(
            r#"{{ "schema": "capture-solver/face/v1", "name": "t", "head_glb": "h.glb",
                 "markers": [ {{ "name": "a", "vertex": 0, "stabilising": true }},
                              {{ "name": "b", "vertex": 1, "stabilising": true }},
                              {{ "name": "c", "vertex": 2, "stabilising": true }},
                              {{ "name": "d", "triangle": [3, 4, 0], "barycentric": [0.5, 0.5, 0.0] }},
                              {{ "name": "e", "vertex": {last_vertex} }} ] }}"#
        )
    }

    #[test]
    fn a_marker_map_gives_the_model_at_vertices_and_barycentric_points() {
        let spec = FaceSpec::from_json(&spec_text(4), "face.json").expect("parses");
        let m = spec.model(Some(&mesh()), "face.json").expect("model");
        assert_eq!(m.shapes, ["jaw"]);
        assert!((m.neutral_in_head_m[3] - DVec3::new(0.01, -0.03, 0.09)).length() < 1e-7);
        assert!((m.delta_m[3] - DVec3::new(0.0, -0.009, 0.0)).length() < 1e-7);
    }

    #[test]
    fn a_vertex_out_of_range_is_refused_naming_the_marker() {
        let spec = FaceSpec::from_json(&spec_text(5), "face.json").expect("parses");
        let e = spec
            .model(Some(&mesh()), "face.json")
            .expect_err("out of range")
            .to_string();
        assert!(
            e.contains("face.json") && e.contains("markers[4] (e)") && e.contains("vertex 5"),
            "{e}"
        );
    }

    #[test]
    fn malformed_face_json_names_the_file_and_line() {
        let e = FaceSpec::from_json(
            "{\n \"schema\": \"capture-solver/face/v1\",\n \"nme\": 1 }",
            "f.json",
        )
        .expect_err("unknown field")
        .to_string();
        assert!(
            e.contains("f.json") && e.contains("line 3") && e.contains("nme"),
            "{e}"
        );
        let e = FaceSpec::from_json(
            r#"{ "schema": "capture-solver/face/v1", "name": "t", "markers": [] }"#,
            "f.json",
        )
        .expect_err("no shapes")
        .to_string();
        assert!(e.contains("head_glb") && e.contains("table"), "{e}");
        let e = FaceSpec::from_json(
            r#"{ "schema": "x", "name": "t", "markers": [], "head_glb": "h.glb" }"#,
            "f.json",
        )
        .expect_err("schema")
        .to_string();
        assert!(e.contains("schema"), "{e}");
    }

    #[test]
    fn a_table_model_reads_and_checks_its_lengths() {
        let text = r#"{ "schema": "capture-solver/face/v1", "name": "t",
            "markers": [ { "name": "a", "stabilising": true }, { "name": "b", "stabilising": true },
                         { "name": "c", "stabilising": true }, { "name": "d" } ],
            "table": { "shapes": ["jaw"],
                       "neutral_m": [[0, 0.1, 0.08], [0.05, 0.08, 0.06], [-0.05, 0.08, 0.06], [0, -0.03, 0.09]],
                       "delta_m": [[[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, -0.01, 0]]] } }"#;
        let spec = FaceSpec::from_json(text, "f.json").expect("parses");
        let m = spec.model(None, "f.json").expect("model");
        assert_eq!(m.markers.len(), 4);
        let short = text.replace(", [0, -0.01, 0]]]", "]]");
        let spec = FaceSpec::from_json(&short, "f.json").expect("parses");
        let e = spec
            .model(None, "f.json")
            .expect_err("short row")
            .to_string();
        assert!(e.contains("table.delta_m[0]"), "{e}");
    }

    #[test]
    fn truth_csv_reads_back() {
        let shapes = vec!["a".to_owned(), "b".to_owned()];
        let text = truth_csv(&shapes, &[0.1, 0.2, 0.3, 0.4], 120.0);
        let (s, rows) = read_truth_csv(&text, "t.csv").expect("reads");
        assert_eq!(s, shapes);
        assert_eq!(rows[1], (1, vec![0.3, 0.4]));
        let e = read_truth_csv("frame,time_s,a\n0,0,x\n", "t.csv")
            .expect_err("nan")
            .to_string();
        assert!(e.contains("line 2") && e.contains('a'), "{e}");
    }
}
