//! Body motion that drives a synthetic capture: a joint hierarchy whose rest frames are
//! aligned with the world axes (as in BVH), animated by local rotations and a root path.
//!
//! The rest pose faces +X with +Y to the subject's left and +Z up. Motion comes from a BVH
//! file (CMU's, converted from Y up in [`crate::io::axes`]) or from [`procedural_walk`].

use glam::{DAffine3, DQuat, DVec3};
use serde::Serialize;

use crate::io::axes;
use crate::io::bvh::{Bvh, BvhChannel};

/// A joint of the body hierarchy.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BodyJoint {
    /// Joint name (CMU BVH naming: `Hips`, `LeftHip`, `LeftKnee`, …).
    pub name: String,
    /// Parent joint index; parents come before children.
    pub parent: Option<usize>,
    /// Translation of `parent_from_joint` in the rest pose, metres.
    pub offset_m: DVec3,
    /// End-site offset for a leaf joint, metres.
    pub end_site_m: Option<DVec3>,
}

/// An animated body: per frame, the root's world position and every joint's local rotation.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// The hierarchy.
    pub joints: Vec<BodyJoint>,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Root joint position in the world, per frame, metres.
    pub root_translation_m: Vec<DVec3>,
    /// Local rotation (`parent_from_joint`), frames × joints, row-major.
    pub local_rotations: Vec<DQuat>,
}

/// Why a motion could not be built.
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// The BVH file uses what we do not model.
    #[error("BVH joint {joint}: {what}")]
    Unsupported {
        /// Joint name.
        joint: String,
        /// What is not supported.
        what: String,
    },
    /// The motion has no frames in the requested range.
    #[error("the motion has no frames (start frame {start}, {available} available)")]
    Empty {
        /// First frame asked for.
        start: usize,
        /// Frames in the file.
        available: usize,
    },
}

impl Motion {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.root_translation_m.len()
    }

    /// Index of a joint by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Local rotations of one frame (empty when out of range).
    pub fn frame_rotations(&self, frame: usize) -> &[DQuat] {
        let n = self.joints.len();
        self.local_rotations
            .get(frame * n..(frame + 1) * n)
            .unwrap_or(&[])
    }

    /// `world_from_joint` for every joint at a frame (rest pose when out of range).
    pub fn world_from_joints(&self, frame: usize) -> Vec<DAffine3> {
        let rotations = self.frame_rotations(frame);
        let root = self
            .root_translation_m
            .get(frame)
            .copied()
            .unwrap_or(DVec3::ZERO);
        let mut out: Vec<DAffine3> = Vec::with_capacity(self.joints.len());
        for (j, joint) in self.joints.iter().enumerate() {
            let rotation = rotations.get(j).copied().unwrap_or(DQuat::IDENTITY);
            let local = match joint.parent {
                None => DAffine3::from_rotation_translation(rotation, root),
                Some(_) => DAffine3::from_rotation_translation(rotation, joint.offset_m),
            };
            let world = match joint.parent.and_then(|p| out.get(p)) {
                Some(parent) => *parent * local,
                None => local,
            };
            out.push(world);
        }
        out
    }

    /// `world_from_joint` of the rest pose with the root at the origin.
    pub fn rest_world_from_joints(&self) -> Vec<DAffine3> {
        let mut out: Vec<DAffine3> = Vec::with_capacity(self.joints.len());
        for joint in &self.joints {
            let world = match joint.parent.and_then(|p| out.get(p)) {
                Some(parent) => *parent * DAffine3::from_translation(joint.offset_m),
                None => DAffine3::IDENTITY,
            };
            out.push(world);
        }
        out
    }

    /// Converts a BVH motion (Y up, file units) to a Z-up motion in metres, keeping frames
    /// `start..start + max_frames`. Position channels are honoured on the root only.
    /// With `center`, the root path is shifted so that its horizontal extent is centred on
    /// the origin (and its first frame's height is kept).
    pub fn from_bvh(
        bvh: &Bvh,
        scale_m_per_unit: f64,
        start: usize,
        max_frames: usize,
        center: bool,
    ) -> Result<Self, MotionError> {
        let is_position = |c: &BvhChannel| {
            matches!(
                c,
                BvhChannel::Xposition | BvhChannel::Yposition | BvhChannel::Zposition
            )
        };
        let joints: Vec<BodyJoint> = bvh
            .joints
            .iter()
            .map(|j| BodyJoint {
                name: j.name.clone(),
                parent: j.parent,
                offset_m: axes::vec_zup_from_yup(j.offset) * scale_m_per_unit,
                end_site_m: j
                    .end_site
                    .map(|e| axes::vec_zup_from_yup(e) * scale_m_per_unit),
            })
            .collect();
        for j in bvh.joints.iter().filter(|j| j.parent.is_some()) {
            if j.channels.iter().any(is_position) {
                return Err(MotionError::Unsupported {
                    joint: j.name.clone(),
                    what: "position channels on a non-root joint".into(),
                });
            }
        }
        let end = bvh.frame_count.min(start.saturating_add(max_frames));
        if start >= end {
            return Err(MotionError::Empty {
                start,
                available: bvh.frame_count,
            });
        }
        let mut root_translation_m = Vec::with_capacity(end - start);
        let mut local_rotations = Vec::with_capacity((end - start) * joints.len());
        for frame in start..end {
            for (j, joint) in bvh.joints.iter().enumerate() {
                let local = bvh
                    .parent_from_joint(frame, j)
                    .unwrap_or(DAffine3::IDENTITY);
                let (_, rotation, translation) = local.to_scale_rotation_translation();
                local_rotations.push(axes::rot_zup_from_yup(rotation.normalize()));
                if joint.parent.is_none() {
                    root_translation_m.push(axes::vec_zup_from_yup(translation) * scale_m_per_unit);
                }
            }
        }
        let mut motion = Self {
            joints,
            rate_hz: 1.0 / bvh.frame_time_secs,
            root_translation_m,
            local_rotations,
        };
        if center {
            motion.center_horizontally();
        }
        Ok(motion)
    }

    /// Shifts the root path so that its horizontal bounding box is centred on the origin.
    pub fn center_horizontally(&mut self) {
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for p in &self.root_translation_m {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        if lo.is_finite() && hi.is_finite() {
            let shift = DVec3::new(-(lo.x + hi.x) / 2.0, -(lo.y + hi.y) / 2.0, 0.0);
            for p in &mut self.root_translation_m {
                *p += shift;
            }
        }
    }
}

/// Rotation about the body's lateral axis (+Y); negative angles swing a hanging limb forward.
fn pitch(a: f64) -> DQuat {
    DQuat::from_rotation_y(a)
}

/// The hierarchy of the procedural walker: CMU joint names, adult proportions (1.75 m).
pub fn walker_joints() -> Vec<BodyJoint> {
    let mut joints: Vec<BodyJoint> = Vec::new();
    let mut add = |name: &str, parent: Option<&str>, offset: [f64; 3], end: Option<[f64; 3]>| {
        let parent = parent.and_then(|p| joints.iter().position(|j| j.name == p));
        joints.push(BodyJoint {
            name: name.to_owned(),
            parent,
            offset_m: DVec3::from_array(offset),
            end_site_m: end.map(DVec3::from_array),
        });
    };
    add("Hips", None, [0.0, 0.0, 0.0], None);
    for (side, s) in [("Left", 1.0), ("Right", -1.0)] {
        add(
            &format!("{side}Hip"),
            Some("Hips"),
            [0.03, 0.09 * s, -0.09],
            None,
        );
        add(
            &format!("{side}Knee"),
            Some(&format!("{side}Hip")),
            [0.0, 0.0, -0.42],
            None,
        );
        add(
            &format!("{side}Ankle"),
            Some(&format!("{side}Knee")),
            [0.0, 0.0, -0.40],
            None,
        );
        add(
            &format!("{side}Toe"),
            Some(&format!("{side}Ankle")),
            [0.13, 0.0, -0.06],
            Some([0.06, 0.0, 0.0]),
        );
    }
    add("lowerback", Some("Hips"), [0.0, 0.0, 0.0], None);
    add("Chest", Some("lowerback"), [0.0, 0.0, 0.11], None);
    add("Chest2", Some("Chest"), [0.0, 0.0, 0.11], None);
    add("lowerneck", Some("Chest2"), [0.0, 0.0, 0.0], None);
    add("Neck", Some("lowerneck"), [0.0, 0.0, 0.09], None);
    add(
        "Head",
        Some("Neck"),
        [0.0, 0.0, 0.09],
        Some([0.0, 0.0, 0.10]),
    );
    for (side, s, hand, fingers) in [
        ("Left", 1.0, "lhand", "LFingers"),
        ("Right", -1.0, "rhand", "RFingers"),
    ] {
        add(
            &format!("{side}Collar"),
            Some("Chest2"),
            [0.0, 0.0, 0.0],
            None,
        );
        add(
            &format!("{side}Shoulder"),
            Some(&format!("{side}Collar")),
            [0.0, 0.17 * s, 0.08],
            None,
        );
        add(
            &format!("{side}Elbow"),
            Some(&format!("{side}Shoulder")),
            [0.0, 0.0, -0.27],
            None,
        );
        add(
            &format!("{side}Wrist"),
            Some(&format!("{side}Elbow")),
            [0.0, 0.0, -0.25],
            None,
        );
        add(hand, Some(&format!("{side}Wrist")), [0.0, 0.0, 0.0], None);
        add(
            fingers,
            Some(hand),
            [0.0, 0.0, -0.08],
            Some([0.0, 0.0, -0.03]),
        );
    }
    joints
}

/// A procedural walk on a circle of radius 1.5 m around the origin at 1.1 m/s, with hip,
/// knee, ankle, spine, arm and head motion; deterministic (no random numbers).
pub fn procedural_walk(duration_secs: f64, rate_hz: f64) -> Motion {
    let joints = walker_joints();
    let index = |name: &str| joints.iter().position(|j| j.name == name);
    let frames = (duration_secs * rate_hz).round().max(1.0) as usize;
    let n = joints.len();
    let (radius_m, speed_mps, stride_secs) = (1.5, 1.1, 1.1);
    let mut root_translation_m = Vec::with_capacity(frames);
    let mut local_rotations = vec![DQuat::IDENTITY; frames * n];
    for f in 0..frames {
        let t = f as f64 / rate_hz;
        let phase = std::f64::consts::TAU * t / stride_secs;
        let around = speed_mps * t / radius_m;
        // Counter-clockwise circle: heading is the tangent, 90° ahead of the radius.
        let heading = around + std::f64::consts::FRAC_PI_2;
        let bob = 0.015 * (2.0 * phase).cos();
        root_translation_m.push(DVec3::new(
            radius_m * around.cos(),
            radius_m * around.sin(),
            0.99 + bob,
        ));
        let slow = (0.37 * t).sin();
        let rot = &mut local_rotations[f * n..(f + 1) * n];
        let mut set = |name: &str, q: DQuat| {
            if let Some(j) = index(name) {
                rot[j] = q;
            }
        };
        set(
            "Hips",
            DQuat::from_rotation_z(heading + 0.08 * phase.sin())
                * DQuat::from_rotation_x(0.04 * phase.cos())
                * pitch(0.05 + 0.02 * slow),
        );
        set(
            "Chest",
            DQuat::from_rotation_z(-0.06 * phase.sin()) * pitch(0.03 * slow),
        );
        set("Chest2", DQuat::from_rotation_x(0.03 * (phase + 0.4).cos()));
        set(
            "Head",
            pitch(0.1 * (0.5 * t).sin()) * DQuat::from_rotation_z(0.25 * (0.23 * t).sin()),
        );
        for (side, s, offset) in [("Left", 1.0, 0.0), ("Right", -1.0, std::f64::consts::PI)] {
            let p = phase + offset;
            let hip = 0.38 * p.sin() + 0.05;
            let knee = 0.08 + 0.9 * (0.5 + 0.5 * (p + 1.9).sin()).powi(3);
            let ankle = 0.22 * (p - 0.6).sin();
            set(
                &format!("{side}Hip"),
                pitch(-hip) * DQuat::from_rotation_x(0.04 * s * (p + 0.5).cos()),
            );
            set(&format!("{side}Knee"), pitch(knee));
            set(&format!("{side}Ankle"), pitch(ankle - 0.05));
            set(
                &format!("{side}Toe"),
                pitch(-0.3 * (0.5 + 0.5 * (p - 1.0).sin()).powi(4)),
            );
            // Arms swing against the same-side leg.
            let arm = 0.35 * p.sin();
            set(
                &format!("{side}Shoulder"),
                DQuat::from_rotation_x(s * (0.12 + 0.03 * slow)) * pitch(arm),
            );
            set(
                &format!("{side}Elbow"),
                pitch(-(0.45 + 0.25 * (p + 0.3).sin())),
            );
            set(
                &format!("{side}Wrist"),
                DQuat::from_rotation_x(s * 0.1 * (p).cos()),
            );
        }
    }
    Motion {
        joints,
        rate_hz,
        root_translation_m,
        local_rotations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walker_stays_in_the_volume_and_bones_are_rigid() {
        let m = procedural_walk(10.0, 120.0);
        assert_eq!(m.frame_count(), 1200);
        let knee = m.joint("LeftKnee").expect("knee");
        let hip = m.joint("LeftHip").expect("hip");
        let toe = m.joint("LeftToe").expect("toe");
        for f in (0..m.frame_count()).step_by(17) {
            let w = m.world_from_joints(f);
            let thigh = (w[knee].translation - w[hip].translation).length();
            assert!((thigh - 0.42).abs() < 1e-12);
            let root = w[0].translation;
            assert!(root.truncate().length() < 1.6);
            // Feet stay near the floor.
            assert!(
                w[toe].translation.z > -0.05 && w[toe].translation.z < 0.4,
                "{}",
                w[toe].translation
            );
        }
    }
}
