//! Body motion that drives a synthetic capture: a joint hierarchy whose rest frames are
//! aligned with the world axes (as in BVH), animated by local rotations and a root path.
//!
//! The rest pose faces +X with +Y to the subject's left and +Z up. Motion comes from a BVH
//! file (CMU's, converted from Y up in [`crate::io::axes`]) or from [`procedural_walk`].

use glam::{DQuat, DVec3};

pub use crate::io::bvh::MotionError;
pub use crate::skeleton::body::{walker_joints, BodyJoint, Motion};

/// Rotation about the body's lateral axis (+Y); negative angles swing a hanging limb forward.
fn pitch(a: f64) -> DQuat {
    DQuat::from_rotation_y(a)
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
