//! Capsules approximating the body for occlusion, around the marker set of
//! [`crate::skeleton::markers`] (re-exported here for the generator's callers).

use glam::{DAffine3, DVec3};

use super::body::Motion;
pub use crate::skeleton::markers::{plug_in_gait, MarkerDef, MissingJoint};

/// A capsule around a bone: the points within `radius_m` of the segment between two
/// joint-frame points, both expressed in the frame of `joint`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// Joint whose frame the end points are in.
    pub joint: usize,
    /// First end, in the joint's frame.
    pub a: DVec3,
    /// Second end, in the joint's frame.
    pub b: DVec3,
    /// Radius, metres.
    pub radius_m: f64,
}

/// Capsules around the torso, pelvis, head, neck and limbs, for occlusion. Bones whose
/// joints the body lacks are skipped.
pub fn body_capsules(motion: &Motion) -> Vec<Capsule> {
    let rest = motion.rest_world_from_joints();
    let mut out = Vec::new();
    let mut bone = |from: &str, to: &str, radius_m: f64| {
        if let (Some(a), Some(b)) = (motion.joint(from), motion.joint(to)) {
            let to_a = rest[a].inverse();
            out.push(Capsule {
                joint: a,
                a: DVec3::ZERO,
                b: to_a.transform_point3(rest[b].translation),
                radius_m,
            });
        }
    };
    bone("Hips", "Chest2", 0.10);
    bone("LeftHip", "RightHip", 0.07);
    bone("Neck", "Head", 0.05);
    for side in ["Left", "Right"] {
        bone(&format!("{side}Hip"), &format!("{side}Knee"), 0.06);
        bone(&format!("{side}Knee"), &format!("{side}Ankle"), 0.045);
        bone(&format!("{side}Ankle"), &format!("{side}Toe"), 0.035);
        bone(&format!("{side}Shoulder"), &format!("{side}Elbow"), 0.04);
        bone(&format!("{side}Elbow"), &format!("{side}Wrist"), 0.032);
    }
    if let Some(head) = motion.joint("Head") {
        let top = motion.joints[head]
            .end_site_m
            .unwrap_or(DVec3::new(0.0, 0.0, 0.1));
        out.push(Capsule {
            joint: head,
            a: DVec3::new(0.0, 0.0, 0.02),
            b: top * 0.8,
            radius_m: 0.08,
        });
    }
    out
}

/// For each marker, the capsules it is not tested against: those it sits inside or on
/// (within 5 mm of the surface) in the rest pose, which a real body could not hide it behind.
pub fn capsule_exclusions(
    motion: &Motion,
    markers: &[MarkerDef],
    capsules: &[Capsule],
) -> Vec<Vec<bool>> {
    let rest = motion.rest_world_from_joints();
    markers
        .iter()
        .map(|m| {
            let p = rest[m.joint].transform_point3(m.joint_from_marker_m);
            capsules
                .iter()
                .map(|c| {
                    let (a, b) = capsule_in_world(c, &rest);
                    point_segment_distance(p, a, b) < c.radius_m + 0.005
                })
                .collect()
        })
        .collect()
}

/// A capsule's end points in the world.
pub fn capsule_in_world(c: &Capsule, world_from_joints: &[DAffine3]) -> (DVec3, DVec3) {
    let w = world_from_joints
        .get(c.joint)
        .copied()
        .unwrap_or(DAffine3::IDENTITY);
    (w.transform_point3(c.a), w.transform_point3(c.b))
}

/// Distance from a point to a segment.
pub fn point_segment_distance(p: DVec3, a: DVec3, b: DVec3) -> f64 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).length()
}

/// Smallest distance between segments `[p0, p1]` and `[q0, q1]` (Ericson, Real-Time
/// Collision Detection, §5.1.9).
pub fn segment_segment_distance(p0: DVec3, p1: DVec3, q0: DVec3, q1: DVec3) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.length_squared();
    let e = d2.length_squared();
    let f = d2.dot(r);
    let eps = 1e-18;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p0 + d1 * s) - (q0 + d2 * t)).length()
}

#[cfg(test)]
mod tests {
    use super::super::body::procedural_walk;
    use super::*;

    #[test]
    fn plug_in_gait_has_39_unique_markers_outside_the_body() {
        let m = procedural_walk(1.0, 60.0);
        let markers = plug_in_gait(&m).expect("places");
        assert_eq!(markers.len(), 39);
        let mut names: Vec<_> = markers.iter().map(|m| m.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), 39);
        for n in [
            "LASI", "RASI", "LPSI", "LTHI", "LKNE", "LTIB", "LANK", "LHEE", "LTOE", "C7", "CLAV",
            "STRN", "LSHO", "LELB", "LWRA", "LWRB", "LFIN", "RFHD",
        ] {
            assert!(names.contains(&n), "{n}");
        }
        let capsules = body_capsules(&m);
        let excl = capsule_exclusions(&m, &markers, &capsules);
        // Each marker is excluded from at most the one or two capsules it sits on.
        for (mk, e) in markers.iter().zip(&excl) {
            assert!(e.iter().filter(|x| **x).count() <= 2, "{}", mk.name);
        }
    }

    #[test]
    fn segment_distance_cases() {
        let d = segment_segment_distance(
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.5, 1.0, -1.0),
            DVec3::new(0.5, 1.0, 1.0),
        );
        assert!((d - 1.0).abs() < 1e-12);
        let d = segment_segment_distance(
            DVec3::ZERO,
            DVec3::X,
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(3.0, 0.0, 0.0),
        );
        assert!((d - 1.0).abs() < 1e-12);
    }
}
