//! The default full-body skeleton, built from a body hierarchy (CMU joint names, rest frames
//! aligned with the world, as in [`super::body`]) and a marker set placed on it.
//!
//! Which coordinates it has follows from what the Plug-in-Gait-like markers observe:
//!
//! | segment | joint | markers |
//! | --- | --- | --- |
//! | `Hips` | free (6) | LASI RASI LPSI RPSI |
//! | `Chest`, `Chest2`, `Head` | ball (3) | T10 STRN; RBAK C7 CLAV LSHO RSHO; 4 head |
//! | `{Side}Hip`, `{Side}Knee`, `{Side}Ankle` | ball (3) | THI KNE; TIB ANK; HEE TOE |
//! | `{Side}Shoulder`, `{Side}Elbow` | ball (3) | UPA ELB; FRM WRA WRB |
//! | `{Side}Wrist` | universal (2), axes ⟂ to the hand, ±90° | FIN |
//! | `{Side}Toe`, `{S}Fingers` | fixed | — |
//!
//! Every other body joint (`lowerback`, `lowerneck`, `Neck`, `{Side}Collar`, `lhand`, CMU's
//! `LHipJoint`, thumbs) carries no marker that could tell its rotation from its neighbours',
//! so it is merged into its nearest kept ancestor (its markers and children move onto that
//! segment); a fixed leaf closer than [`MIN_SEGMENT_LENGTH_M`] to its parent is dropped.
//! That is 49 coordinates. A body whose merged joints do not rotate (the procedural walk) is
//! represented exactly; [`truth_coordinates`] maps a body pose onto the coordinates.

use glam::{DAffine3, DQuat, DVec3};

use super::body::Motion;
use super::markers::MarkerDef;
use super::model::{
    Joint, JointKind, Limit, MarkerSpec, SegmentSpec, SkeletonFile, MIN_SEGMENT_LENGTH_M,
    SKELETON_SCHEMA,
};
use super::{Skeleton, SkeletonError};

/// The default skeleton and, per segment, the body joint it stands for.
#[derive(Debug, Clone, PartialEq)]
pub struct BodySkeleton {
    /// The skeleton (markers in the order of the marker set it was built from).
    pub skeleton: Skeleton,
    /// Body joint index of each segment.
    pub body_joint: Vec<usize>,
}

fn kind_for(name: &str) -> Option<&'static str> {
    const BALL: &[&str] = &[
        "Chest",
        "Chest2",
        "Head",
        "LeftHip",
        "RightHip",
        "LeftKnee",
        "RightKnee",
        "LeftAnkle",
        "RightAnkle",
        "LeftShoulder",
        "RightShoulder",
        "LeftElbow",
        "RightElbow",
    ];
    if BALL.contains(&name) {
        Some("ball")
    } else if name == "LeftWrist" || name == "RightWrist" {
        Some("universal")
    } else if ["LeftToe", "RightToe", "LFingers", "RFingers"].contains(&name) {
        Some("fixed")
    } else {
        None
    }
}

/// Builds the default skeleton for a body and the marker set placed on it (see the module
/// doc). The body's rest frames must be world-aligned (as every [`Motion`] is).
pub fn from_motion(motion: &Motion, markers: &[MarkerDef]) -> Result<BodySkeleton, SkeletonError> {
    let rest = motion.rest_world_from_joints();
    let n = motion.joints.len();
    // Kept segment for each body joint (itself or the ancestor it merges into).
    let mut owner: Vec<Option<usize>> = vec![None; n];
    let mut body_joint = Vec::new();
    let mut segments: Vec<SegmentSpec> = Vec::new();
    let position = |j: usize| rest.get(j).map_or(DVec3::ZERO, |w| w.translation);
    for (j, joint) in motion.joints.iter().enumerate() {
        let parent_seg = joint.parent.and_then(|p| owner.get(p).copied().flatten());
        let kind = match (joint.parent, parent_seg) {
            (None, _) => Some(JointKind::Free),
            (Some(_), None) => {
                return Err(SkeletonError::Body {
                    joint: joint.name.clone(),
                    what: "parent comes after the joint".into(),
                })
            }
            (Some(_), Some(_)) => match kind_for(&joint.name) {
                Some("ball") => Some(JointKind::Ball),
                Some("universal") => Some(wrist_joint(motion, markers, j, &rest)),
                Some(_) => Some(JointKind::Fixed),
                None => None,
            },
        };
        let offset = match parent_seg.and_then(|s| body_joint.get(s).copied()) {
            Some(pj) => position(j) - position(pj),
            None => DVec3::ZERO,
        };
        let keep = match &kind {
            Some(JointKind::Free) => true,
            Some(_) => offset.length() >= MIN_SEGMENT_LENGTH_M,
            None => false,
        };
        if keep {
            owner[j] = Some(segments.len());
            body_joint.push(j);
            segments.push(SegmentSpec {
                name: joint.name.clone(),
                parent: parent_seg
                    .and_then(|s| segments.get(s))
                    .map(|s| s.name.clone()),
                joint: Joint {
                    limits: wrist_limits(kind.as_ref()),
                    kind: kind.unwrap_or(JointKind::Fixed),
                    offset_m: offset,
                },
                end_site_m: joint.end_site_m,
            });
        } else {
            owner[j] = parent_seg;
        }
    }
    let mut marker_specs = Vec::with_capacity(markers.len());
    for m in markers {
        let seg = owner
            .get(m.joint)
            .copied()
            .flatten()
            .ok_or_else(|| SkeletonError::Body {
                joint: m.name.clone(),
                what: format!("marker on unknown body joint {}", m.joint),
            })?;
        let seg_joint = body_joint.get(seg).copied().unwrap_or(0);
        let in_world = rest.get(m.joint).map_or(m.joint_from_marker_m, |w| {
            w.transform_point3(m.joint_from_marker_m)
        });
        marker_specs.push(MarkerSpec {
            name: m.name.clone(),
            segment: segments
                .get(seg)
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            segment_from_marker_m: in_world - position(seg_joint),
            weight: 1.0,
        });
    }
    let skeleton = Skeleton::new(&SkeletonFile {
        schema: SKELETON_SCHEMA.to_owned(),
        segments,
        markers: marker_specs,
    })?;
    // Skeleton::new keeps a parent-first file order as it is.
    Ok(BodySkeleton {
        skeleton,
        body_joint,
    })
}

/// ±90° on both wrist angles: a two-axis joint reaches every hand direction twice, and the
/// second solution (the hand turned half a turn about itself) lies beyond these bounds.
fn wrist_limits(kind: Option<&JointKind>) -> Vec<Limit> {
    let quarter = std::f64::consts::FRAC_PI_2;
    match kind {
        Some(JointKind::Universal { .. }) => vec![
            Limit {
                min: -quarter,
                max: quarter
            };
            2
        ],
        _ => Vec::new(),
    }
}

/// A universal wrist whose axes are perpendicular to the hand's bone (wrist to fingers), the
/// first one as close to the body's forward axis (+X) as
/// that allows: the hand's twist about its own direction is what one marker cannot see.
fn wrist_joint(
    motion: &Motion,
    markers: &[MarkerDef],
    wrist: usize,
    rest: &[DAffine3],
) -> JointKind {
    let at = |j: usize| rest.get(j).map_or(DVec3::ZERO, |w| w.translation);
    let is_hand = |j: usize| {
        let mut k = Some(j);
        while let Some(i) = k {
            if i == wrist {
                return true;
            }
            k = motion.joints.get(i).and_then(|x| x.parent);
        }
        false
    };
    let (sum, count) =
        markers
            .iter()
            .filter(|m| is_hand(m.joint))
            .fold((DVec3::ZERO, 0.0), |(s, c), m| {
                let p = rest
                    .get(m.joint)
                    .map_or(DVec3::ZERO, |w| w.transform_point3(m.joint_from_marker_m));
                (s + p, c + 1.0)
            });
    // The hand's bone: towards the farthest joint below the wrist (the fingers), else the
    // hand markers' centroid.
    let bone = (0..motion.joints.len())
        .filter(|&j| j != wrist && is_hand(j))
        .map(|j| at(j) - at(wrist))
        .max_by(|a, b| a.length().total_cmp(&b.length()))
        .and_then(DVec3::try_normalize);
    let hand = bone
        .or_else(|| {
            if count > 0.0 {
                (sum / count - at(wrist)).try_normalize()
            } else {
                None
            }
        })
        .unwrap_or(DVec3::NEG_Z);
    let a0 = (DVec3::X - hand * hand.dot(DVec3::X))
        .try_normalize()
        .unwrap_or(DVec3::Y);
    let a1 = hand.cross(a0).normalize_or_zero();
    JointKind::Universal { axes: [a0, a1] }
}

/// The skeleton coordinates closest to the body's pose at `frame`: per segment, the rotation
/// of its body joint relative to its parent segment's body joint, in the joint's own
/// coordinates (exact when the merged joints do not rotate); the root's translation is the
/// body root's position minus the root offset.
pub fn truth_coordinates(body: &BodySkeleton, motion: &Motion, frame: usize) -> Vec<f64> {
    let world = motion.world_from_joints(frame);
    let rot = |j: usize| {
        world
            .get(j)
            .map_or(DQuat::IDENTITY, |w| DQuat::from_mat3(&w.matrix3))
    };
    let mut q = Vec::with_capacity(body.skeleton.dof_count());
    for (s, seg) in body.skeleton.segments.iter().enumerate() {
        let j = body.body_joint.get(s).copied().unwrap_or(0);
        let local = match seg.parent.and_then(|p| body.body_joint.get(p)) {
            Some(&pj) => rot(pj).inverse() * rot(j),
            None => rot(j),
        };
        let mut c = seg.joint.kind.coordinates_from_rotation(local.normalize());
        if matches!(seg.joint.kind, JointKind::Free) {
            let t = world.get(j).map_or(DVec3::ZERO, |w| w.translation) - seg.joint.offset_m;
            c[0] = t.x;
            c[1] = t.y;
            c[2] = t.z;
        }
        q.extend(c);
    }
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::body::procedural_walk;
    use crate::synthetic::markers::plug_in_gait;

    #[test]
    fn default_skeleton_reproduces_the_walk_markers_exactly() {
        let motion = procedural_walk(2.0, 60.0);
        let markers = plug_in_gait(&motion).expect("places");
        let body = from_motion(&motion, &markers).expect("builds");
        let sk = &body.skeleton;
        assert_eq!(sk.dof_count(), 49);
        assert_eq!(sk.markers.len(), 39);
        let mut w = Vec::new();
        for f in (0..motion.frame_count()).step_by(7) {
            let q = truth_coordinates(&body, &motion, f);
            sk.forward(&q, &mut w);
            let model = sk.markers_in_world(&w);
            let world = motion.world_from_joints(f);
            for (m, def) in markers.iter().enumerate() {
                let truth = world[def.joint].transform_point3(def.joint_from_marker_m);
                assert!((model[m] - truth).length() < 1e-12, "{} at {f}", def.name);
            }
        }
    }
}
