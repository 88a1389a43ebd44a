//! Joint mapping by name: every rig family's joint names resolve to one canonical set, the
//! VRM humanoid bone names (`hips`, `leftUpperLeg`, …), and source and target joints that
//! resolve to the same canonical bone are paired.
//!
//! Families: ours (`Hips`, `LeftHip`, `Chest2`, …), Mixamo (`mixamorig:Hips`, any
//! `mixamorigN:` or `mixamorig_` prefix), Rigify deform bones (`DEF-thigh.L`), Unreal's
//! mannequin (`pelvis`, `thigh_l`), VRM humanoid (`J_Bip_L_UpperLeg`, or the canonical names
//! themselves). A mapping file overrides or adds pairs.

use std::collections::BTreeMap;

/// `(alias, canonical)`, matched after [`strip_prefix`]; aliases are compared exactly.
const ALIASES: &[(&str, &str)] = &[
    // Ours (the default skeleton's segment names).
    ("Hips", "hips"),
    ("Chest", "spine"),
    ("Chest2", "upperChest"),
    ("Head", "head"),
    ("LeftHip", "leftUpperLeg"),
    ("LeftKnee", "leftLowerLeg"),
    ("LeftAnkle", "leftFoot"),
    ("LeftToe", "leftToes"),
    ("LeftShoulder", "leftUpperArm"),
    ("LeftElbow", "leftLowerArm"),
    ("LeftWrist", "leftHand"),
    ("RightHip", "rightUpperLeg"),
    ("RightKnee", "rightLowerLeg"),
    ("RightAnkle", "rightFoot"),
    ("RightToe", "rightToes"),
    ("RightShoulder", "rightUpperArm"),
    ("RightElbow", "rightLowerArm"),
    ("RightWrist", "rightHand"),
    // Mixamo (prefix stripped). Its `LeftShoulder` is the clavicle; ours is the upper arm,
    // so Mixamo names are looked up in their own table first (see `canonical`).
    // Rigify deform bones.
    ("DEF-spine", "hips"),
    ("DEF-spine.001", "spine"),
    ("DEF-spine.002", "chest"),
    ("DEF-spine.003", "upperChest"),
    ("DEF-spine.004", "neck"),
    ("DEF-spine.006", "head"),
    ("DEF-thigh.L", "leftUpperLeg"),
    ("DEF-shin.L", "leftLowerLeg"),
    ("DEF-foot.L", "leftFoot"),
    ("DEF-toe.L", "leftToes"),
    ("DEF-shoulder.L", "leftShoulder"),
    ("DEF-upper_arm.L", "leftUpperArm"),
    ("DEF-forearm.L", "leftLowerArm"),
    ("DEF-hand.L", "leftHand"),
    ("DEF-thigh.R", "rightUpperLeg"),
    ("DEF-shin.R", "rightLowerLeg"),
    ("DEF-foot.R", "rightFoot"),
    ("DEF-toe.R", "rightToes"),
    ("DEF-shoulder.R", "rightShoulder"),
    ("DEF-upper_arm.R", "rightUpperArm"),
    ("DEF-forearm.R", "rightLowerArm"),
    ("DEF-hand.R", "rightHand"),
    // Unreal mannequin.
    ("pelvis", "hips"),
    ("spine_01", "spine"),
    ("spine_02", "chest"),
    ("spine_03", "upperChest"),
    ("neck_01", "neck"),
    ("head", "head"),
    ("thigh_l", "leftUpperLeg"),
    ("calf_l", "leftLowerLeg"),
    ("foot_l", "leftFoot"),
    ("ball_l", "leftToes"),
    ("clavicle_l", "leftShoulder"),
    ("upperarm_l", "leftUpperArm"),
    ("lowerarm_l", "leftLowerArm"),
    ("hand_l", "leftHand"),
    ("thigh_r", "rightUpperLeg"),
    ("calf_r", "rightLowerLeg"),
    ("foot_r", "rightFoot"),
    ("ball_r", "rightToes"),
    ("clavicle_r", "rightShoulder"),
    ("upperarm_r", "rightUpperArm"),
    ("lowerarm_r", "rightLowerArm"),
    ("hand_r", "rightHand"),
    // VRM (VRoid's node names).
    ("J_Bip_C_Hips", "hips"),
    ("J_Bip_C_Spine", "spine"),
    ("J_Bip_C_Chest", "chest"),
    ("J_Bip_C_UpperChest", "upperChest"),
    ("J_Bip_C_Neck", "neck"),
    ("J_Bip_C_Head", "head"),
    ("J_Bip_L_UpperLeg", "leftUpperLeg"),
    ("J_Bip_L_LowerLeg", "leftLowerLeg"),
    ("J_Bip_L_Foot", "leftFoot"),
    ("J_Bip_L_ToeBase", "leftToes"),
    ("J_Bip_L_Shoulder", "leftShoulder"),
    ("J_Bip_L_UpperArm", "leftUpperArm"),
    ("J_Bip_L_LowerArm", "leftLowerArm"),
    ("J_Bip_L_Hand", "leftHand"),
    ("J_Bip_R_UpperLeg", "rightUpperLeg"),
    ("J_Bip_R_LowerLeg", "rightLowerLeg"),
    ("J_Bip_R_Foot", "rightFoot"),
    ("J_Bip_R_ToeBase", "rightToes"),
    ("J_Bip_R_Shoulder", "rightShoulder"),
    ("J_Bip_R_UpperArm", "rightUpperArm"),
    ("J_Bip_R_LowerArm", "rightLowerArm"),
    ("J_Bip_R_Hand", "rightHand"),
];

/// Mixamo's names (after its prefix).
const MIXAMO: &[(&str, &str)] = &[
    ("Hips", "hips"),
    ("Spine", "spine"),
    ("Spine1", "chest"),
    ("Spine2", "upperChest"),
    ("Neck", "neck"),
    ("Head", "head"),
    ("LeftUpLeg", "leftUpperLeg"),
    ("LeftLeg", "leftLowerLeg"),
    ("LeftFoot", "leftFoot"),
    ("LeftToeBase", "leftToes"),
    ("LeftShoulder", "leftShoulder"),
    ("LeftArm", "leftUpperArm"),
    ("LeftForeArm", "leftLowerArm"),
    ("LeftHand", "leftHand"),
    ("RightUpLeg", "rightUpperLeg"),
    ("RightLeg", "rightLowerLeg"),
    ("RightFoot", "rightFoot"),
    ("RightToeBase", "rightToes"),
    ("RightShoulder", "rightShoulder"),
    ("RightArm", "rightUpperArm"),
    ("RightForeArm", "rightLowerArm"),
    ("RightHand", "rightHand"),
];

/// The canonical (VRM humanoid) bones, in the order mappings are printed.
pub const CANONICAL: &[&str] = &[
    "hips",
    "spine",
    "chest",
    "upperChest",
    "neck",
    "head",
    "leftUpperLeg",
    "leftLowerLeg",
    "leftFoot",
    "leftToes",
    "rightUpperLeg",
    "rightLowerLeg",
    "rightFoot",
    "rightToes",
    "leftShoulder",
    "leftUpperArm",
    "leftLowerArm",
    "leftHand",
    "rightShoulder",
    "rightUpperArm",
    "rightLowerArm",
    "rightHand",
];

/// The Mixamo-stripped name, if `name` carries a `mixamorig` prefix.
fn mixamo_name(name: &str) -> Option<&str> {
    let rest = name.strip_prefix("mixamorig")?;
    let rest = rest.trim_start_matches(|c: char| c.is_ascii_digit());
    rest.strip_prefix(':').or_else(|| rest.strip_prefix('_'))
}

/// The canonical bone a joint name stands for, in any known family.
pub fn canonical(name: &str) -> Option<&'static str> {
    if let Some(m) = mixamo_name(name) {
        return MIXAMO.iter().find(|(a, _)| *a == m).map(|(_, c)| *c);
    }
    if let Some(c) = CANONICAL.iter().find(|c| **c == name) {
        return Some(c);
    }
    ALIASES.iter().find(|(a, _)| *a == name).map(|(_, c)| *c)
}

/// A paired joint: the same canonical bone on both rigs.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Pair {
    /// Canonical bone (or `custom` for a mapping-file pair of no known bone).
    pub canonical: String,
    /// Target joint name.
    pub target: String,
    /// Source joint name.
    pub source: String,
}

/// Pairs target joints with source joints by canonical name; `overrides` (target name →
/// source name) replace or add pairs. Sorted in [`CANONICAL`] order, custom pairs last.
pub fn pair_by_name<'a>(
    source: impl IntoIterator<Item = &'a str>,
    target: impl IntoIterator<Item = &'a str>,
    overrides: &BTreeMap<String, String>,
) -> Vec<Pair> {
    let source: Vec<&str> = source.into_iter().collect();
    let mut by_target: BTreeMap<String, Pair> = BTreeMap::new();
    for t in target {
        let Some(c) = canonical(t) else { continue };
        if let Some(s) = source.iter().find(|s| canonical(s) == Some(c)) {
            by_target.insert(
                t.to_owned(),
                Pair {
                    canonical: c.to_owned(),
                    target: t.to_owned(),
                    source: (*s).to_owned(),
                },
            );
        }
    }
    for (t, s) in overrides {
        let c = canonical(t)
            .or_else(|| canonical(s))
            .unwrap_or("custom")
            .to_owned();
        by_target.insert(
            t.clone(),
            Pair {
                canonical: c,
                target: t.clone(),
                source: s.clone(),
            },
        );
    }
    let rank = |c: &str| CANONICAL.iter().position(|x| *x == c).unwrap_or(usize::MAX);
    let mut pairs: Vec<Pair> = by_target.into_values().collect();
    pairs.sort_by(|a, b| (rank(&a.canonical), &a.target).cmp(&(rank(&b.canonical), &b.target)));
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_resolves_the_left_thigh() {
        for name in [
            "LeftHip",
            "mixamorig:LeftUpLeg",
            "mixamorig1:LeftUpLeg",
            "mixamorig_LeftUpLeg",
            "DEF-thigh.L",
            "thigh_l",
            "J_Bip_L_UpperLeg",
            "leftUpperLeg",
        ] {
            assert_eq!(canonical(name), Some("leftUpperLeg"), "{name}");
        }
        // Mixamo's LeftShoulder is the clavicle; ours is the upper arm.
        assert_eq!(canonical("mixamorig:LeftShoulder"), Some("leftShoulder"));
        assert_eq!(canonical("LeftShoulder"), Some("leftUpperArm"));
        assert_eq!(canonical("LeftToe_end"), None);
    }

    #[test]
    fn pairs_ours_with_mixamo_and_applies_overrides() {
        let ours = ["Hips", "LeftHip", "LeftKnee", "Chest", "Chest2"];
        let mixamo = [
            "mixamorig:Hips",
            "mixamorig:LeftUpLeg",
            "mixamorig:LeftLeg",
            "mixamorig:Spine",
            "mixamorig:Spine1",
            "mixamorig:Spine2",
        ];
        let mut overrides = BTreeMap::new();
        overrides.insert("mixamorig:Spine1".to_owned(), "Chest".to_owned());
        let pairs = pair_by_name(ours, mixamo, &overrides);
        let got: Vec<(&str, &str)> = pairs
            .iter()
            .map(|p| (p.target.as_str(), p.source.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("mixamorig:Hips", "Hips"),
                ("mixamorig:Spine", "Chest"),
                ("mixamorig:Spine1", "Chest"),
                ("mixamorig:Spine2", "Chest2"),
                ("mixamorig:LeftUpLeg", "LeftHip"),
                ("mixamorig:LeftLeg", "LeftKnee"),
            ]
        );
    }
}
