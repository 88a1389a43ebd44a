//! A camera rig and its versioned file, `rig.json` (schema `capture-solver/rig/v1`).

use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::error::RigError;

/// The schema tag of `rig.json`.
pub const RIG_SCHEMA: &str = "capture-solver/rig/v1";

/// Two camera centres closer than this are treated as coincident (a degenerate rig).
pub const MIN_CAMERA_SEPARATION_M: f64 = 1e-3;

/// A set of calibrated cameras in one world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRig {
    /// Must be [`RIG_SCHEMA`].
    pub schema: String,
    /// Cameras in a fixed order; a camera's index is its id in centroid takes.
    pub cameras: Vec<Camera>,
}

/// Plausible focal length, as a multiple of the image's longer side: from a 175° fisheye
/// (0.02) to a 0.6° telephoto (100).
pub const FOCAL_RANGE_PER_SIDE: (f64, f64) = (0.02, 100.0);
/// Plausible pixel aspect `fy / fx`.
pub const ASPECT_RANGE: (f64, f64) = (0.5, 2.0);
/// Plausible factor by which radial distortion scales the radius at the image's farthest
/// corner (1 is no distortion).
pub const RADIAL_FACTOR_RANGE: (f64, f64) = (0.25, 4.0);
/// Largest plausible tangential coefficient `|p1|`, `|p2|` (real lenses: about 1e-3).
pub const MAX_TANGENTIAL: f64 = 0.1;

/// Checks that a camera's lens could be a real one: focal lengths, pixel aspect, the
/// principal point (inside the image widened by one image size each side) and the
/// distortion at the image's farthest corner. Returns the field and why it is implausible.
fn plausible_lens(cam: &Camera) -> Result<(), (&'static str, String)> {
    let [w, h] = cam.image_size_px.map(f64::from);
    let side = w.max(h);
    let i = cam.intrinsics;
    let (lo, hi) = FOCAL_RANGE_PER_SIDE;
    for (field, f) in [("intrinsics.fx", i.fx), ("intrinsics.fy", i.fy)] {
        if !(lo * side..=hi * side).contains(&f) {
            return Err((
                field,
                format!(
                    "{f} px is implausible for a {w}×{h} image: a lens's focal length is {lo}–{hi} × the longer side ({:.0}–{:.0} px; a 175° fisheye to a 0.6° telephoto)",
                    lo * side,
                    hi * side
                ),
            ));
        }
    }
    let aspect = i.fy / i.fx;
    if !(ASPECT_RANGE.0..=ASPECT_RANGE.1).contains(&aspect) {
        return Err((
            "intrinsics.fy",
            format!(
                "fy / fx = {aspect:.3} is implausible (pixels are near square: {}–{})",
                ASPECT_RANGE.0, ASPECT_RANGE.1
            ),
        ));
    }
    for (field, c, size) in [("intrinsics.cx", i.cx, w), ("intrinsics.cy", i.cy, h)] {
        if !(-size..=2.0 * size).contains(&c) {
            return Err((
                field,
                format!(
                    "principal point {c} px is far outside the image (0–{size} px; at most one image size beyond either edge is plausible)"
                ),
            ));
        }
    }
    let d = cam.distortion;
    for (field, p) in [("distortion.p1", d.p1), ("distortion.p2", d.p2)] {
        if p.abs() > MAX_TANGENTIAL {
            return Err((
                field,
                format!("{p} is implausible for a lens (|p| ≤ {MAX_TANGENTIAL}; real lenses: about 0.001)"),
            ));
        }
    }
    // The normalised radius of the image corner farthest from the principal point.
    let dx = (w - i.cx).abs().max(i.cx.abs()) / i.fx;
    let dy = (h - i.cy).abs().max(i.cy.abs()) / i.fy;
    let r2 = dx * dx + dy * dy;
    let factor = 1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
    let (lo, hi) = RADIAL_FACTOR_RANGE;
    if !(lo..=hi).contains(&factor) {
        return Err((
            "distortion.k1",
            format!(
                "k1 {}, k2 {}, k3 {} scale the radius at the image corner (r = {:.3}) by {factor:.4e}: implausible for a lens ({lo}–{hi}; coefficients in other units, or corrupt?)",
                d.k1,
                d.k2,
                d.k3,
                r2.sqrt()
            ),
        ));
    }
    Ok(())
}

impl CameraRig {
    /// A rig from cameras, with the current schema tag.
    pub fn new(cameras: Vec<Camera>) -> Self {
        Self {
            schema: RIG_SCHEMA.to_owned(),
            cameras,
        }
    }

    /// Index of a camera by name.
    pub fn camera_index(&self, name: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.name == name)
    }

    /// Checks every field a projection relies on, naming the camera and field at fault.
    pub fn validate(&self) -> Result<(), RigError> {
        if self.schema != RIG_SCHEMA {
            return Err(RigError::Schema {
                found: self.schema.clone(),
                expected: RIG_SCHEMA,
            });
        }
        if self.cameras.is_empty() {
            return Err(RigError::NoCameras);
        }
        for (index, cam) in self.cameras.iter().enumerate() {
            let bad = |field: &'static str, what: String| RigError::Invalid {
                camera: if cam.name.is_empty() {
                    format!("#{index}")
                } else {
                    cam.name.clone()
                },
                field,
                what,
            };
            if cam.name.trim().is_empty() {
                return Err(bad("name", "is empty".into()));
            }
            if let Some(other) = self.cameras[..index].iter().find(|c| c.name == cam.name) {
                return Err(bad("name", format!("is used twice ({})", other.name)));
            }
            let [w, h] = cam.image_size_px;
            if w == 0 || h == 0 {
                return Err(bad("image_size_px", format!("{w}×{h} has a zero side")));
            }
            let i = cam.intrinsics;
            for (field, v) in [("intrinsics.fx", i.fx), ("intrinsics.fy", i.fy)] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(field, format!("must be a positive number, got {v}")));
                }
            }
            for (field, v) in [("intrinsics.cx", i.cx), ("intrinsics.cy", i.cy)] {
                if !v.is_finite() {
                    return Err(bad(field, format!("must be finite, got {v}")));
                }
            }
            let d = cam.distortion;
            for (field, v) in [
                ("distortion.k1", d.k1),
                ("distortion.k2", d.k2),
                ("distortion.p1", d.p1),
                ("distortion.p2", d.p2),
                ("distortion.k3", d.k3),
            ] {
                if !v.is_finite() {
                    return Err(bad(field, format!("must be finite, got {v}")));
                }
            }
            plausible_lens(cam).map_err(|(field, what)| bad(field, what))?;
            let q = cam.world_from_camera.rotation_xyzw;
            if !q.is_finite() || (q.length() - 1.0).abs() > 1e-6 {
                return Err(bad(
                    "world_from_camera.rotation_xyzw",
                    format!("must be a unit quaternion, has length {}", q.length()),
                ));
            }
            if !cam.world_from_camera.translation_m.is_finite() {
                return Err(bad(
                    "world_from_camera.translation_m",
                    "must be finite".into(),
                ));
            }
            for other in &self.cameras[..index] {
                let gap = (other.center_in_world() - cam.center_in_world()).length();
                if gap < MIN_CAMERA_SEPARATION_M {
                    return Err(bad(
                        "world_from_camera.translation_m",
                        format!(
                            "centre coincides with camera {} ({:.3} mm apart)",
                            other.name,
                            gap * 1e3
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Parses and validates `rig.json` text.
    pub fn from_json(text: &str) -> Result<Self, RigError> {
        let rig: Self = serde_json::from_str(text).map_err(|e| RigError::Parse {
            line: e.line(),
            column: e.column(),
            what: e.to_string(),
        })?;
        rig.validate()?;
        Ok(rig)
    }

    /// Serialises to pretty `rig.json` text (f64 values round-trip exactly).
    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Distortion, Intrinsics, RigidTransform};
    use glam::DVec3;

    fn camera(name: &str, x: f64) -> Camera {
        Camera {
            name: name.into(),
            image_size_px: [640, 480],
            intrinsics: Intrinsics {
                fx: 500.0,
                fy: 500.0,
                cx: 320.0,
                cy: 240.0,
            },
            distortion: Distortion::default(),
            world_from_camera: RigidTransform {
                translation_m: DVec3::new(x, 0.0, 0.0),
                ..RigidTransform::IDENTITY
            },
        }
    }

    #[test]
    fn json_round_trip_is_exact() {
        let mut rig = CameraRig::new(vec![camera("a", 0.0), camera("b", 1.0)]);
        rig.cameras[1].distortion.k1 = 0.1 + 0.2;
        let back = CameraRig::from_json(&rig.to_json()).expect("valid");
        assert_eq!(back, rig);
    }

    #[test]
    fn validate_names_camera_and_field() {
        let mut rig = CameraRig::new(vec![camera("a", 0.0), camera("b", 1.0)]);
        rig.cameras[1].intrinsics.fx = -1.0;
        let e = rig.validate().expect_err("invalid").to_string();
        assert!(e.contains("camera b") && e.contains("intrinsics.fx"), "{e}");
    }

    #[test]
    fn rejects_coincident_cameras() {
        let rig = CameraRig::new(vec![camera("a", 0.0), camera("b", 0.0)]);
        let e = rig.validate().expect_err("degenerate").to_string();
        assert!(e.contains("coincides with camera a"), "{e}");
    }

    #[test]
    fn rejects_duplicate_names_and_bad_schema() {
        let rig = CameraRig::new(vec![camera("a", 0.0), camera("a", 1.0)]);
        assert!(rig.validate().is_err());
        let mut rig = CameraRig::new(vec![camera("a", 0.0)]);
        rig.schema = "other".into();
        assert!(matches!(rig.validate(), Err(RigError::Schema { .. })));
    }

    #[test]
    fn truncated_and_corrupted_json_give_line_numbers() {
        let text = CameraRig::new(vec![camera("a", 0.0)]).to_json();
        for cut in (0..text.len()).step_by(7) {
            let e = CameraRig::from_json(&text[..cut]).expect_err("truncated");
            assert!(matches!(e, RigError::Parse { .. }), "{e}");
        }
        let corrupted = text.replace("\"fx\": 500.0", "\"fx\": \"x\"");
        let e = CameraRig::from_json(&corrupted).expect_err("corrupt");
        assert!(e.to_string().contains("line"), "{e}");
        let nan = text.replace("\"fy\": 500.0", "\"fy\": 0.0");
        assert!(CameraRig::from_json(&nan).is_err());
    }
}
