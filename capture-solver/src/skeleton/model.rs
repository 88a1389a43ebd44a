//! The skeleton model: a tree of segments joined by joints, a marker set, and the
//! `skeleton.json` file that stores them.
//!
//! A joint maps its coordinates `q` to `parent_from_child` and, per coordinate, to a twist
//! `(ω, v)` in the parent frame with `∂p/∂q_k = ω_k × (p − t(q)) + v_k` for any point `p`
//! moving with the child (parent coordinates, `t(q)` the child origin). Forward kinematics
//! and the IK solver use only these two functions ([`JointModel`]), so a joint of another
//! family (OpenSim's custom joint with its own axes and coordinate-dependent translations)
//! is a new [`JointKind`] variant and nothing else.

use glam::{DAffine3, DMat3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use super::spatial::SpatialJoint;
use super::SkeletonError;

/// Schema tag of `skeleton.json`.
pub const SKELETON_SCHEMA: &str = "capture-solver/skeleton/v1";

/// Shortest allowed distance between a joint and its parent's origin, metres.
pub const MIN_SEGMENT_LENGTH_M: f64 = 1e-4;
/// Longest plausible joint offset, end site or marker offset, metres: no body segment (nor a
/// marker on one) is 10 m long; a larger value is a file in millimetres or a corrupt number.
pub const MAX_OFFSET_M: f64 = 10.0;

/// A per-coordinate twist in the parent frame: angular part `omega` and linear part `v`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Angular velocity per unit coordinate (rad per unit).
    pub omega: DVec3,
    /// Linear velocity of the child origin per unit coordinate.
    pub v: DVec3,
}

/// What the solver needs from a joint.
pub trait JointModel {
    /// Number of coordinates.
    fn dof_count(&self) -> usize;
    /// `parent_from_child` at coordinates `q` (`q.len() == dof_count()`).
    fn parent_from_child(&self, q: &[f64]) -> DAffine3;
    /// The twist of each coordinate at `q`, in the parent frame, about the child origin.
    fn dof_twists(&self, q: &[f64], out: &mut [Twist]);
}

/// The kinds of joint, with their axes in the parent frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JointKind {
    /// Six coordinates: translation `(x, y, z)` in the parent frame, then a rotation vector
    /// `(rx, ry, rz)` (axis × angle, exponential map) — no gimbal lock.
    Free,
    /// Three coordinates: a rotation vector (exponential map) in the parent frame.
    Ball,
    /// Two coordinates: `R = R(axes[0], q0) · R(axes[1], q1)`.
    Universal {
        /// The two unit axes, parent frame (the second one is carried by the first).
        axes: [DVec3; 2],
    },
    /// One coordinate: a rotation about `axis`.
    Hinge {
        /// Unit axis, parent frame.
        axis: DVec3,
    },
    /// One coordinate: a translation along `axis`, metres.
    Slider {
        /// Unit axis, parent frame.
        axis: DVec3,
    },
    /// No coordinates.
    Fixed,
    /// A spatial transform of any number of coordinates (OpenSim's joints, see
    /// [`super::spatial`]); `Joint::offset_m` then repeats the translation of its parent
    /// frame and is not used by the kinematics.
    Spatial(Box<SpatialJoint>),
}

/// A bound on one coordinate (radians for rotations, metres for translations).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limit {
    /// Lower bound.
    pub min: f64,
    /// Upper bound.
    pub max: f64,
}

/// A joint: its kind, where it sits on the parent, and optional limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Joint {
    /// Kind and axes.
    #[serde(flatten)]
    pub kind: JointKind,
    /// The joint centre in the parent's frame (translation of `parent_from_child` at q = 0).
    pub offset_m: DVec3,
    /// One limit per coordinate, or empty for none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub limits: Vec<Limit>,
}

/// Rotation by a rotation vector (exponential map).
pub fn quat_from_rotvec(r: DVec3) -> DQuat {
    let angle = r.length();
    if angle < 1e-300 {
        return DQuat::IDENTITY;
    }
    DQuat::from_axis_angle(r / angle, angle)
}

/// The rotation vector of a rotation, angle in `[0, π]` (logarithm map).
pub fn rotvec_from_quat(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let s = DVec3::new(q.x, q.y, q.z);
    let sin_half = s.length();
    if sin_half < 1e-300 {
        return DVec3::ZERO;
    }
    let angle = 2.0 * f64::atan2(sin_half, q.w);
    s * (angle / sin_half)
}

/// Left Jacobian of SO(3): `d exp(r) = [J(r) dr]× exp(r)`.
fn left_jacobian(r: DVec3) -> DMat3 {
    let theta2 = r.length_squared();
    let k = skew(r);
    let k2 = k * k;
    let (a, b) = if theta2 < 1e-8 {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        let theta = theta2.sqrt();
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    DMat3::IDENTITY + k * a + k2 * b
}

fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    )
}

fn vec3(q: &[f64], start: usize) -> DVec3 {
    DVec3::new(
        q.get(start).copied().unwrap_or(0.0),
        q.get(start + 1).copied().unwrap_or(0.0),
        q.get(start + 2).copied().unwrap_or(0.0),
    )
}

/// Signed angle of the twist of `q` about unit `axis` (swing–twist decomposition).
pub fn twist_angle(q: DQuat, axis: DVec3) -> f64 {
    let p = DVec3::new(q.x, q.y, q.z).dot(axis);
    let mut a = 2.0 * f64::atan2(p, q.w);
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

impl JointKind {
    /// Number of coordinates.
    pub fn dof_count(&self) -> usize {
        match self {
            Self::Free => 6,
            Self::Ball => 3,
            Self::Universal { .. } => 2,
            Self::Hinge { .. } | Self::Slider { .. } => 1,
            Self::Fixed => 0,
            Self::Spatial(j) => j.dof_count(),
        }
    }

    /// Whether coordinate `k` is an angle (radians) rather than a length.
    pub fn is_rotation(&self, k: usize) -> bool {
        match self {
            Self::Free => k >= 3,
            Self::Ball | Self::Universal { .. } | Self::Hinge { .. } => true,
            Self::Slider { .. } | Self::Fixed => false,
            Self::Spatial(j) => j.coordinates.get(k).is_some_and(|c| c.rotational),
        }
    }

    /// Short name for the coordinate `k` (`rx`, `q0`, …).
    pub fn dof_name(&self, k: usize) -> &'static str {
        match self {
            Self::Free => ["tx", "ty", "tz", "rx", "ry", "rz"]
                .get(k)
                .copied()
                .unwrap_or("?"),
            Self::Ball => ["rx", "ry", "rz"].get(k).copied().unwrap_or("?"),
            Self::Universal { .. } => ["q0", "q1"].get(k).copied().unwrap_or("?"),
            Self::Hinge { .. } => "angle",
            Self::Slider { .. } => "distance",
            Self::Fixed => "?",
            Self::Spatial(_) => "q",
        }
    }

    /// The rotational coordinates closest to a local rotation `parent_from_child` (exact when
    /// the rotation is of the joint's form). Translational coordinates come out as 0 (free
    /// joints get their rotation part only).
    pub fn coordinates_from_rotation(&self, rotation: DQuat) -> Vec<f64> {
        match self {
            Self::Free => {
                let r = rotvec_from_quat(rotation);
                vec![0.0, 0.0, 0.0, r.x, r.y, r.z]
            }
            Self::Ball => rotvec_from_quat(rotation).to_array().to_vec(),
            Self::Hinge { axis } => vec![twist_angle(rotation, *axis)],
            Self::Universal { axes } => {
                let [a0, a1] = *axes;
                // R a1 = R(a0, q0) a1, so q0 turns a1 into R a1 about a0.
                let target = rotation * a1;
                let u = (a1 - a0 * a1.dot(a0)).normalize_or_zero();
                let w = (target - a0 * target.dot(a0)).normalize_or_zero();
                let q0 = f64::atan2(a0.dot(u.cross(w)), u.dot(w));
                let rest = DQuat::from_axis_angle(a0, q0).inverse() * rotation;
                vec![q0, twist_angle(rest, a1)]
            }
            Self::Slider { .. } => vec![0.0],
            Self::Fixed => Vec::new(),
            Self::Spatial(j) => {
                let target = DAffine3::from_rotation_translation(rotation, DVec3::ZERO);
                j.coordinates_fitting(target, &vec![0.0; j.dof_count()], false)
            }
        }
    }
}

impl JointModel for Joint {
    fn dof_count(&self) -> usize {
        self.kind.dof_count()
    }

    fn parent_from_child(&self, q: &[f64]) -> DAffine3 {
        let at = |k: usize| q.get(k).copied().unwrap_or(0.0);
        match &self.kind {
            JointKind::Free => DAffine3::from_rotation_translation(
                quat_from_rotvec(vec3(q, 3)),
                self.offset_m + vec3(q, 0),
            ),
            JointKind::Ball => {
                DAffine3::from_rotation_translation(quat_from_rotvec(vec3(q, 0)), self.offset_m)
            }
            JointKind::Universal { axes } => DAffine3::from_rotation_translation(
                DQuat::from_axis_angle(axes[0], at(0)) * DQuat::from_axis_angle(axes[1], at(1)),
                self.offset_m,
            ),
            JointKind::Hinge { axis } => DAffine3::from_rotation_translation(
                DQuat::from_axis_angle(*axis, at(0)),
                self.offset_m,
            ),
            JointKind::Slider { axis } => DAffine3::from_translation(self.offset_m + *axis * at(0)),
            JointKind::Fixed => DAffine3::from_translation(self.offset_m),
            JointKind::Spatial(j) => j.parent_from_child(q),
        }
    }

    fn dof_twists(&self, q: &[f64], out: &mut [Twist]) {
        let mut put = |k: usize, omega: DVec3, v: DVec3| {
            if let Some(t) = out.get_mut(k) {
                *t = Twist { omega, v };
            }
        };
        match &self.kind {
            JointKind::Free => {
                let j = left_jacobian(vec3(q, 3));
                for k in 0..3 {
                    put(k, DVec3::ZERO, DVec3::AXES[k]);
                    put(k + 3, j.col(k), DVec3::ZERO);
                }
            }
            JointKind::Ball => {
                let j = left_jacobian(vec3(q, 0));
                for k in 0..3 {
                    put(k, j.col(k), DVec3::ZERO);
                }
            }
            JointKind::Universal { axes } => {
                let q0 = q.first().copied().unwrap_or(0.0);
                put(0, axes[0], DVec3::ZERO);
                put(
                    1,
                    DQuat::from_axis_angle(axes[0], q0) * axes[1],
                    DVec3::ZERO,
                );
            }
            JointKind::Hinge { axis } => put(0, *axis, DVec3::ZERO),
            JointKind::Slider { axis } => put(0, DVec3::ZERO, *axis),
            JointKind::Fixed => {}
            JointKind::Spatial(j) => j.dof_twists(q, out),
        }
    }
}

/// A segment as stored in `skeleton.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentSpec {
    /// Unique name.
    pub name: String,
    /// Parent segment name; exactly one segment (the root) has none.
    #[serde(default)]
    pub parent: Option<String>,
    /// The joint to the parent (for the root: to the world).
    pub joint: Joint,
    /// End point of a leaf segment in its own frame, metres (drawing and export only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end_site_m: Option<DVec3>,
}

/// A marker as stored in `skeleton.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerSpec {
    /// Unique name (as in the marker take).
    pub name: String,
    /// Segment it is attached to.
    pub segment: String,
    /// The marker in the segment's frame, metres.
    pub segment_from_marker_m: DVec3,
    /// Weight in the IK objective (1 = nominal).
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}

/// `skeleton.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkeletonFile {
    /// Must be [`SKELETON_SCHEMA`].
    pub schema: String,
    /// Segments (any order).
    pub segments: Vec<SegmentSpec>,
    /// Marker set.
    pub markers: Vec<MarkerSpec>,
}

/// A segment of a validated skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Name.
    pub name: String,
    /// Parent index (parents come before children).
    pub parent: Option<usize>,
    /// Joint to the parent.
    pub joint: Joint,
    /// End site in the segment frame, metres.
    pub end_site_m: Option<DVec3>,
    /// Index of the first coordinate in the skeleton's coordinate vector.
    pub dof_start: usize,
}

/// A marker of a validated skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Name.
    pub name: String,
    /// Segment index.
    pub segment: usize,
    /// The marker in the segment's frame, metres.
    pub segment_from_marker_m: DVec3,
    /// IK weight.
    pub weight: f64,
}

/// A validated skeleton: segments in parent-before-child order and a marker set.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    /// Segments, parents first; `segments[0]` is the root.
    pub segments: Vec<Segment>,
    /// Markers.
    pub markers: Vec<Marker>,
    dof_count: usize,
}

/// Whether an offset is longer than [`MAX_OFFSET_M`] (without overflow: 1e300 squared is
/// not finite).
fn too_long(v: DVec3) -> bool {
    let big = v.abs().max_element();
    big > MAX_OFFSET_M || (v / big.max(1.0)).length() * big.max(1.0) > MAX_OFFSET_M
}

/// Why an offset longer than [`MAX_OFFSET_M`] is refused.
fn implausible_offset(v: DVec3) -> String {
    format!(
        "[{:e}, {:e}, {:e}] m, implausible for a body segment (longer than {MAX_OFFSET_M} m: \
         a skeleton in millimetres, or a corrupt number?)",
        v.x, v.y, v.z
    )
}

/// Unknown keys of each segment's `joint` object (the joint's kind is flattened into it,
/// which serde's `deny_unknown_fields` cannot check): the first one is an error naming it.
fn check_joint_keys(text: &str) -> Result<(), SkeletonError> {
    let Ok(value) = serde_json::from_str::<serde_json::Value>(text) else {
        return Ok(()); // the typed parse reports the syntax error with its line
    };
    let Some(segments) = value.get("segments").and_then(|s| s.as_array()) else {
        return Ok(());
    };
    for segment in segments {
        let Some(joint) = segment.get("joint").and_then(|j| j.as_object()) else {
            continue;
        };
        let kind = joint.get("kind").and_then(|k| k.as_str()).unwrap_or("");
        let own: &[&str] = match kind {
            "universal" => &["axes"],
            "hinge" | "slider" => &["axis"],
            "spatial" => &[
                "parent_from_frame",
                "child_from_frame",
                "rotations",
                "translations",
                "coordinates",
            ],
            _ => &[],
        };
        let mut keys: Vec<&String> = joint.keys().collect();
        keys.sort();
        for key in keys {
            let k = key.as_str();
            if !(["kind", "offset_m", "limits"].contains(&k) || own.contains(&k)) {
                let name = segment.get("name").and_then(|n| n.as_str()).unwrap_or("?");
                let mut allowed = vec!["kind", "offset_m", "limits"];
                allowed.extend_from_slice(own);
                return Err(SkeletonError::Invalid {
                    item: format!("segment {name}"),
                    field: "joint".into(),
                    what: format!(
                        "unknown key {k:?} (a {kind} joint has {})",
                        allowed.join(", ")
                    ),
                });
            }
        }
    }
    Ok(())
}

fn finite(v: DVec3) -> bool {
    v.is_finite()
}

impl Skeleton {
    /// Validates a skeleton file: one root, known parents, no cycles, unique names, unit
    /// non-degenerate axes, joints at least [`MIN_SEGMENT_LENGTH_M`] from the parent origin,
    /// one limit per coordinate with `min ≤ max`, markers on known segments with finite
    /// offsets and positive weights.
    pub fn new(file: &SkeletonFile) -> Result<Self, SkeletonError> {
        let bad = |segment: &str, field: &str, what: String| SkeletonError::Invalid {
            item: format!("segment {segment}"),
            field: field.to_owned(),
            what,
        };
        if file.schema != SKELETON_SCHEMA {
            return Err(SkeletonError::Invalid {
                item: "file".into(),
                field: "schema".into(),
                what: format!("expected {SKELETON_SCHEMA:?}, got {:?}", file.schema),
            });
        }
        let n = file.segments.len();
        let index_of = |name: &str| file.segments.iter().position(|s| s.name == name);
        let mut parents = Vec::with_capacity(n);
        for (i, s) in file.segments.iter().enumerate() {
            if index_of(&s.name) != Some(i) {
                return Err(bad(&s.name, "name", "duplicate segment name".into()));
            }
            let parent = match &s.parent {
                None => None,
                Some(p) => Some(index_of(p).ok_or_else(|| {
                    bad(&s.name, "parent", format!("unknown parent segment {p:?}"))
                })?),
            };
            parents.push(parent);
        }
        let roots: Vec<usize> = (0..n).filter(|&i| parents[i].is_none()).collect();
        match roots.as_slice() {
            [_] => {}
            [] if n > 0 => {
                return Err(bad(
                    &file.segments[0].name,
                    "parent",
                    "every segment has a parent: the hierarchy has a cycle".into(),
                ))
            }
            [] => {
                return Err(SkeletonError::Invalid {
                    item: "file".into(),
                    field: "segments".into(),
                    what: "no segments".into(),
                })
            }
            [_, second, ..] => {
                return Err(bad(
                    &file.segments[*second].name,
                    "parent",
                    "a second root (only one segment may have no parent)".into(),
                ))
            }
        }
        // Depth-first order from the root; a segment never reached sits on a cycle.
        let mut order = Vec::with_capacity(n);
        let mut stack = vec![roots[0]];
        while let Some(i) = stack.pop() {
            order.push(i);
            for c in (0..n).rev() {
                if parents[c] == Some(i) {
                    stack.push(c);
                }
            }
        }
        if order.len() < n {
            let stuck = (0..n).find(|i| !order.contains(i)).unwrap_or(0);
            return Err(bad(
                &file.segments[stuck].name,
                "parent",
                "the hierarchy has a cycle through this segment".into(),
            ));
        }
        let mut new_index = vec![0usize; n];
        for (k, &i) in order.iter().enumerate() {
            new_index[i] = k;
        }
        let mut segments = Vec::with_capacity(n);
        let mut dof_start = 0;
        for &i in &order {
            let s = &file.segments[i];
            let j = &s.joint;
            if !finite(j.offset_m) {
                return Err(bad(&s.name, "joint.offset_m", "not finite".into()));
            }
            if too_long(j.offset_m) {
                return Err(bad(
                    &s.name,
                    "joint.offset_m",
                    implausible_offset(j.offset_m),
                ));
            }
            let spatial = matches!(j.kind, JointKind::Spatial(_));
            // An OpenSim joint may sit at its parent's origin (a weld, a knee whose offset is
            // all in its translation functions).
            if parents[i].is_some() && !spatial && j.offset_m.length() < MIN_SEGMENT_LENGTH_M {
                return Err(bad(
                    &s.name,
                    "joint.offset_m",
                    format!(
                        "zero-length segment: the joint is {:.3e} m from the parent's origin \
                         (at least {MIN_SEGMENT_LENGTH_M} m needed)",
                        j.offset_m.length()
                    ),
                ));
            }
            let axes: Vec<DVec3> = match &j.kind {
                JointKind::Universal { axes } => axes.to_vec(),
                JointKind::Hinge { axis } | JointKind::Slider { axis } => vec![*axis],
                JointKind::Spatial(sj) => {
                    let n = sj.dof_count();
                    for a in sj.rotations.iter().chain(&sj.translations) {
                        if a.coordinate.is_some_and(|k| k >= n) {
                            return Err(bad(
                                &s.name,
                                "joint.coordinate",
                                format!(
                                    "a transform axis names coordinate {:?} of {n}",
                                    a.coordinate
                                ),
                            ));
                        }
                    }
                    sj.rotations
                        .iter()
                        .chain(&sj.translations)
                        .map(|a| a.axis)
                        .collect()
                }
                _ => Vec::new(),
            };
            for a in &axes {
                if !finite(*a) || (a.length() - 1.0).abs() > 1e-6 {
                    return Err(bad(
                        &s.name,
                        "joint.axis",
                        format!("axes must be unit vectors, got {a}"),
                    ));
                }
            }
            if let (false, [a, b]) = (spatial, axes.as_slice()) {
                if a.cross(*b).length() < 1e-3 {
                    return Err(bad(
                        &s.name,
                        "joint.axes",
                        "the two axes are parallel".into(),
                    ));
                }
            }
            let dofs = j.kind.dof_count();
            if !j.limits.is_empty() && j.limits.len() != dofs {
                return Err(bad(
                    &s.name,
                    "joint.limits",
                    format!("{} limits for {dofs} coordinates", j.limits.len()),
                ));
            }
            for (k, l) in j.limits.iter().enumerate() {
                if l.min.is_nan() || l.max.is_nan() || l.min > l.max {
                    return Err(bad(
                        &s.name,
                        &format!("joint.limits[{k}]"),
                        format!("min {} > max {}", l.min, l.max),
                    ));
                }
            }
            if let Some(e) = s.end_site_m {
                if !finite(e) {
                    return Err(bad(&s.name, "end_site_m", "not finite".into()));
                }
                if too_long(e) {
                    return Err(bad(&s.name, "end_site_m", implausible_offset(e)));
                }
            }
            segments.push(Segment {
                name: s.name.clone(),
                parent: parents[i].map(|p| new_index[p]),
                joint: j.clone(),
                end_site_m: s.end_site_m,
                dof_start,
            });
            dof_start += dofs;
        }
        let bad = |marker: &str, field: &str, what: String| SkeletonError::Invalid {
            item: format!("marker {marker}"),
            field: field.to_owned(),
            what,
        };
        let mut markers = Vec::with_capacity(file.markers.len());
        for (i, m) in file.markers.iter().enumerate() {
            if file.markers.iter().position(|o| o.name == m.name) != Some(i) {
                return Err(bad(&m.name, "name", "duplicate marker name".into()));
            }
            let segment = segments
                .iter()
                .position(|s| s.name == m.segment)
                .ok_or_else(|| {
                    bad(
                        &m.name,
                        "segment",
                        format!("marker on unknown segment {:?}", m.segment),
                    )
                })?;
            if !finite(m.segment_from_marker_m) {
                return Err(bad(&m.name, "segment_from_marker_m", "not finite".into()));
            }
            if too_long(m.segment_from_marker_m) {
                return Err(bad(
                    &m.name,
                    "segment_from_marker_m",
                    implausible_offset(m.segment_from_marker_m),
                ));
            }
            if !(m.weight.is_finite() && m.weight > 0.0) {
                return Err(bad(
                    &m.name,
                    "weight",
                    format!("must be positive, got {}", m.weight),
                ));
            }
            markers.push(Marker {
                name: m.name.clone(),
                segment,
                segment_from_marker_m: m.segment_from_marker_m,
                weight: m.weight,
            });
        }
        Ok(Self {
            segments,
            markers,
            dof_count: dof_start,
        })
    }

    /// Parses and validates `skeleton.json` text.
    pub fn from_json(text: &str) -> Result<Self, SkeletonError> {
        let file: SkeletonFile = serde_json::from_str(text).map_err(|e| SkeletonError::Parse {
            line: e.line(),
            column: e.column(),
            what: e.to_string(),
        })?;
        check_joint_keys(text)?;
        Self::new(&file)
    }

    /// The file form.
    pub fn to_file(&self) -> SkeletonFile {
        SkeletonFile {
            schema: SKELETON_SCHEMA.to_owned(),
            segments: self
                .segments
                .iter()
                .map(|s| SegmentSpec {
                    name: s.name.clone(),
                    parent: s
                        .parent
                        .and_then(|p| self.segments.get(p))
                        .map(|p| p.name.clone()),
                    joint: s.joint.clone(),
                    end_site_m: s.end_site_m,
                })
                .collect(),
            markers: self
                .markers
                .iter()
                .map(|m| MarkerSpec {
                    name: m.name.clone(),
                    segment: self
                        .segments
                        .get(m.segment)
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    segment_from_marker_m: m.segment_from_marker_m,
                    weight: m.weight,
                })
                .collect(),
        }
    }

    /// `skeleton.json` text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(&self.to_file()).unwrap_or_default() + "\n"
    }

    /// Total number of coordinates.
    pub fn dof_count(&self) -> usize {
        self.dof_count
    }

    /// Index of a segment by name.
    pub fn segment(&self, name: &str) -> Option<usize> {
        self.segments.iter().position(|s| s.name == name)
    }

    /// Index of a marker by name.
    pub fn marker(&self, name: &str) -> Option<usize> {
        self.markers.iter().position(|m| m.name == name)
    }

    /// The markers' names in order.
    pub fn marker_names(&self) -> Vec<&str> {
        self.markers.iter().map(|m| m.name.as_str()).collect()
    }

    /// The coordinates of one segment within `q`.
    pub fn segment_coordinates<'q>(&self, segment: usize, q: &'q [f64]) -> &'q [f64] {
        self.segments
            .get(segment)
            .and_then(|s| q.get(s.dof_start..s.dof_start + s.joint.dof_count()))
            .unwrap_or(&[])
    }

    /// `(segment, coordinate within its joint)` of every coordinate, in order.
    pub fn dof_owners(&self) -> Vec<(usize, usize)> {
        self.segments
            .iter()
            .enumerate()
            .flat_map(|(i, s)| (0..s.joint.dof_count()).map(move |k| (i, k)))
            .collect()
    }

    /// `Segment.coordinate` names of every coordinate (`LeftKnee.rx`).
    pub fn dof_names(&self) -> Vec<String> {
        self.dof_owners()
            .into_iter()
            .map(|(s, k)| {
                let seg = &self.segments[s];
                format!("{}.{}", seg.name, seg.joint.kind.dof_name(k))
            })
            .collect()
    }

    /// Clamps `q` into the joint limits.
    pub fn clamp_to_limits(&self, q: &mut [f64]) {
        for s in &self.segments {
            for (k, l) in s.joint.limits.iter().enumerate() {
                if let Some(v) = q.get_mut(s.dof_start + k) {
                    *v = v.clamp(l.min, l.max);
                }
            }
        }
    }

    /// Forward kinematics: `world_from_segment` of every segment at coordinates `q`.
    pub fn forward(&self, q: &[f64], world_from_segment: &mut Vec<DAffine3>) {
        world_from_segment.clear();
        for (i, s) in self.segments.iter().enumerate() {
            let local = s.joint.parent_from_child(self.segment_coordinates(i, q));
            let w = match s.parent.and_then(|p| world_from_segment.get(p)) {
                Some(parent) => *parent * local,
                None => local,
            };
            world_from_segment.push(w);
        }
    }

    /// World positions of every marker for the given segment transforms.
    pub fn markers_in_world(&self, world_from_segment: &[DAffine3]) -> Vec<DVec3> {
        self.markers
            .iter()
            .map(|m| {
                world_from_segment
                    .get(m.segment)
                    .map_or(m.segment_from_marker_m, |w| {
                        w.transform_point3(m.segment_from_marker_m)
                    })
            })
            .collect()
    }

    /// Whether `ancestor` is `segment` or one of its ancestors.
    pub fn is_ancestor_or_self(&self, ancestor: usize, segment: usize) -> bool {
        let mut s = Some(segment);
        while let Some(i) = s {
            if i == ancestor {
                return true;
            }
            s = self.segments.get(i).and_then(|x| x.parent);
        }
        false
    }
}

/// Forward kinematics with the world twist of every coordinate; the cache the IK reuses.
#[derive(Debug, Clone, Default)]
pub struct Kinematics {
    /// `world_from_segment`.
    pub world_from_segment: Vec<DAffine3>,
    /// World twist of each coordinate, about the world origin:
    /// `∂p/∂q_k = omega_k × p + v_k` for a world point moving with the coordinate's segment.
    pub twists: Vec<Twist>,
    local: Vec<Twist>,
}

impl Kinematics {
    /// Computes the transforms and twists at `q`.
    pub fn update(&mut self, skeleton: &Skeleton, q: &[f64]) {
        skeleton.forward(q, &mut self.world_from_segment);
        self.update_twists(skeleton, q);
    }

    /// Computes the twists at `q` from transforms already in `world_from_segment` (which
    /// must be `skeleton.forward(q)`): the IK has them from its last cost evaluation.
    pub fn update_twists(&mut self, skeleton: &Skeleton, q: &[f64]) {
        self.twists.clear();
        self.twists.resize(skeleton.dof_count(), Twist::default());
        for (i, s) in skeleton.segments.iter().enumerate() {
            let n = s.joint.dof_count();
            if n == 0 {
                continue;
            }
            self.local.clear();
            self.local.resize(n, Twist::default());
            s.joint
                .dof_twists(skeleton.segment_coordinates(i, q), &mut self.local);
            let rot = s
                .parent
                .and_then(|p| self.world_from_segment.get(p))
                .map_or(DMat3::IDENTITY, |w| w.matrix3);
            let center = self
                .world_from_segment
                .get(i)
                .map_or(DVec3::ZERO, |w| w.translation);
            for (k, t) in self.local.iter().enumerate() {
                let omega = rot * t.omega;
                // Re-express about the world origin: ω × (p − c) + v = ω × p + (v − ω × c).
                let v = rot * t.v - omega.cross(center);
                if let Some(slot) = self.twists.get_mut(s.dof_start + k) {
                    *slot = Twist { omega, v };
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn chain_file() -> SkeletonFile {
        let seg =
            |name: &str, parent: Option<&str>, kind: JointKind, offset: [f64; 3]| SegmentSpec {
                name: name.into(),
                parent: parent.map(Into::into),
                joint: Joint {
                    kind,
                    offset_m: DVec3::from_array(offset),
                    limits: Vec::new(),
                },
                end_site_m: None,
            };
        let mk = |name: &str, segment: &str, at: [f64; 3]| MarkerSpec {
            name: name.into(),
            segment: segment.into(),
            segment_from_marker_m: DVec3::from_array(at),
            weight: 1.0,
        };
        let s2 = std::f64::consts::FRAC_1_SQRT_2;
        SkeletonFile {
            schema: SKELETON_SCHEMA.into(),
            segments: vec![
                seg("root", None, JointKind::Free, [0.0, 0.0, 1.0]),
                seg("a", Some("root"), JointKind::Ball, [0.1, 0.0, -0.1]),
                seg(
                    "b",
                    Some("a"),
                    JointKind::Universal {
                        axes: [DVec3::Y, DVec3::new(s2, 0.0, s2)],
                    },
                    [0.0, 0.0, -0.4],
                ),
                seg(
                    "c",
                    Some("b"),
                    JointKind::Hinge { axis: DVec3::X },
                    [0.0, 0.05, -0.3],
                ),
                seg(
                    "d",
                    Some("c"),
                    JointKind::Slider { axis: DVec3::Z },
                    [0.1, 0.0, 0.0],
                ),
                seg("e", Some("d"), JointKind::Fixed, [0.0, 0.1, 0.0]),
            ],
            markers: vec![
                mk("r1", "root", [0.1, 0.1, 0.0]),
                mk("r2", "root", [-0.1, 0.1, 0.0]),
                mk("r3", "root", [0.0, -0.1, 0.05]),
                mk("a1", "a", [0.05, 0.0, -0.2]),
                mk("b1", "b", [0.0, 0.05, -0.1]),
                mk("c1", "c", [0.02, 0.0, -0.1]),
                mk("d1", "d", [0.0, 0.03, 0.0]),
                mk("e1", "e", [0.03, 0.0, 0.01]),
            ],
        }
    }

    #[test]
    fn marker_jacobian_matches_finite_differences() {
        let sk = Skeleton::new(&chain_file()).expect("valid");
        assert_eq!(sk.dof_count(), 6 + 3 + 2 + 1 + 1);
        let q: Vec<f64> = (0..sk.dof_count())
            .map(|k| 0.3 * ((k as f64) * 1.7 + 0.4).sin() + if k == 3 { 2.9 } else { 0.0 })
            .collect();
        let mut kin = Kinematics::default();
        kin.update(&sk, &q);
        let p0 = sk.markers_in_world(&kin.world_from_segment);
        let h = 1e-6;
        let mut w = Vec::new();
        for k in 0..sk.dof_count() {
            let mut qp = q.clone();
            let mut qm = q.clone();
            qp[k] += h;
            qm[k] -= h;
            sk.forward(&qp, &mut w);
            let pp = sk.markers_in_world(&w);
            sk.forward(&qm, &mut w);
            let pm = sk.markers_in_world(&w);
            let (seg_of_dof, _) = sk.dof_owners()[k];
            for (m, mk) in sk.markers.iter().enumerate() {
                let fd = (pp[m] - pm[m]) / (2.0 * h);
                let analytic = if sk.is_ancestor_or_self(seg_of_dof, mk.segment) {
                    kin.twists[k].omega.cross(p0[m]) + kin.twists[k].v
                } else {
                    DVec3::ZERO
                };
                assert!(
                    (fd - analytic).length() < 1e-8,
                    "dof {k} marker {}: fd {fd} analytic {analytic}",
                    mk.name
                );
            }
        }
    }

    #[test]
    fn universal_and_ball_coordinates_invert_their_rotations() {
        let sk = Skeleton::new(&chain_file()).expect("valid");
        for s in &sk.segments {
            let n = s.joint.dof_count();
            if n == 0 || matches!(s.joint.kind, JointKind::Slider { .. }) {
                continue;
            }
            let q: Vec<f64> = (0..n).map(|k| 0.4 - 0.27 * k as f64).collect();
            let rot = s
                .joint
                .parent_from_child(&q)
                .to_scale_rotation_translation()
                .1;
            let back = s.joint.kind.coordinates_from_rotation(rot);
            let start = if n == 6 { 3 } else { 0 };
            for k in start..n {
                assert!(
                    (back[k] - q[k]).abs() < 1e-12,
                    "{}: {back:?} vs {q:?}",
                    s.name
                );
            }
        }
    }

    fn error_of(edit: impl FnOnce(&mut SkeletonFile)) -> String {
        let mut f = chain_file();
        edit(&mut f);
        Skeleton::new(&f).expect_err("invalid").to_string()
    }

    #[test]
    fn bad_skeletons_name_the_segment_and_field() {
        let e = error_of(|f| f.segments[2].parent = Some("nowhere".into()));
        assert!(
            e.contains("segment b") && e.contains("parent") && e.contains("nowhere"),
            "{e}"
        );
        let e = error_of(|f| {
            f.segments[1].parent = Some("c".into());
            f.segments[0].parent = None;
        });
        assert!(e.contains("cycle"), "{e}");
        let e = error_of(|f| f.markers[3].segment = "ghost".into());
        assert!(e.contains("a1") && e.contains("ghost"), "{e}");
        let e = error_of(|f| f.segments[3].joint.offset_m = DVec3::ZERO);
        assert!(e.contains("segment c") && e.contains("zero-length"), "{e}");
        let e = error_of(|f| {
            f.segments[3].joint.limits = vec![Limit {
                min: 1.0,
                max: -1.0,
            }];
        });
        assert!(
            e.contains("segment c") && e.contains("limits[0]") && e.contains("min"),
            "{e}"
        );
        let e = error_of(|f| f.segments[3].joint.kind = JointKind::Hinge { axis: DVec3::ZERO });
        assert!(e.contains("axis"), "{e}");
        let e = error_of(|f| f.schema = "other".into());
        assert!(e.contains("schema"), "{e}");
        let e = Skeleton::from_json("{\"schema\": 3}")
            .expect_err("bad json")
            .to_string();
        assert!(e.contains("line 1"), "{e}");
    }

    #[test]
    fn skeleton_json_round_trips() {
        let sk = Skeleton::new(&chain_file()).expect("valid");
        let again = Skeleton::from_json(&sk.to_json()).expect("parses");
        assert_eq!(sk, again);
    }
}
