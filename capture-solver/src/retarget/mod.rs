//! Retargeting: a solved take onto another character's skeleton (its own joint names, rest
//! pose, bone rolls and proportions).
//!
//! Entry points: [`mapping::pair_by_name`] pairs joints by name, [`retarget`] transfers the
//! motion. Readers and writers of rigs (GLB, BVH) live in `io`.
//!
//! **Method.** Rotations are transferred as world-frame deltas from each rig's bind pose,
//! after aligning the rest poses by bone directions. For a paired joint with source bind
//! rotation `S₀`, source rotation `S(f)` at frame `f` (world) and target bind rotation `T₀`:
//!
//! `T(f) = S(f) · S₀⁻¹ · A · T₀`,
//!
//! where `A` (world) rotates the target's rest bone directions (towards its nearest paired
//! descendants) onto the source's: the shortest arc for one child, the least-squares
//! rotation (Kabsch) for several (hips, chest), the nearest paired ancestor's `A` for a leaf
//! (hand, foot without toes). A T-pose source drives an A-pose target, and a bone's roll in
//! either rig does not matter, because only world-frame deltas and directions are compared.
//! Each paired bone of the target then points where the source's bone points, frame by frame.
//! Unpaired target joints keep their rest local transforms.
//!
//! **Root motion.** The target's hips follow the source's, scaled by the ratio of leg lengths
//! (thigh + shin, mean of both sides, at bind): horizontally `p_t = k · p_s`, vertically
//! `z_t = floor_t + h_t + k · (z_s − h_s)` with `h` the standing height of the hips (above
//! the lowest joint of the bind pose), the source's floor at z = 0 and the target's at its
//! bind pose's lowest joint.
//!
//! Conventions: Z-up world, metres, radians; rigs are given in that frame (io converts).

pub mod mapping;

use glam::{DAffine3, DMat3, DQuat, DVec3};

/// A node of a rig: a joint or a non-joint ancestor of one (an armature node).
#[derive(Debug, Clone, PartialEq)]
pub struct RigNode {
    /// Name.
    pub name: String,
    /// Parent node (parents come before children).
    pub parent: Option<usize>,
    /// `parent_from_node` at rest (the node's own transform in the file).
    pub rest_local: DAffine3,
    /// Whether the node is a joint of the skin (or of the BVH).
    pub joint: bool,
}

/// A rig: its nodes (parents first) and every node's bind-pose `world_from_node`.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Nodes, parents first.
    pub nodes: Vec<RigNode>,
    /// `world_from_node` in the bind pose (from the inverse bind matrices where there are).
    pub bind_world: Vec<DAffine3>,
}

impl Rig {
    /// Index of the node named `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.nodes.iter().position(|n| n.name == name)
    }

    /// `world_from_node` of every node given every node's `parent_from_node`.
    pub fn world_from_locals(&self, locals: &[DAffine3]) -> Vec<DAffine3> {
        let mut out: Vec<DAffine3> = Vec::with_capacity(self.nodes.len());
        for (node, local) in self.nodes.iter().zip(locals) {
            let w = match node.parent.and_then(|p| out.get(p)) {
                Some(parent) => *parent * *local,
                None => *local,
            };
            out.push(w);
        }
        out
    }

    /// The rest `parent_from_node` of every node.
    pub fn rest_locals(&self) -> Vec<DAffine3> {
        self.nodes.iter().map(|n| n.rest_local).collect()
    }
}

/// A source take: its rig and `world_from_node` of every node at every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceTake {
    /// The rig.
    pub rig: Rig,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// `world_from_node`, frames × nodes.
    pub world: Vec<DAffine3>,
}

impl SourceTake {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.world
            .len()
            .checked_div(self.rig.nodes.len())
            .unwrap_or(0)
    }

    /// `world_from_node` of every node at `frame` (empty out of range).
    pub fn frame(&self, frame: usize) -> &[DAffine3] {
        let n = self.rig.nodes.len();
        self.world.get(frame * n..(frame + 1) * n).unwrap_or(&[])
    }
}

/// Errors of retargeting.
#[derive(Debug, thiserror::Error)]
pub enum RetargetError {
    /// A paired joint name is not in its rig.
    #[error("{rig} has no joint named {name:?}")]
    UnknownJoint {
        /// `source` or `target`.
        rig: &'static str,
        /// The name.
        name: String,
    },
    /// Nothing to retarget.
    #[error("no joints are paired (the mapping is empty): give a mapping file")]
    NoPairs,
    /// The hips are not paired, so the root motion has nowhere to go.
    #[error("the hips are not paired: map the target's root joint to the source's")]
    NoHips,
}

/// The retargeted motion: every target node's `parent_from_node` at every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Retargeted {
    /// `parent_from_node`, frames × target nodes.
    pub locals: Vec<DAffine3>,
    /// Target nodes whose rotation is animated (the paired joints), ascending.
    pub rotated: Vec<usize>,
    /// Target node whose translation is animated (the hips).
    pub translated: usize,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// What was done.
    pub report: RetargetReport,
}

/// Figures of a retarget.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RetargetReport {
    /// Root-motion scale (target leg length over source leg length).
    pub leg_scale: f64,
    /// Source leg length (thigh + shin, mean of both sides), metres; `None` without legs.
    pub source_leg_m: Option<f64>,
    /// Target leg length, metres.
    pub target_leg_m: Option<f64>,
    /// Per paired joint, the rest-pose alignment angle `|A|`, radians, in pair order.
    pub alignment_rad: Vec<f64>,
    /// Frames written.
    pub frames: usize,
    /// Foot contacts found on the source and kept on the target, per leg (left, right).
    pub contacts: Vec<usize>,
}

/// Foot-contact detection on the source (and the lock on the target).
///
/// A source foot joint is in contact while it is within `height_m` of its lowest height
/// in the take and slower than `speed_mps`, for at least `min_frames` frames. During a
/// contact the target's ankle is held at the mean of where the rotations alone put it;
/// over `blend_frames` before and after, the hold eases in and out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactConfig {
    /// Keep contacts at all.
    pub enabled: bool,
    /// Height above the take's lowest, metres.
    pub height_m: f64,
    /// Speed limit, m/s.
    pub speed_mps: f64,
    /// Shortest contact, frames.
    pub min_frames: usize,
    /// Ease-in/out, frames.
    pub blend_frames: usize,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            height_m: 0.03,
            speed_mps: 0.15,
            min_frames: 5,
            blend_frames: 6,
        }
    }
}

/// A leg of the target (nodes) and the source's foot joint.
struct Leg {
    upper: usize,
    lower: usize,
    foot: usize,
    source_foot: usize,
}

/// Contact runs `[start, end)` of a joint track (see [`ContactConfig`]).
pub fn detect_contacts(track: &[DVec3], rate_hz: f64, c: &ContactConfig) -> Vec<(usize, usize)> {
    let lowest = track.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    let speed = |f: usize| {
        let a = track.get(f.saturating_sub(1));
        let b = track.get((f + 1).min(track.len().saturating_sub(1)));
        let span = (f + 1).min(track.len().saturating_sub(1)) - f.saturating_sub(1);
        match (a, b) {
            (Some(a), Some(b)) if span > 0 => (*b - *a).length() * rate_hz / span as f64,
            _ => 0.0,
        }
    };
    let down: Vec<bool> = (0..track.len())
        .map(|f| {
            track.get(f).is_some_and(|p| p.z <= lowest + c.height_m) && speed(f) <= c.speed_mps
        })
        .collect();
    let mut runs = Vec::new();
    let mut f = 0;
    while f < down.len() {
        if down.get(f).copied().unwrap_or(false) {
            let start = f;
            while down.get(f).copied().unwrap_or(false) {
                f += 1;
            }
            if f - start >= c.min_frames {
                runs.push((start, f));
            }
        } else {
            f += 1;
        }
    }
    runs
}

/// Two-bone IK: world rotations to apply to the upper bone (about the hip `a`) and to the
/// lower bone (about the knee `b`, before the upper's) so that the ankle `c` reaches `goal`
/// (or the nearest reachable point on the line to it). The knee bends in the plane it
/// bends in now (or, for a straight leg, the last plane seen in `axis`). `None` when the
/// bones have no length.
fn two_bone_ik(
    a: DVec3,
    b: DVec3,
    c: DVec3,
    goal: DVec3,
    axis: Option<&mut Option<DVec3>>,
) -> Option<(DQuat, DQuat)> {
    let (l1, l2) = ((b - a).length(), (c - b).length());
    if l1 < 1e-9 || l2 < 1e-9 {
        return None;
    }
    let d = (goal - a)
        .length()
        .clamp((l1 - l2).abs() + 1e-6, l1 + l2 - 1e-6);
    let interior_now = (a - b)
        .try_normalize()?
        .dot((c - b).try_normalize()?)
        .clamp(-1.0, 1.0)
        .acos();
    let interior_want = ((l1 * l1 + l2 * l2 - d * d) / (2.0 * l1 * l2))
        .clamp(-1.0, 1.0)
        .acos();
    let mut slot = axis;
    let n = match (c - b).cross(a - b).try_normalize() {
        Some(n) => {
            if let Some(s) = slot.as_deref_mut() {
                *s = Some(n);
            }
            n
        }
        None => slot.as_deref().copied().flatten()?,
    };
    // Rotating c − b about n = (c − b) × (a − b) turns it towards a − b: the interior
    // angle shrinks by the rotation angle.
    let r_lower = DQuat::from_axis_angle(n, interior_now - interior_want);
    let c_new = b + r_lower * (c - b);
    let r_upper =
        DQuat::from_rotation_arc((c_new - a).try_normalize()?, (goal - a).try_normalize()?);
    Some((r_upper, r_upper * r_lower))
}

fn rotation_of(a: &DAffine3) -> DQuat {
    let (_, r, _) = a.to_scale_rotation_translation();
    r.normalize()
}

/// The least-squares rotation taking unit vectors `from[i]` onto `to[i]` (Kabsch).
fn kabsch(from: &[DVec3], to: &[DVec3]) -> DQuat {
    let mut h = nalgebra::Matrix3::<f64>::zeros();
    for (a, b) in from.iter().zip(to) {
        h += nalgebra::Vector3::new(b.x, b.y, b.z)
            * nalgebra::Vector3::new(a.x, a.y, a.z).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return DQuat::IDENTITY;
    };
    let d = (u * v_t).determinant().signum();
    let r = u * nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, d)) * v_t;
    let m = DMat3::from_cols(
        DVec3::new(r[(0, 0)], r[(1, 0)], r[(2, 0)]),
        DVec3::new(r[(0, 1)], r[(1, 1)], r[(2, 1)]),
        DVec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]),
    );
    DQuat::from_mat3(&m).normalize()
}

/// Leg length of a rig at bind: mean over sides of |upper − lower| + |lower − foot|.
fn leg_length_m(rig: &Rig, joint_of: &dyn Fn(&str) -> Option<usize>) -> Option<f64> {
    let mut sides = Vec::new();
    for side in ["left", "right"] {
        let p = |bone: &str| {
            joint_of(&format!("{side}{bone}"))
                .and_then(|j| rig.bind_world.get(j))
                .map(|w| w.translation)
        };
        if let (Some(a), Some(b), Some(c)) = (p("UpperLeg"), p("LowerLeg"), p("Foot")) {
            sides.push((a - b).length() + (b - c).length());
        }
    }
    (!sides.is_empty()).then(|| sides.iter().sum::<f64>() / sides.len() as f64)
}

/// Transfers `source` onto `target` through `pairs` (see the module doc for the method).
pub fn retarget(
    source: &SourceTake,
    target: &Rig,
    pairs: &[mapping::Pair],
    contacts: &ContactConfig,
) -> Result<Retargeted, RetargetError> {
    if pairs.is_empty() {
        return Err(RetargetError::NoPairs);
    }
    // Target node → source node, for paired target nodes.
    let mut paired: Vec<Option<usize>> = vec![None; target.nodes.len()];
    let mut pair_of_target = Vec::with_capacity(pairs.len());
    for p in pairs {
        let t = target
            .index(&p.target)
            .ok_or_else(|| RetargetError::UnknownJoint {
                rig: "target",
                name: p.target.clone(),
            })?;
        let s = source
            .rig
            .index(&p.source)
            .ok_or_else(|| RetargetError::UnknownJoint {
                rig: "source",
                name: p.source.clone(),
            })?;
        if let Some(slot) = paired.get_mut(t) {
            *slot = Some(s);
        }
        pair_of_target.push(t);
    }
    let canonical_target = |c: &str| {
        pairs
            .iter()
            .zip(&pair_of_target)
            .find(|(p, _)| p.canonical == c)
            .map(|(_, t)| *t)
    };
    let canonical_source = |c: &str| {
        pairs
            .iter()
            .find(|p| p.canonical == c)
            .and_then(|p| source.rig.index(&p.source))
    };
    let hips = canonical_target("hips").ok_or(RetargetError::NoHips)?;
    let source_hips = paired
        .get(hips)
        .copied()
        .flatten()
        .ok_or(RetargetError::NoHips)?;

    // Nearest paired descendants of each paired target node.
    let mut nearest_paired_ancestor: Vec<Option<usize>> = vec![None; target.nodes.len()];
    for (i, node) in target.nodes.iter().enumerate() {
        let mut a = node.parent;
        while let Some(p) = a {
            if paired.get(p).copied().flatten().is_some() {
                break;
            }
            a = target.nodes.get(p).and_then(|n| n.parent);
        }
        if let Some(slot) = nearest_paired_ancestor.get_mut(i) {
            *slot = a;
        }
    }
    // Rest alignment A per target node (identity for unpaired ones), parents first.
    let mut align = vec![DQuat::IDENTITY; target.nodes.len()];
    let mut alignment_rad = vec![0.0; pairs.len()];
    for t in 0..target.nodes.len() {
        let Some(s) = paired.get(t).copied().flatten() else {
            continue;
        };
        let (Some(tw), Some(sw)) = (target.bind_world.get(t), source.rig.bind_world.get(s)) else {
            continue;
        };
        let mut from = Vec::new();
        let mut to = Vec::new();
        for (c, anc) in nearest_paired_ancestor.iter().enumerate() {
            if *anc != Some(t) {
                continue;
            }
            let Some(sc) = paired.get(c).copied().flatten() else {
                continue;
            };
            let (Some(tcw), Some(scw)) = (target.bind_world.get(c), source.rig.bind_world.get(sc))
            else {
                continue;
            };
            if let (Some(a), Some(b)) = (
                (tcw.translation - tw.translation).try_normalize(),
                (scw.translation - sw.translation).try_normalize(),
            ) {
                from.push(a);
                to.push(b);
            }
        }
        let a = match (from.as_slice(), to.as_slice()) {
            ([], _) | (_, []) => nearest_paired_ancestor
                .get(t)
                .copied()
                .flatten()
                .and_then(|p| align.get(p).copied())
                .unwrap_or(DQuat::IDENTITY),
            ([a], [b]) => DQuat::from_rotation_arc(*a, *b),
            _ => kabsch(&from, &to),
        };
        if let Some(slot) = align.get_mut(t) {
            *slot = a;
        }
    }
    for (k, t) in pair_of_target.iter().enumerate() {
        if let (Some(slot), Some(a)) = (alignment_rad.get_mut(k), align.get(*t)) {
            *slot = a.angle_between(DQuat::IDENTITY);
        }
    }

    let source_leg_m = leg_length_m(&source.rig, &canonical_source);
    let target_leg_m = leg_length_m(target, &|c| canonical_target(c));
    let leg_scale = match (source_leg_m, target_leg_m) {
        (Some(s), Some(t)) if s > 1e-6 => t / s,
        _ => 1.0,
    };
    let source_hips0 = source
        .rig
        .bind_world
        .get(source_hips)
        .map_or(DVec3::ZERO, |w| w.translation);
    let target_hips0 = target
        .bind_world
        .get(hips)
        .map_or(DVec3::ZERO, |w| w.translation);
    // Standing heights: the hips above the lowest joint of each bind pose (a BVH's rest may
    // hang below its origin); the source's floor is the world's z = 0, the target's the
    // lowest joint of its bind pose.
    let lowest = |rig: &Rig| {
        rig.nodes
            .iter()
            .zip(&rig.bind_world)
            .filter(|(n, _)| n.joint)
            .map(|(_, w)| w.translation.z)
            .fold(f64::INFINITY, f64::min)
    };
    let (source_low, target_floor) = (lowest(&source.rig), lowest(target));
    let source_stand_m = if source_low.is_finite() {
        source_hips0.z - source_low
    } else {
        source_hips0.z
    };
    let target_stand_m = if target_floor.is_finite() {
        target_hips0.z - target_floor
    } else {
        target_hips0.z
    };
    let target_floor = if target_floor.is_finite() {
        target_floor
    } else {
        0.0
    };

    let rest = target.rest_locals();
    let frames = source.frame_count();
    let n = target.nodes.len();
    // Pass 1: every paired joint's world rotation and the hips' position, frame by frame.
    let mut wanted: Vec<Option<DQuat>> = Vec::with_capacity(frames * n);
    let mut hips_m: Vec<DVec3> = Vec::with_capacity(frames);
    for f in 0..frames {
        let sworld = source.frame(f);
        for t in 0..n {
            let want = paired.get(t).copied().flatten().and_then(|s| {
                let (sf, s0, t0) = (
                    sworld.get(s)?,
                    source.rig.bind_world.get(s)?,
                    target.bind_world.get(t)?,
                );
                Some(
                    (rotation_of(sf)
                        * rotation_of(s0).inverse()
                        * align.get(t).copied().unwrap_or_default()
                        * rotation_of(t0))
                    .normalize(),
                )
            });
            wanted.push(want);
        }
        let ps = sworld
            .get(source_hips)
            .map_or(source_hips0, |w| w.translation);
        hips_m.push(DVec3::new(
            leg_scale * ps.x,
            leg_scale * ps.y,
            target_floor + target_stand_m + leg_scale * (ps.z - source_stand_m),
        ));
    }
    // Locals and worlds of frame `f` given its wanted world rotations (`n` of them).
    let pose = |f: usize, wanted: &[Option<DQuat>]| -> (Vec<DAffine3>, Vec<DAffine3>) {
        let mut world: Vec<DAffine3> = Vec::with_capacity(n);
        let mut locals = Vec::with_capacity(n);
        for (t, node) in target.nodes.iter().enumerate() {
            let parent = node
                .parent
                .and_then(|p| world.get(p))
                .copied()
                .unwrap_or(DAffine3::IDENTITY);
            let mut local = rest.get(t).copied().unwrap_or(DAffine3::IDENTITY);
            if let Some(Some(want)) = wanted.get(t) {
                let (scale, _, mut translation) = local.to_scale_rotation_translation();
                let rot = (rotation_of(&parent).inverse() * *want).normalize();
                if t == hips {
                    if let Some(p) = hips_m.get(f) {
                        translation = parent.inverse().transform_point3(*p);
                    }
                }
                local = DAffine3::from_scale_rotation_translation(scale, rot, translation);
            }
            world.push(parent * local);
            locals.push(local);
        }
        (locals, world)
    };
    // Foot contacts: detected on the source, kept on the target by two-bone IK.
    let legs: Vec<Leg> = ["left", "right"]
        .iter()
        .filter_map(|side| {
            Some(Leg {
                upper: canonical_target(&format!("{side}UpperLeg"))?,
                lower: canonical_target(&format!("{side}LowerLeg"))?,
                foot: canonical_target(&format!("{side}Foot"))?,
                source_foot: canonical_source(&format!("{side}Foot"))?,
            })
        })
        .collect();
    let mut contacts_report = Vec::new();
    let mut locals = Vec::with_capacity(frames * n);
    if contacts.enabled && !legs.is_empty() {
        let free: Vec<Vec<DAffine3>> = (0..frames)
            .map(|f| pose(f, wanted.get(f * n..(f + 1) * n).unwrap_or(&[])).1)
            .collect();
        // Per leg and frame: the ankle goal and its weight.
        let mut goals: Vec<Vec<(DVec3, f64)>> = Vec::new();
        for leg in &legs {
            let track: Vec<DVec3> = (0..frames)
                .map(|f| {
                    source
                        .frame(f)
                        .get(leg.source_foot)
                        .map_or(DVec3::ZERO, |w| w.translation)
                })
                .collect();
            let runs = detect_contacts(&track, source.rate_hz, contacts);
            let free_ankle: Vec<DVec3> = free
                .iter()
                .map(|w| w.get(leg.foot).map_or(DVec3::ZERO, |x| x.translation))
                .collect();
            let mut goal: Vec<(DVec3, f64)> = free_ankle.iter().map(|p| (*p, 0.0)).collect();
            for &(start, end) in &runs {
                let Some(run) = free_ankle.get(start..end) else {
                    continue;
                };
                let lock = run.iter().copied().sum::<DVec3>() / run.len().max(1) as f64;
                let blend = contacts.blend_frames;
                for f in start.saturating_sub(blend)..(end + blend).min(frames) {
                    let w = if f < start {
                        1.0 - (start - f) as f64 / (blend + 1) as f64
                    } else if f >= end {
                        1.0 - (f + 1 - end) as f64 / (blend + 1) as f64
                    } else {
                        1.0
                    };
                    if let (Some(g), Some(p)) = (goal.get_mut(f), free_ankle.get(f)) {
                        if w > g.1 {
                            *g = (*p + (lock - *p) * w, w);
                        }
                    }
                }
            }
            contacts_report.push(runs.len());
            goals.push(goal);
        }
        let mut bend_axis: Vec<Option<DVec3>> = vec![None; legs.len()];
        for f in 0..frames {
            let mut want_f: Vec<Option<DQuat>> =
                wanted.get(f * n..(f + 1) * n).unwrap_or(&[]).to_vec();
            let (mut frame_locals, world) = pose(f, &want_f);
            let mut changed = false;
            for (k, leg) in legs.iter().enumerate() {
                let Some(&(goal, w)) = goals.get(k).and_then(|g| g.get(f)) else {
                    continue;
                };
                if w <= 0.0 {
                    continue;
                }
                let (Some(wa), Some(wb), Some(wc)) = (
                    world.get(leg.upper),
                    world.get(leg.lower),
                    world.get(leg.foot),
                ) else {
                    continue;
                };
                let axis_slot = bend_axis.get_mut(k);
                let Some((r_upper, r_lower)) = two_bone_ik(
                    wa.translation,
                    wb.translation,
                    wc.translation,
                    goal,
                    axis_slot,
                ) else {
                    continue;
                };
                let keep_foot = rotation_of(wc);
                if let Some(u) = want_f.get_mut(leg.upper) {
                    *u = Some((r_upper * rotation_of(wa)).normalize());
                }
                if let Some(l) = want_f.get_mut(leg.lower) {
                    *l = Some((r_lower * rotation_of(wb)).normalize());
                }
                if let Some(ft) = want_f.get_mut(leg.foot) {
                    *ft = Some(keep_foot);
                }
                changed = true;
            }
            if changed {
                frame_locals = pose(f, &want_f).0;
            }
            locals.extend(frame_locals);
        }
    } else {
        for f in 0..frames {
            locals.extend(pose(f, wanted.get(f * n..(f + 1) * n).unwrap_or(&[])).0);
        }
    }
    let mut rotated: Vec<usize> = pair_of_target.clone();
    rotated.sort_unstable();
    rotated.dedup();
    Ok(Retargeted {
        locals,
        rotated,
        translated: hips,
        rate_hz: source.rate_hz,
        report: RetargetReport {
            leg_scale,
            source_leg_m,
            target_leg_m,
            alignment_rad,
            frames,
            contacts: contacts_report,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A leg: hips, hip joint (beside), knee (below), ankle (below), world-aligned at rest
    /// but for a bend of the hip joint by `bend_rad` about X.
    fn leg(names: [&str; 4], thigh: f64, shin: f64, bend_rad: f64) -> Rig {
        let locals = [
            DAffine3::from_translation(DVec3::new(0.0, 0.0, 1.0)),
            DAffine3::from_rotation_translation(
                DQuat::from_rotation_x(bend_rad),
                DVec3::new(0.0, 0.1, -0.05),
            ),
            DAffine3::from_translation(DVec3::new(0.0, 0.0, -thigh)),
            DAffine3::from_translation(DVec3::new(0.0, 0.0, -shin)),
        ];
        let nodes: Vec<RigNode> = names
            .iter()
            .zip(locals)
            .enumerate()
            .map(|(i, (name, l))| RigNode {
                name: (*name).to_owned(),
                parent: i.checked_sub(1),
                rest_local: l,
                joint: true,
            })
            .collect();
        let mut rig = Rig {
            nodes,
            bind_world: Vec::new(),
        };
        rig.bind_world = rig.world_from_locals(&rig.rest_locals());
        rig
    }

    #[test]
    fn bones_point_where_the_sources_do_despite_a_bent_rest_pose() {
        let source_rig = leg(["Hips", "LeftHip", "LeftKnee", "LeftAnkle"], 0.4, 0.4, 0.0);
        // Target: its thigh swung 30° out at rest, another naming, longer legs.
        let target = leg(["pelvis", "thigh_l", "calf_l", "foot_l"], 0.5, 0.5, 0.5);
        let mut world = Vec::new();
        let swing = DQuat::from_rotation_y(0.4);
        let mut locals = source_rig.rest_locals();
        locals[0] = DAffine3::from_rotation_translation(swing, DVec3::new(0.3, 0.0, 1.0));
        locals[1] = DAffine3::from_rotation_translation(
            DQuat::from_rotation_x(-0.3),
            DVec3::new(0.0, 0.1, -0.05),
        );
        locals[2] = DAffine3::from_rotation_translation(
            DQuat::from_rotation_y(0.7),
            DVec3::new(0.0, 0.0, -0.4),
        );
        world.extend(source_rig.world_from_locals(&locals));
        let source = SourceTake {
            rig: source_rig,
            rate_hz: 60.0,
            world,
        };
        let pairs = mapping::pair_by_name(
            source.rig.nodes.iter().map(|n| n.name.as_str()),
            target.nodes.iter().map(|n| n.name.as_str()),
            &std::collections::BTreeMap::new(),
        );
        assert_eq!(pairs.len(), 4);
        let out = retarget(&source, &target, &pairs, &ContactConfig::default()).expect("retargets");
        let tw = target.world_from_locals(&out.locals);
        let sw = source.frame(0);
        let dir =
            |w: &[DAffine3], a: usize, b: usize| (w[b].translation - w[a].translation).normalize();
        for (a, b) in [(1, 2), (2, 3)] {
            let angle = dir(&tw, a, b).angle_between(dir(sw, a, b));
            assert!(angle < 1e-9, "bone {a}-{b}: {angle} rad");
        }
        // Root motion: horizontal scaled by the leg ratio (1.25 here).
        assert!((out.report.leg_scale - 1.25).abs() < 1e-12);
        assert!((tw[0].translation.x - 0.375).abs() < 1e-12);
    }
}
