//! Rigid bodies (props): definitions, identification of a prop's markers among a frame's
//! unlabelled points, and the six-degree-of-freedom pose solve with its covariance.
//!
//! Entry points: [`RigidBodyDef`] (a prop's marker pattern, read from `prop.json` or made
//! from a static stretch of a labelled take with [`RigidBodyDef::from_static`]),
//! [`RigidTracker`] (one prop, frame after frame: [`RigidTracker::push`]) and [`pose_crlb`]
//! (the Cramér–Rao bound of the pose from the points' covariances).
//!
//! ## Conventions
//! Metres and radians. A definition holds `marker_in_body_m`, the markers in the body's
//! frame; a pose is `world_from_body` (rotation and translation of the body's origin). The
//! reported frame is the pivot's, `world_from_pivot = world_from_body · body_from_pivot`
//! (the body frame when no pivot is given). Rotation errors and covariances are in the world
//! frame: a small error θ means `R_true = exp([θ]×) · R_estimated`.

pub mod solve;
pub mod stage;

use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

pub use solve::{
    crlb_pivot_blocks, pose_crlb, rotation_error_rad, FramePose, RigidConfig, RigidReport,
    RigidTracker,
};
pub use stage::{PropAccuracy, PropStage, PropTrack};

/// Schema tag of `prop.json`.
pub const RIGID_SCHEMA: &str = "capture-solver/rigid/v1";

/// Errors of rigid-body definitions.
#[derive(Debug, thiserror::Error)]
pub enum RigidError {
    /// A field of the definition is unusable.
    #[error("rigid body {body}: {field}: {what}")]
    Invalid {
        /// The body's name.
        body: String,
        /// The field, as named in prop.json.
        field: &'static str,
        /// What is wrong.
        what: String,
    },
    /// Two or more markers can be exchanged without changing the pattern.
    #[error(
        "rigid body {body}: the pattern is symmetric: {swap} gives the same distances and \
         handedness (to {tolerance_mm} mm), so the markers could not be told apart; move a \
         marker so that every pair of markers is a different distance apart"
    )]
    Symmetric {
        /// The body's name.
        body: String,
        /// The exchange, e.g. `A↔B, C↔D`.
        swap: String,
        /// The distance tolerance used, millimetres.
        tolerance_mm: f64,
    },
    /// The static stretch does not hold the markers.
    #[error("rigid body {body}: {what}")]
    Stretch {
        /// The body's name.
        body: String,
        /// What is missing.
        what: String,
    },
    /// The JSON text is not a definition.
    #[error("not a rigid-body definition: {0}")]
    Json(String),
}

/// A rigid body: its markers in its own frame (`prop.json`, schema
/// `capture-solver/rigid/v1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBodyDef {
    /// Always [`RIGID_SCHEMA`].
    pub schema: String,
    /// Name (also the prefix of its markers in a take: `sword:tip`).
    pub name: String,
    /// Marker names, in the order of `marker_in_body_m`.
    pub markers: Vec<String>,
    /// Each marker in the body's frame, metres.
    pub marker_in_body_m: Vec<[f64; 3]>,
    /// The reported point (a sword's hilt, a camera's optical centre) in the body's frame,
    /// metres; the body's origin when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pivot_in_body_m: Option<[f64; 3]>,
    /// The reported axes as a rotation `body_from_pivot`, unit quaternion `x, y, z, w`; the
    /// body's axes when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pivot_axes_xyzw: Option<[f64; 4]>,
}

/// Two markers of a definition closer than this cannot be told apart by a tracker.
const MIN_MARKER_SEPARATION_M: f64 = 0.005;

impl RigidBodyDef {
    /// A definition from names and positions, validated ([`Self::validate`]) with the
    /// symmetry tolerance `tolerance_m`.
    pub fn new(
        name: &str,
        markers: Vec<String>,
        marker_in_body_m: &[DVec3],
        tolerance_m: f64,
    ) -> Result<Self, RigidError> {
        let def = Self {
            schema: RIGID_SCHEMA.to_owned(),
            name: name.to_owned(),
            markers,
            marker_in_body_m: marker_in_body_m.iter().map(DVec3::to_array).collect(),
            pivot_in_body_m: None,
            pivot_axes_xyzw: None,
        };
        def.validate(tolerance_m)?;
        Ok(def)
    }

    /// Reads `prop.json` and validates it.
    pub fn from_json(text: &str, tolerance_m: f64) -> Result<Self, RigidError> {
        let def: Self = serde_json::from_str(text).map_err(|e| RigidError::Json(e.to_string()))?;
        def.validate(tolerance_m)?;
        Ok(def)
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// The markers in the body's frame.
    pub fn points(&self) -> Vec<DVec3> {
        self.marker_in_body_m
            .iter()
            .map(|p| DVec3::from_array(*p))
            .collect()
    }

    /// The pivot in the body's frame (the origin when none is given).
    pub fn pivot(&self) -> DVec3 {
        self.pivot_in_body_m.map_or(DVec3::ZERO, DVec3::from_array)
    }

    /// `body_from_pivot`'s rotation (identity when no axes are given).
    pub fn pivot_axes(&self) -> DQuat {
        self.pivot_axes_xyzw
            .map_or(DQuat::IDENTITY, |q| DQuat::from_array(q).normalize())
    }

    /// Checks the definition: schema, at least 3 markers with distinct non-empty names,
    /// finite positions at least 5 mm apart, not all on a line, a unit pivot quaternion, and a
    /// pattern that no exchange of markers maps onto itself by a proper rotation to within
    /// `tolerance_m` (a symmetric pattern is [`RigidError::Symmetric`]).
    pub fn validate(&self, tolerance_m: f64) -> Result<(), RigidError> {
        let bad = |field, what: String| {
            Err(RigidError::Invalid {
                body: self.name.clone(),
                field,
                what,
            })
        };
        if self.schema != RIGID_SCHEMA {
            return bad(
                "schema",
                format!("expected {RIGID_SCHEMA:?}, got {:?}", self.schema),
            );
        }
        if self.name.is_empty() || self.name.contains(':') || self.name.contains(',') {
            return bad(
                "name",
                format!("must be non-empty without ':' or ',', got {:?}", self.name),
            );
        }
        let n = self.markers.len();
        if n < 3 {
            return bad("markers", format!("needs at least 3 markers, got {n}"));
        }
        if n > 32 {
            return bad("markers", format!("at most 32 markers, got {n}"));
        }
        if self.marker_in_body_m.len() != n {
            return bad(
                "marker_in_body_m",
                format!("{} positions for {n} markers", self.marker_in_body_m.len()),
            );
        }
        for (i, m) in self.markers.iter().enumerate() {
            if m.is_empty() || m.contains(',') {
                return bad("markers", format!("marker {i} has a bad name {m:?}"));
            }
            if self.markers[..i].contains(m) {
                return bad("markers", format!("{m} appears twice"));
            }
        }
        let p = self.points();
        for (i, q) in p.iter().enumerate() {
            if !q.is_finite() {
                return bad(
                    "marker_in_body_m",
                    format!("{} is not finite: {q:?}", self.markers[i]),
                );
            }
            for (j, r) in p.iter().enumerate().take(i) {
                if q.distance(*r) < MIN_MARKER_SEPARATION_M {
                    return bad(
                        "marker_in_body_m",
                        format!(
                            "{} and {} are {:.1} mm apart (at least {} mm)",
                            self.markers[j],
                            self.markers[i],
                            q.distance(*r) * 1e3,
                            MIN_MARKER_SEPARATION_M * 1e3
                        ),
                    );
                }
            }
        }
        if spread_rank_2_m(&p) < MIN_MARKER_SEPARATION_M {
            return bad(
                "marker_in_body_m",
                "the markers lie on a line; a line's rotation about itself is unknown".into(),
            );
        }
        if let Some(c) = self.pivot_in_body_m {
            if !c.iter().all(|v| v.is_finite()) {
                return bad("pivot_in_body_m", format!("is not finite: {c:?}"));
            }
        }
        if let Some(q) = self.pivot_axes_xyzw {
            let len = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(len.is_finite() && (len - 1.0).abs() < 1e-6) {
                return bad(
                    "pivot_axes_xyzw",
                    format!("must be a unit quaternion, got length {len}"),
                );
            }
        }
        if let Some(perm) = symmetry(&p, tolerance_m) {
            let swap = perm
                .iter()
                .enumerate()
                .filter(|&(i, &j)| i < j && perm.get(j) == Some(&i))
                .map(|(i, &j)| format!("{}↔{}", self.markers[i], self.markers[j]))
                .chain(cycles_text(&perm, &self.markers))
                .collect::<Vec<_>>()
                .join(", ");
            return Err(RigidError::Symmetric {
                body: self.name.clone(),
                swap,
                tolerance_mm: tolerance_m * 1e3,
            });
        }
        Ok(())
    }

    /// A definition from a static stretch of a labelled take: `frames[f][k]` is marker `k`'s
    /// position in the `f`-th frame of the stretch (`None` where it is missing). Each frame
    /// with every marker is aligned to the first such frame by a proper rotation (Kabsch),
    /// the aligned positions are averaged, and the body frame is put at their centroid with
    /// the world's axes at the first complete frame.
    pub fn from_static(
        name: &str,
        markers: Vec<String>,
        frames: &[Vec<Option<DVec3>>],
        tolerance_m: f64,
    ) -> Result<Self, RigidError> {
        let n = markers.len();
        let complete: Vec<Vec<DVec3>> = frames
            .iter()
            .filter_map(|f| {
                (f.len() == n)
                    .then(|| f.iter().copied().collect::<Option<Vec<DVec3>>>())
                    .flatten()
            })
            .filter(|f| f.iter().all(|p| p.is_finite()))
            .collect();
        let Some(reference) = complete.first() else {
            return Err(RigidError::Stretch {
                body: name.to_owned(),
                what: format!(
                    "no frame of the {} given has all of {}",
                    frames.len(),
                    markers.join(",")
                ),
            });
        };
        let centre = |ps: &[DVec3]| ps.iter().copied().sum::<DVec3>() / ps.len() as f64;
        let c0 = centre(reference);
        let reference: Vec<DVec3> = reference.iter().map(|p| *p - c0).collect();
        let mut sum = vec![DVec3::ZERO; n];
        for f in &complete {
            let c = centre(f);
            let centred: Vec<DVec3> = f.iter().map(|p| *p - c).collect();
            let weights = vec![1.0; n];
            // reference_from_frame: rotates this frame's centred points onto the reference.
            let r = solve::kabsch(&centred, &reference, &weights);
            for (s, p) in sum.iter_mut().zip(&centred) {
                *s += r * *p;
            }
        }
        let mean: Vec<DVec3> = sum.iter().map(|s| *s / complete.len() as f64).collect();
        let c = centre(&mean);
        let body: Vec<DVec3> = mean.iter().map(|p| *p - c).collect();
        Self::new(name, markers, &body, tolerance_m)
    }
}

/// The second singular value of the centred point spread (RMS distance from the best
/// line), metres: zero for collinear points.
fn spread_rank_2_m(p: &[DVec3]) -> f64 {
    let c = p.iter().copied().sum::<DVec3>() / p.len().max(1) as f64;
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for q in p {
        let d = *q - c;
        let v = nalgebra::Vector3::new(d.x, d.y, d.z);
        m += v * v.transpose();
    }
    let mut e: Vec<f64> = m.symmetric_eigenvalues().iter().copied().collect();
    e.sort_by(f64::total_cmp);
    (e.get(1).copied().unwrap_or(0.0).max(0.0) / p.len().max(1) as f64).sqrt()
}

/// Cycles of length > 2 of a permutation, as `A→B→C` text.
fn cycles_text<'a>(perm: &'a [usize], names: &'a [String]) -> impl Iterator<Item = String> + 'a {
    let mut seen = vec![false; perm.len()];
    let mut out = Vec::new();
    for start in 0..perm.len() {
        if seen[start] {
            continue;
        }
        let mut cycle = vec![start];
        seen[start] = true;
        let mut k = perm[start];
        while k != start && !seen[k] {
            seen[k] = true;
            cycle.push(k);
            k = perm[k];
        }
        if cycle.len() > 2 {
            let mut text: Vec<&str> = cycle.iter().map(|&i| names[i].as_str()).collect();
            text.push(names[start].as_str());
            out.push(text.join("→"));
        }
    }
    out.into_iter()
}

/// A permutation other than the identity that maps the pattern onto itself: every pairwise
/// distance kept to within `tolerance_m` and the permuted points fitted by a proper rotation
/// with every marker within `tolerance_m` (a mirror image that no rotation reaches is told
/// apart by handedness and is not a symmetry).
pub(crate) fn symmetry(p: &[DVec3], tolerance_m: f64) -> Option<Vec<usize>> {
    let n = p.len();
    let d = |i: usize, j: usize| p[i].distance(p[j]);
    let mut perm = vec![usize::MAX; n];
    let mut used = vec![false; n];
    let mut found = None;
    #[allow(clippy::items_after_statements)]
    fn extend(
        k: usize,
        perm: &mut Vec<usize>,
        used: &mut Vec<bool>,
        p: &[DVec3],
        d: &dyn Fn(usize, usize) -> f64,
        tol: f64,
        found: &mut Option<Vec<usize>>,
    ) {
        if found.is_some() {
            return;
        }
        let n = p.len();
        if k == n {
            if perm.iter().enumerate().all(|(i, &j)| i == j) {
                return;
            }
            let c = p.iter().copied().sum::<DVec3>() / n as f64;
            let src: Vec<DVec3> = p.iter().map(|q| *q - c).collect();
            let dst: Vec<DVec3> = perm.iter().map(|&j| p[j] - c).collect();
            let r = solve::kabsch(&src, &dst, &vec![1.0; n]);
            if src
                .iter()
                .zip(&dst)
                .all(|(s, t)| (r * *s).distance(*t) < tol)
            {
                *found = Some(perm.clone());
            }
            return;
        }
        for j in 0..n {
            if used[j] || (0..k).any(|i| (d(i, k) - d(perm[i], j)).abs() > tol) {
                continue;
            }
            used[j] = true;
            perm[k] = j;
            extend(k + 1, perm, used, p, d, tol, found);
            used[j] = false;
        }
    }
    extend(0, &mut perm, &mut used, p, &d, tolerance_m, &mut found);
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("M{i}")).collect()
    }

    #[test]
    fn refuses_a_square_pattern_naming_the_exchange() {
        let square = vec![
            DVec3::new(0.1, 0.0, 0.0),
            DVec3::new(0.0, 0.1, 0.0),
            DVec3::new(-0.1, 0.0, 0.0),
            DVec3::new(0.0, -0.1, 0.0),
        ];
        let e = RigidBodyDef::new("plate", names(4), &square, 0.002).expect_err("symmetric");
        let msg = e.to_string();
        assert!(msg.contains("symmetric") && msg.contains("M1↔M3"), "{msg}");
    }

    #[test]
    fn refuses_an_isosceles_triangle_but_accepts_a_scalene_one() {
        let iso = vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.2, 0.0, 0.0),
            DVec3::new(0.1, 0.15, 0.0),
        ];
        assert!(matches!(
            RigidBodyDef::new("t", names(3), &iso, 0.002),
            Err(RigidError::Symmetric { .. })
        ));
        let scalene = vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.2, 0.0, 0.0),
            DVec3::new(0.03, 0.13, 0.0),
        ];
        RigidBodyDef::new("t", names(3), &scalene, 0.002).expect("scalene is fine");
    }

    #[test]
    fn a_mirror_pair_is_told_apart_by_handedness() {
        // Distances are kept by exchanging the two out-of-plane markers (a reflection through
        // the plane of the other three), but no rotation does it.
        let p = vec![
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.25, 0.0, 0.0),
            DVec3::new(0.07, 0.11, 0.0),
            DVec3::new(0.05, 0.02, 0.08),
            DVec3::new(0.05, 0.02, -0.08),
        ];
        // Exchanging 3 and 4 mirrors through z = 0; that is a reflection, but the pattern
        // with z → −z is the same set, so it is a symmetry only if a rotation does it.
        let r = symmetry(&p, 0.002);
        assert!(r.is_none(), "{r:?}");
    }

    #[test]
    fn refuses_collinear_nan_and_duplicate_names() {
        let line = vec![DVec3::ZERO, DVec3::X * 0.1, DVec3::X * 0.25];
        let e = RigidBodyDef::new("l", names(3), &line, 0.002).expect_err("line");
        assert!(e.to_string().contains("line"), "{e}");
        let nan = vec![DVec3::ZERO, DVec3::X * 0.1, DVec3::new(f64::NAN, 0.0, 0.0)];
        let e = RigidBodyDef::new("n", names(3), &nan, 0.002).expect_err("nan");
        assert!(e.to_string().contains("not finite"), "{e}");
        let mut dup = names(3);
        dup[2] = "M0".into();
        let p = vec![DVec3::ZERO, DVec3::X * 0.1, DVec3::new(0.02, 0.17, 0.0)];
        let e = RigidBodyDef::new("d", dup, &p, 0.002).expect_err("dup");
        assert!(e.to_string().contains("twice"), "{e}");
    }

    #[test]
    fn static_stretch_gives_the_pattern_back() {
        let truth = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.3, 0.0, 0.02),
            DVec3::new(0.05, 0.12, 0.0),
            DVec3::new(0.11, 0.03, 0.07),
        ];
        let q = DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
        let frames: Vec<Vec<Option<DVec3>>> = (0..20)
            .map(|f| {
                let jitter = DQuat::from_rotation_z(f as f64 * 1e-3);
                truth
                    .iter()
                    .map(|p| Some(jitter * q * *p + DVec3::new(1.0, 2.0, 0.5)))
                    .collect()
            })
            .collect();
        let def = RigidBodyDef::from_static("prop", names(4), &frames, 0.002).expect("defines");
        let got = def.points();
        for i in 0..4 {
            for j in 0..i {
                let (a, b) = (got[i].distance(got[j]), truth[i].distance(truth[j]));
                assert!((a - b).abs() < 1e-9, "{i}-{j}: {a} vs {b}");
            }
        }
        let back = RigidBodyDef::from_json(&def.to_json(), 0.002).expect("reads back");
        assert_eq!(back.markers, def.markers);
        for (a, b) in back.points().iter().zip(def.points()) {
            assert!(a.distance(b) < 1e-15);
        }
    }
}
