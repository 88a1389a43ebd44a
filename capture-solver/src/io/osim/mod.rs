//! OpenSim 4.x: models (`.osim`, [`read_osim`]), inverse-kinematics setups
//! (`Setup_IK.xml`, [`setup`]) and the files OpenSim's IK tool writes (`_ik.mot`,
//! `_ik_marker_errors.sto`, [`setup::write_ik_mot`], [`setup::write_marker_errors_sto`]), and
//! scale setups (`Setup_Scale.xml`, [`scale`]).
//!
//! A model becomes a [`Skeleton`] whose root is a segment `ground` fixed to our world
//! (OpenSim's Y-up ground turned Z-up in [`crate::io::axes`]) and whose other segments are
//! the model's bodies, each joined to its parent body by a [`JointKind::Spatial`] joint:
//! `CustomJoint` with its `SpatialTransform` (every transform axis a function of at most one
//! coordinate: `Constant`, `LinearFunction`, `PolynomialFunction`, `SimmSpline`,
//! `NaturalCubicSpline`, `MultiplierFunction`), and `PinJoint` (rotation about Z of the joint
//! frame), `SliderJoint` (translation along X), `UniversalJoint` (X then Y), `BallJoint` and
//! `GimbalJoint` (body-fixed X, Y, Z), `PlanarJoint` (Z; X, Y), `FreeJoint` (body-fixed X, Y, Z;
//! X, Y, Z in the parent frame) and `WeldJoint`, written as the same transform. Joint frames
//! are the joint's `PhysicalOffsetFrame`s (translation, body-fixed XYZ orientation), chained
//! to their body. A locked coordinate is held at its default value (a limit `[v, v]`), a
//! clamped one within its range; others are free. A coordinate is rotational when it drives a
//! rotation axis, translational otherwise (as OpenSim's `Coordinate::getMotionType`).
//!
//! Only kinematics is read. Whatever else the file holds (forces, constraints, wrapping,
//! inertia, geometry, …) is named in [`OsimModel::warnings`], one line per kind of element
//! with a count, never dropped silently. What the kinematics cannot represent — an unknown
//! joint type, a transform axis of two coordinates, an unknown function, a `reverse` joint —
//! is an error naming the element and its line.

pub mod scale;
pub mod setup;

use std::collections::BTreeMap;
use std::path::Path;

use glam::{DQuat, DVec3};
use roxmltree::Node;

use super::IoError;
use crate::io::axes::zup_from_yup;
use crate::skeleton::spatial::{
    Frame, Function, SpatialCoordinate, SpatialJoint, SplineKind, TransformAxis,
};
use crate::skeleton::{Joint, JointKind, Limit, Skeleton, SkeletonFile};

/// Name of the root segment standing for OpenSim's ground.
pub const GROUND: &str = "ground";

/// A coordinate of an OpenSim model.
#[derive(Debug, Clone, PartialEq)]
pub struct OsimCoordinate {
    /// OpenSim's name (`knee_angle_r`).
    pub name: String,
    /// The joint that owns it.
    pub joint: String,
    /// Its index in the skeleton's coordinate vector.
    pub dof: usize,
    /// `default_value` (radians or metres).
    pub default_value: f64,
    /// `range` (min, max).
    pub range: (f64, f64),
    /// `clamped`: the range bounds the solve.
    pub clamped: bool,
    /// `locked`: held at the default value.
    pub locked: bool,
    /// An angle (degrees in `.mot`) rather than a length.
    pub rotational: bool,
}

/// An imported model.
#[derive(Debug, Clone)]
pub struct OsimModel {
    /// The `Model` element's name.
    pub name: String,
    /// The kinematic tree (root `ground`), with every marker of the `MarkerSet` (weight 1).
    pub skeleton: Skeleton,
    /// The coordinates in the model's order (joints in `JointSet` order, each joint's
    /// coordinates in order) — the column order of OpenSim's `.mot` files.
    pub coordinates: Vec<OsimCoordinate>,
    /// What was read but not used, one line per kind of element.
    pub warnings: Vec<String>,
}

impl OsimModel {
    /// The coordinate called `name`.
    pub fn coordinate(&self, name: &str) -> Option<&OsimCoordinate> {
        self.coordinates.iter().find(|c| c.name == name)
    }

    /// The skeleton's coordinate vector at the model's default values.
    pub fn default_coordinates(&self) -> Vec<f64> {
        let mut q = vec![0.0; self.skeleton.dof_count()];
        for c in &self.coordinates {
            if let Some(v) = q.get_mut(c.dof) {
                *v = c.default_value;
            }
        }
        q
    }
}

/// Reads an `.osim` file.
pub fn read_osim(path: &Path) -> Result<OsimModel, IoError> {
    let text = super::read_text(path)?;
    parse_osim(&text, &path.display().to_string())
}

/// An error at a node: `what: line N: msg`.
pub(crate) fn node_error(what: &str, node: Node, msg: impl Into<String>) -> IoError {
    let pos = node.document().text_pos_at(node.range().start);
    IoError::Line {
        what: what.to_owned(),
        line: pos.row as usize,
        msg: msg.into(),
    }
}

/// The XML document, or an error with the parser's line.
pub(crate) fn parse_xml<'a>(text: &'a str, what: &str) -> Result<roxmltree::Document<'a>, IoError> {
    roxmltree::Document::parse(text).map_err(|e| IoError::Line {
        what: what.to_owned(),
        line: e.pos().row as usize,
        msg: format!("malformed XML: {e}"),
    })
}

pub(crate) fn child<'a, 'i>(node: Node<'a, 'i>, name: &str) -> Option<Node<'a, 'i>> {
    node.children().find(|c| c.has_tag_name(name))
}

pub(crate) fn elements<'a, 'i>(node: Node<'a, 'i>) -> impl Iterator<Item = Node<'a, 'i>> {
    node.children().filter(Node::is_element)
}

pub(crate) fn text_of<'a>(node: Node<'a, '_>) -> &'a str {
    node.text().unwrap_or("").trim()
}

pub(crate) fn child_text<'a>(node: Node<'a, '_>, name: &str) -> Option<&'a str> {
    child(node, name).map(text_of)
}

pub(crate) fn numbers(what: &str, node: Node) -> Result<Vec<f64>, IoError> {
    text_of(node)
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>().map_err(|_| {
                node_error(
                    what,
                    node,
                    format!("<{}>: {t:?} is not a number", node.tag_name().name()),
                )
            })
        })
        .collect()
}

pub(crate) fn number_n<const N: usize>(what: &str, node: Node) -> Result<[f64; N], IoError> {
    let v = numbers(what, node)?;
    v.as_slice().try_into().map_err(|_| {
        node_error(
            what,
            node,
            format!(
                "<{}>: expected {N} numbers, got {}",
                node.tag_name().name(),
                v.len()
            ),
        )
    })
}

pub(crate) fn child_number(what: &str, node: Node, name: &str) -> Result<Option<f64>, IoError> {
    child(node, name)
        .map(|c| number_n::<1>(what, c).map(|[v]| v))
        .transpose()
}

pub(crate) fn child_bool(what: &str, node: Node, name: &str) -> Result<Option<bool>, IoError> {
    let Some(c) = child(node, name) else {
        return Ok(None);
    };
    match text_of(c).to_ascii_lowercase().as_str() {
        "true" | "1" => Ok(Some(true)),
        "false" | "0" => Ok(Some(false)),
        other => Err(node_error(
            what,
            c,
            format!("<{name}>: expected true or false, got {other:?}"),
        )),
    }
}

fn vec3_of(what: &str, node: Node) -> Result<DVec3, IoError> {
    Ok(DVec3::from_array(number_n::<3>(what, node)?))
}

/// Body-fixed X-Y-Z Euler angles (OpenSim's frame `orientation`).
fn rotation_xyz(o: DVec3) -> DQuat {
    DQuat::from_rotation_x(o.x) * DQuat::from_rotation_y(o.y) * DQuat::from_rotation_z(o.z)
}

/// Counts of elements read but not used, reported as warnings.
#[derive(Default)]
struct Ignored(BTreeMap<String, usize>);

impl Ignored {
    fn add(&mut self, what: String) {
        *self.0.entry(what).or_default() += 1;
    }

    fn lines(self) -> Vec<String> {
        self.0
            .into_iter()
            .map(|(k, n)| {
                if n > 1 {
                    format!("not used: {k} ({n}×)")
                } else {
                    format!("not used: {k}")
                }
            })
            .collect()
    }
}

/// Parses `.osim` text. `what` names the file in errors.
pub fn parse_osim(text: &str, what: &str) -> Result<OsimModel, IoError> {
    let doc = parse_xml(text, what)?;
    let root = doc.root_element();
    if !root.has_tag_name("OpenSimDocument") {
        return Err(node_error(
            what,
            root,
            format!(
                "expected <OpenSimDocument>, found <{}>",
                root.tag_name().name()
            ),
        ));
    }
    let version: u32 = root
        .attribute("Version")
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0);
    let model = child(root, "Model")
        .ok_or_else(|| node_error(what, root, "no <Model> element in <OpenSimDocument>"))?;
    if version < 30500 {
        return Err(node_error(
            what,
            root,
            format!(
                "document version {version}: only OpenSim 4.x models (Version ≥ 30500, joints in \
                 a <JointSet>) are read; open and save the model in OpenSim 4 to convert it"
            ),
        ));
    }
    let mut ignored = Ignored::default();
    let mut bodies: Vec<String> = Vec::new();
    let mut joint_set = None;
    let mut marker_set = None;
    for e in elements(model) {
        let name = e.tag_name().name();
        match name {
            "BodySet" => {
                for b in set_objects(e) {
                    if b.has_tag_name("Body") {
                        let n = b.attribute("name").unwrap_or("").to_owned();
                        if n.is_empty() || n == GROUND || bodies.contains(&n) {
                            return Err(node_error(
                                what,
                                b,
                                format!("body name {n:?} is empty, reserved or repeated"),
                            ));
                        }
                        bodies.push(n);
                        for p in elements(b) {
                            let pn = p.tag_name().name();
                            if !matches!(pn, "mass" | "mass_center" | "inertia") {
                                ignored.add(format!("<Body>/<{pn}>"));
                            }
                        }
                    } else {
                        ignored.add(format!("<BodySet>/<{}>", b.tag_name().name()));
                    }
                }
            }
            "JointSet" => joint_set = Some(e),
            "MarkerSet" => marker_set = Some(e),
            // Metadata and dynamics-only settings with no kinematic effect.
            "credits" | "publications" | "gravity" | "force_units" | "defaults" => {}
            "Ground" => {
                for p in elements(e) {
                    ignored.add(format!("<Ground>/<{}>", p.tag_name().name()));
                }
            }
            "length_units" => {
                let u = text_of(e);
                if !u.is_empty() && u != "meters" && u != "m" {
                    return Err(node_error(
                        what,
                        e,
                        format!("length_units {u:?}: only meters are supported"),
                    ));
                }
            }
            _ => {
                let objects = set_objects(e).count();
                let empty_set = (child(e, "objects").is_some() && objects == 0)
                    || (name.ends_with("Set") && elements(e).next().is_none());
                if objects > 0 {
                    ignored.add(format!("<{name}> with {objects} objects"));
                } else if !empty_set {
                    ignored.add(format!("<{name}>"));
                }
            }
        }
    }
    let Some(joint_set) = joint_set else {
        return Err(node_error(
            what,
            model,
            "no <JointSet>: a model needs joints",
        ));
    };

    let mut segments = vec![crate::skeleton::model::SegmentSpec {
        name: GROUND.to_owned(),
        parent: None,
        joint: Joint {
            kind: JointKind::Spatial(Box::new(SpatialJoint {
                parent_from_frame: Frame {
                    rotation: DQuat::from_mat3(&zup_from_yup()),
                    translation_m: DVec3::ZERO,
                },
                child_from_frame: Frame::default(),
                rotations: Vec::new(),
                translations: Vec::new(),
                coordinates: Vec::new(),
            })),
            offset_m: DVec3::ZERO,
            limits: Vec::new(),
        },
        end_site_m: None,
    }];
    // (name, joint, default, range, clamped, locked, rotational) in model order.
    let mut coords: Vec<(OsimCoordinate, String)> = Vec::new();
    let mut joined: Vec<String> = Vec::new();
    for j in set_objects(joint_set) {
        let parsed = parse_joint(what, j, &bodies, &mut ignored)?;
        if joined.contains(&parsed.child) {
            return Err(node_error(
                what,
                j,
                format!(
                    "body {:?} is the child of a second joint (closed loops are not supported)",
                    parsed.child
                ),
            ));
        }
        joined.push(parsed.child.clone());
        for c in &parsed.coordinates {
            if coords.iter().any(|(o, _)| o.name == c.name) {
                return Err(node_error(
                    what,
                    j,
                    format!("coordinate {:?} is defined twice", c.name),
                ));
            }
            coords.push((c.clone(), parsed.child.clone()));
        }
        let limits: Vec<Limit> = parsed
            .coordinates
            .iter()
            .map(|c| {
                if c.locked {
                    Limit {
                        min: c.default_value,
                        max: c.default_value,
                    }
                } else if c.clamped {
                    Limit {
                        min: c.range.0,
                        max: c.range.1,
                    }
                } else {
                    // ±f64::MAX rather than ±∞: skeleton.json (JSON) has no infinity.
                    Limit {
                        min: -f64::MAX,
                        max: f64::MAX,
                    }
                }
            })
            .collect();
        let offset_m = parsed.joint.parent_from_frame.translation_m;
        segments.push(crate::skeleton::model::SegmentSpec {
            name: parsed.child,
            parent: Some(parsed.parent),
            joint: Joint {
                kind: JointKind::Spatial(Box::new(parsed.joint)),
                offset_m,
                limits,
            },
            end_site_m: None,
        });
    }
    if let Some(b) = bodies.iter().find(|b| !joined.contains(b)) {
        return Err(node_error(
            what,
            joint_set,
            format!("body {b:?} has no joint to its parent"),
        ));
    }
    let mut markers = Vec::new();
    if let Some(ms) = marker_set {
        for m in set_objects(ms) {
            if !m.has_tag_name("Marker") {
                ignored.add(format!("<MarkerSet>/<{}>", m.tag_name().name()));
                continue;
            }
            let name = m.attribute("name").unwrap_or("").to_owned();
            let frame = child_text(m, "socket_parent_frame")
                .or_else(|| child_text(m, "body"))
                .unwrap_or("");
            let body = frame.rsplit('/').next().unwrap_or("");
            if body == GROUND {
                ignored.add("<Marker> on ground".to_owned());
                continue;
            }
            if !bodies.iter().any(|b| b == body) {
                return Err(node_error(
                    what,
                    m,
                    format!("marker {name:?} is on {frame:?}, which is not a body of the model"),
                ));
            }
            let location = match child(m, "location") {
                Some(l) => vec3_of(what, l)?,
                None => DVec3::ZERO,
            };
            for p in elements(m) {
                let pn = p.tag_name().name();
                if !matches!(pn, "socket_parent_frame" | "body" | "location" | "fixed") {
                    ignored.add(format!("<Marker>/<{pn}>"));
                }
            }
            markers.push(crate::skeleton::model::MarkerSpec {
                name,
                segment: body.to_owned(),
                segment_from_marker_m: location,
                weight: 1.0,
            });
        }
    }
    let file = SkeletonFile {
        schema: crate::skeleton::model::SKELETON_SCHEMA.to_owned(),
        segments,
        markers,
    };
    let skeleton = Skeleton::new(&file).map_err(|e| IoError::Line {
        what: what.to_owned(),
        line: doc.text_pos_at(model.range().start).row as usize,
        msg: e.to_string(),
    })?;
    let coordinates = coords
        .into_iter()
        .map(|(mut c, body)| {
            let seg = skeleton.segment(&body).unwrap_or(0);
            let k = match &skeleton.segments[seg].joint.kind {
                JointKind::Spatial(j) => j.coordinates.iter().position(|x| x.name == c.name),
                _ => None,
            };
            c.dof = skeleton.segments[seg].dof_start + k.unwrap_or(0);
            c
        })
        .collect();
    Ok(OsimModel {
        name: model.attribute("name").unwrap_or("").to_owned(),
        skeleton,
        coordinates,
        warnings: ignored.lines(),
    })
}

/// The `<objects>` children of a set (empty when it has none).
pub(crate) fn set_objects<'a, 'i>(set: Node<'a, 'i>) -> impl Iterator<Item = Node<'a, 'i>> {
    child(set, "objects")
        .into_iter()
        .flat_map(|o| o.children().filter(Node::is_element))
}

struct ParsedJoint {
    parent: String,
    child: String,
    joint: SpatialJoint,
    coordinates: Vec<OsimCoordinate>,
}

/// Resolves a frame name or path to `(body, body_from_frame)`: one of the joint's offset
/// frames (chained to its body), a body, or ground.
fn resolve_frame(
    what: &str,
    joint: Node,
    reference: &str,
    frames: &[(String, Node)],
    bodies: &[String],
    depth: usize,
) -> Result<(String, Frame), IoError> {
    let last = reference.trim().rsplit('/').next().unwrap_or("").to_owned();
    if depth > 8 {
        return Err(node_error(
            what,
            joint,
            format!("frame {reference:?}: offset frames chain too deep (a cycle?)"),
        ));
    }
    if let Some((_, f)) = frames.iter().find(|(n, _)| *n == last) {
        let parent = child_text(*f, "socket_parent").unwrap_or("");
        let translation_m = match child(*f, "translation") {
            Some(t) => vec3_of(what, t)?,
            None => DVec3::ZERO,
        };
        let orientation = match child(*f, "orientation") {
            Some(o) => vec3_of(what, o)?,
            None => DVec3::ZERO,
        };
        let (body, body_from_parent) = resolve_frame(what, *f, parent, frames, bodies, depth + 1)?;
        let parent_from_frame = Frame {
            rotation: rotation_xyz(orientation),
            translation_m,
        };
        let composed = body_from_parent.affine() * parent_from_frame.affine();
        return Ok((
            body,
            Frame {
                rotation: body_from_parent.rotation * parent_from_frame.rotation,
                translation_m: composed.translation,
            },
        ));
    }
    if last == GROUND || bodies.contains(&last) {
        return Ok((last, Frame::default()));
    }
    Err(node_error(
        what,
        joint,
        format!("frame {reference:?} is neither an offset frame of the joint nor a body"),
    ))
}

fn linear(slope: f64) -> Function {
    Function::Linear {
        slope,
        intercept: 0.0,
    }
}

fn parse_function(what: &str, node: Node) -> Result<Function, IoError> {
    let name = node.tag_name().name();
    let req = |n: &str| {
        child(node, n).ok_or_else(|| node_error(what, node, format!("<{name}> has no <{n}>")))
    };
    Ok(match name {
        "Constant" => Function::Constant {
            value: child_number(what, node, "value")?.unwrap_or(0.0),
        },
        "LinearFunction" => {
            let c = numbers(what, req("coefficients")?)?;
            let [slope, intercept] = c
                .as_slice()
                .try_into()
                .map_err(|_| node_error(what, node, "<LinearFunction>: expected 2 coefficients"))?;
            Function::Linear { slope, intercept }
        }
        "PolynomialFunction" => Function::Polynomial {
            coefficients: numbers(what, req("coefficients")?)?,
        },
        "SimmSpline" | "NaturalCubicSpline" => {
            let kind = if name == "SimmSpline" {
                SplineKind::Simm
            } else {
                SplineKind::Natural
            };
            let x = numbers(what, req("x")?)?;
            let y = numbers(what, req("y")?)?;
            Function::spline(kind, x, y)
                .map_err(|e| node_error(what, node, format!("<{name}>: {e}")))?
        }
        "MultiplierFunction" => {
            let inner = function_in(what, req("function")?)?;
            Function::Multiplier {
                inner: Box::new(inner),
                scale: child_number(what, node, "scale")?.unwrap_or(1.0),
            }
        }
        other => {
            return Err(node_error(
                what,
                node,
                format!(
                    "unsupported function <{other}> (supported: Constant, LinearFunction, \
                     PolynomialFunction, SimmSpline, NaturalCubicSpline, MultiplierFunction)"
                ),
            ))
        }
    })
}

/// The function element inside `node` (directly, or inside a `<function>` wrapper).
fn function_in(what: &str, node: Node) -> Result<Function, IoError> {
    let f = elements(node)
        .next()
        .ok_or_else(|| node_error(what, node, "no function element"))?;
    if f.has_tag_name("function") {
        return function_in(what, f);
    }
    parse_function(what, f)
}

fn parse_joint(
    what: &str,
    j: Node,
    bodies: &[String],
    ignored: &mut Ignored,
) -> Result<ParsedJoint, IoError> {
    let kind = j.tag_name().name();
    let name = j.attribute("name").unwrap_or("").to_owned();
    let frames: Vec<(String, Node)> = child(j, "frames")
        .into_iter()
        .flat_map(elements)
        .map(|f| (f.attribute("name").unwrap_or("").to_owned(), f))
        .collect();
    for (_, f) in &frames {
        let fname = f.tag_name().name();
        if fname != "PhysicalOffsetFrame" {
            return Err(node_error(
                what,
                *f,
                format!("joint {name:?}: unsupported frame <{fname}> (PhysicalOffsetFrame only)"),
            ));
        }
        for p in elements(*f) {
            let pn = p.tag_name().name();
            if !matches!(pn, "socket_parent" | "translation" | "orientation") {
                ignored.add(format!("<PhysicalOffsetFrame>/<{pn}>"));
            }
        }
    }
    let parent_ref = child_text(j, "socket_parent_frame").ok_or_else(|| {
        node_error(
            what,
            j,
            format!("joint {name:?} has no <socket_parent_frame>"),
        )
    })?;
    let child_ref = child_text(j, "socket_child_frame").ok_or_else(|| {
        node_error(
            what,
            j,
            format!("joint {name:?} has no <socket_child_frame>"),
        )
    })?;
    let (parent, parent_from_frame) = resolve_frame(what, j, parent_ref, &frames, bodies, 0)?;
    let (child_body, child_from_frame) = resolve_frame(what, j, child_ref, &frames, bodies, 0)?;
    if child_body == GROUND {
        return Err(node_error(
            what,
            j,
            format!("joint {name:?} has ground as its child"),
        ));
    }
    if child_bool(what, j, "reverse")?.unwrap_or(false) {
        return Err(node_error(
            what,
            j,
            format!("joint {name:?} is reversed (<reverse>true</reverse>): not supported"),
        ));
    }
    let mut coordinates = Vec::new();
    let mut specs: Vec<SpatialCoordinate> = Vec::new();
    for c in child(j, "coordinates").into_iter().flat_map(elements) {
        if !c.has_tag_name("Coordinate") {
            ignored.add(format!("<coordinates>/<{}>", c.tag_name().name()));
            continue;
        }
        let cname = c.attribute("name").unwrap_or("").to_owned();
        let range = match child(c, "range") {
            Some(r) => {
                let [a, b] = number_n::<2>(what, r)?;
                (a.min(b), a.max(b))
            }
            None => (f64::NEG_INFINITY, f64::INFINITY),
        };
        let default_value = child_number(what, c, "default_value")?.unwrap_or(0.0);
        if child_bool(what, c, "prescribed")?.unwrap_or(false) {
            ignored.add("<Coordinate> prescribed (solved as free)".to_owned());
        }
        for p in elements(c) {
            let pn = p.tag_name().name();
            if !matches!(
                pn,
                "default_value"
                    | "default_speed_value"
                    | "range"
                    | "clamped"
                    | "locked"
                    | "prescribed_function"
                    | "prescribed"
                    | "is_free_to_satisfy_constraints"
                    | "motion_type"
            ) {
                ignored.add(format!("<Coordinate>/<{pn}>"));
            }
        }
        coordinates.push(OsimCoordinate {
            name: cname.clone(),
            joint: name.clone(),
            dof: 0,
            default_value,
            range,
            clamped: child_bool(what, c, "clamped")?.unwrap_or(false),
            locked: child_bool(what, c, "locked")?.unwrap_or(false),
            rotational: true,
        });
        specs.push(SpatialCoordinate {
            name: cname,
            rotational: true,
        });
    }
    let n = coordinates.len();
    let axis = |v: DVec3, k: usize| TransformAxis {
        axis: v,
        coordinate: Some(k),
        function: linear(1.0),
    };
    let expect = |count: usize| -> Result<(), IoError> {
        if n == count {
            Ok(())
        } else {
            Err(node_error(
                what,
                j,
                format!("<{kind}> {name:?} has {n} coordinates, expected {count}"),
            ))
        }
    };
    let (rotations, translations) = match kind {
        "CustomJoint" => custom_axes(what, j, &specs)?,
        "PinJoint" => {
            expect(1)?;
            (vec![axis(DVec3::Z, 0)], Vec::new())
        }
        "SliderJoint" => {
            expect(1)?;
            (Vec::new(), vec![axis(DVec3::X, 0)])
        }
        "UniversalJoint" => {
            expect(2)?;
            (vec![axis(DVec3::X, 0), axis(DVec3::Y, 1)], Vec::new())
        }
        "BallJoint" | "GimbalJoint" => {
            expect(3)?;
            (
                vec![axis(DVec3::X, 0), axis(DVec3::Y, 1), axis(DVec3::Z, 2)],
                Vec::new(),
            )
        }
        "PlanarJoint" => {
            expect(3)?;
            (
                vec![axis(DVec3::Z, 0)],
                vec![axis(DVec3::X, 1), axis(DVec3::Y, 2)],
            )
        }
        "FreeJoint" => {
            expect(6)?;
            (
                vec![axis(DVec3::X, 0), axis(DVec3::Y, 1), axis(DVec3::Z, 2)],
                vec![axis(DVec3::X, 3), axis(DVec3::Y, 4), axis(DVec3::Z, 5)],
            )
        }
        "WeldJoint" => {
            expect(0)?;
            (Vec::new(), Vec::new())
        }
        other => {
            return Err(node_error(
                what,
                j,
                format!(
                    "unsupported joint type <{other}> ({name:?}; supported: CustomJoint, \
                     PinJoint, SliderJoint, UniversalJoint, BallJoint, GimbalJoint, PlanarJoint, \
                     FreeJoint, WeldJoint)"
                ),
            ))
        }
    };
    // Rotational when it drives a rotation axis.
    for (k, (c, s)) in coordinates.iter_mut().zip(specs.iter_mut()).enumerate() {
        let rot = rotations.iter().any(|a| a.coordinate == Some(k));
        let trans = translations.iter().any(|a| a.coordinate == Some(k));
        c.rotational = rot || !trans;
        s.rotational = c.rotational;
    }
    for p in elements(j) {
        let pn = p.tag_name().name();
        if !matches!(
            pn,
            "socket_parent_frame"
                | "socket_child_frame"
                | "coordinates"
                | "frames"
                | "SpatialTransform"
                | "reverse"
        ) {
            ignored.add(format!("<{kind}>/<{pn}>"));
        }
    }
    Ok(ParsedJoint {
        parent,
        child: child_body,
        joint: SpatialJoint {
            parent_from_frame,
            child_from_frame,
            rotations,
            translations,
            coordinates: specs,
        },
        coordinates,
    })
}

type Axes = (Vec<TransformAxis>, Vec<TransformAxis>);

fn custom_axes(what: &str, j: Node, coords: &[SpatialCoordinate]) -> Result<Axes, IoError> {
    let st = child(j, "SpatialTransform")
        .ok_or_else(|| node_error(what, j, "<CustomJoint> has no <SpatialTransform>"))?;
    let mut rotations = Vec::new();
    let mut translations = Vec::new();
    for ta in elements(st) {
        if !ta.has_tag_name("TransformAxis") {
            return Err(node_error(
                what,
                ta,
                format!(
                    "unexpected <{}> in <SpatialTransform>",
                    ta.tag_name().name()
                ),
            ));
        }
        let axis_name = ta.attribute("name").unwrap_or("");
        let names: Vec<&str> = child_text(ta, "coordinates")
            .unwrap_or("")
            .split_whitespace()
            .collect();
        let coordinate = match names.as_slice() {
            [] => None,
            [c] => Some(coords.iter().position(|x| x.name == *c).ok_or_else(|| {
                node_error(
                    what,
                    ta,
                    format!("transform axis {axis_name:?} names coordinate {c:?}, not one of the joint's"),
                )
            })?),
            _ => {
                return Err(node_error(
                    what,
                    ta,
                    format!(
                        "transform axis {axis_name:?} depends on {} coordinates; only one is supported",
                        names.len()
                    ),
                ))
            }
        };
        let raw = match child(ta, "axis") {
            Some(a) => vec3_of(what, a)?,
            None => return Err(node_error(what, ta, "<TransformAxis> has no <axis>")),
        };
        let Some(axis) = raw.try_normalize() else {
            return Err(node_error(what, ta, format!("zero axis in {axis_name:?}")));
        };
        // The function: the one element besides <coordinates> and <axis> (an unknown one
        // is an error, never a silent default).
        let mut rest =
            elements(ta).filter(|c| !c.has_tag_name("coordinates") && !c.has_tag_name("axis"));
        let function = match (rest.next(), rest.next()) {
            (None, _) if coordinate.is_some() => linear(1.0),
            (None, _) => Function::Constant { value: 0.0 },
            (Some(f), None) if f.has_tag_name("function") => function_in(what, f)?,
            (Some(f), None) => parse_function(what, f)?,
            (Some(_), Some(extra)) => {
                return Err(node_error(
                    what,
                    extra,
                    format!(
                        "transform axis {axis_name:?}: unexpected <{}> besides its function",
                        extra.tag_name().name()
                    ),
                ))
            }
        };
        let t = TransformAxis {
            axis,
            coordinate,
            function,
        };
        if axis_name.starts_with("rotation") {
            rotations.push(t);
        } else if axis_name.starts_with("translation") {
            translations.push(t);
        } else {
            return Err(node_error(
                what,
                ta,
                format!("transform axis {axis_name:?}: expected rotation1-3 or translation1-3"),
            ));
        }
    }
    Ok((rotations, translations))
}

#[cfg(test)]
mod tests;
