//! A full-body marker set modelled on the Vicon Plug-in Gait layout (39 markers), placed
//! on a body's rest pose ([`Motion`]); the default skeleton is built from it.

use glam::DVec3;
use serde::Serialize;

use super::body::Motion;

/// A marker rigidly attached to a joint's frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MarkerDef {
    /// Plug-in Gait name (`LASI`, `RKNE`, …).
    pub name: String,
    /// Joint index in the motion's hierarchy.
    pub joint: usize,
    /// The marker in the joint's frame, metres (`joint_from_marker` translation).
    pub joint_from_marker_m: DVec3,
}
/// Where a marker sits, relative to rest-pose landmarks.
struct Placement {
    name: &'static str,
    attach: &'static str,
    /// Landmark: a joint, or the point `t` of the way from one joint to another.
    from: &'static str,
    to: Option<(&'static str, f64)>,
    /// (forward, lateral-outward, up) offset, metres.
    offset: [f64; 3],
}

const fn p(
    name: &'static str,
    attach: &'static str,
    from: &'static str,
    to: Option<(&'static str, f64)>,
    offset: [f64; 3],
) -> Placement {
    Placement {
        name,
        attach,
        from,
        to,
        offset,
    }
}

/// Joint-name substitution for one side: `L`/`Left`/`l` for the left.
fn side_name(template: &str, left: bool) -> String {
    let (long, short, lower) = if left {
        ("Left", "L", "l")
    } else {
        ("Right", "R", "r")
    };
    template
        .replace("{Side}", long)
        .replace("{S}", short)
        .replace("{s}", lower)
}

const CENTRAL: &[Placement] = &[
    p("C7", "lowerneck", "Neck", None, [-0.07, 0.0, 0.0]),
    p("T10", "Chest", "Chest2", None, [-0.11, 0.0, -0.06]),
    p("CLAV", "lowerneck", "Neck", None, [0.06, 0.0, -0.04]),
    p("STRN", "Chest", "Chest2", None, [0.11, 0.0, -0.07]),
    // RBAK is the asymmetric marker that tells left from right.
    p("RBAK", "Chest2", "Chest2", None, [-0.10, -0.09, 0.02]),
];

const SIDED: &[Placement] = &[
    p("{S}FHD", "Head", "Head", None, [0.08, 0.05, 0.06]),
    p("{S}BHD", "Head", "Head", None, [-0.09, 0.05, 0.07]),
    p(
        "{S}SHO",
        "{Side}Collar",
        "{Side}Shoulder",
        None,
        [0.0, 0.0, 0.05],
    ),
    p(
        "{S}UPA",
        "{Side}Shoulder",
        "{Side}Shoulder",
        Some(("{Side}Elbow", 0.5)),
        [-0.01, 0.045, 0.0],
    ),
    p(
        "{S}ELB",
        "{Side}Shoulder",
        "{Side}Elbow",
        None,
        [-0.02, 0.04, 0.0],
    ),
    p(
        "{S}FRM",
        "{Side}Elbow",
        "{Side}Elbow",
        Some(("{Side}Wrist", 0.5)),
        [0.0, 0.04, 0.0],
    ),
    p(
        "{S}WRA",
        "{Side}Elbow",
        "{Side}Wrist",
        None,
        [0.03, 0.0, 0.0],
    ),
    p(
        "{S}WRB",
        "{Side}Elbow",
        "{Side}Wrist",
        None,
        [-0.03, 0.0, 0.0],
    ),
    p("{S}FIN", "{s}hand", "{S}Fingers", None, [0.0, 0.015, 0.0]),
    p("{S}ASI", "Hips", "Hips", None, [0.10, 0.12, 0.0]),
    p("{S}PSI", "Hips", "Hips", None, [-0.10, 0.05, 0.02]),
    p(
        "{S}THI",
        "{Side}Hip",
        "{Side}Hip",
        Some(("{Side}Knee", 0.55)),
        [0.0, 0.075, 0.0],
    ),
    p("{S}KNE", "{Side}Hip", "{Side}Knee", None, [0.0, 0.05, 0.0]),
    p(
        "{S}TIB",
        "{Side}Knee",
        "{Side}Knee",
        Some(("{Side}Ankle", 0.55)),
        [0.0, 0.06, 0.0],
    ),
    p(
        "{S}ANK",
        "{Side}Knee",
        "{Side}Ankle",
        None,
        [0.0, 0.04, 0.0],
    ),
    p(
        "{S}HEE",
        "{Side}Ankle",
        "{Side}Ankle",
        None,
        [-0.06, 0.0, -0.03],
    ),
    p("{S}TOE", "{Side}Ankle", "{Side}Toe", None, [0.0, 0.0, 0.02]),
];

/// Why a marker set could not be placed on a motion.
#[derive(Debug, thiserror::Error)]
#[error("marker {marker}: the body has no joint {joint:?}")]
pub struct MissingJoint {
    /// Marker name.
    pub marker: String,
    /// Joint it needs.
    pub joint: String,
}

/// The Plug-in-Gait-like marker set placed on the motion's rest pose. Needs the CMU joint
/// names (`Hips`, `LeftHip`, `LeftKnee`, `LeftAnkle`, `LeftToe`, `Chest`, `Chest2`,
/// `lowerneck`, `Neck`, `Head`, `LeftCollar`, `LeftShoulder`, `LeftElbow`, `LeftWrist`,
/// `lhand`, `LFingers` and their right twins).
pub fn plug_in_gait(motion: &Motion) -> Result<Vec<MarkerDef>, MissingJoint> {
    let rest = motion.rest_world_from_joints();
    let find = |marker: &str, joint: &str| {
        motion.joint(joint).ok_or_else(|| MissingJoint {
            marker: marker.to_owned(),
            joint: joint.to_owned(),
        })
    };
    let mut out = Vec::new();
    let mut place = |pl: &Placement, left: Option<bool>| -> Result<(), MissingJoint> {
        let sub = |s: &str| left.map_or_else(|| s.to_owned(), |l| side_name(s, l));
        let name = sub(pl.name);
        let attach = find(&name, &sub(pl.attach))?;
        let from = rest[find(&name, &sub(pl.from))?].translation;
        let landmark = match pl.to {
            Some((to, t)) => from.lerp(rest[find(&name, &sub(to))?].translation, t),
            None => from,
        };
        let outward = if left == Some(false) { -1.0 } else { 1.0 };
        let [fwd, lat, up] = pl.offset;
        let in_world = landmark + DVec3::new(fwd, lat * outward, up);
        out.push(MarkerDef {
            name,
            joint: attach,
            joint_from_marker_m: rest[attach].inverse().transform_point3(in_world),
        });
        Ok(())
    };
    for pl in CENTRAL {
        place(pl, None)?;
    }
    for left in [true, false] {
        for pl in SIDED {
            place(pl, Some(left))?;
        }
    }
    Ok(out)
}
