//! The body a skeleton is built from: a joint hierarchy whose rest frames are aligned with
//! the world axes (as in BVH), animated by local rotations and a root path, and the default
//! adult body ([`walker_joints`]).
//!
//! The rest pose faces +X with +Y to the subject's left and +Z up. A motion comes from a BVH
//! file ([`crate::io::bvh::motion_from_bvh`]) or from the synthetic generator's walk.

use glam::{DAffine3, DQuat, DVec3};
use serde::Serialize;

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
/// The default body: the hierarchy of the procedural walker, CMU joint names, adult proportions (1.75 m).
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
