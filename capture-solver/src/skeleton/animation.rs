//! A joint hierarchy animated by local transforms: what exporters write, from a solved
//! skeleton take or any other pose source.

use glam::{DAffine3, DQuat, DVec3};

use super::ik::SkeletonTake;
use super::{JointModel, Skeleton};

/// A joint of an [`Animation`].
#[derive(Debug, Clone, PartialEq)]
pub struct AnimJoint {
    /// Name.
    pub name: String,
    /// Parent index (parents come before children).
    pub parent: Option<usize>,
    /// Rest translation of `parent_from_joint`, metres.
    pub offset_m: DVec3,
    /// End point of a leaf, joint frame, metres.
    pub end_site_m: Option<DVec3>,
}

/// Local transforms (`parent_from_joint`) of every joint over frames, Z-up world, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Animation {
    /// Hierarchy.
    pub joints: Vec<AnimJoint>,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Local rotations, frames × joints.
    pub local_rotations: Vec<DQuat>,
    /// Local translations, frames × joints (the offset for rotational joints; the root's
    /// world position for the root).
    pub local_translations_m: Vec<DVec3>,
}

impl Animation {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.local_rotations
            .len()
            .checked_div(self.joints.len())
            .unwrap_or(0)
    }

    /// `parent_from_joint` of every joint at a frame (empty when out of range).
    pub fn locals(&self, frame: usize) -> Vec<DAffine3> {
        let n = self.joints.len();
        let (Some(r), Some(t)) = (
            self.local_rotations.get(frame * n..(frame + 1) * n),
            self.local_translations_m.get(frame * n..(frame + 1) * n),
        ) else {
            return Vec::new();
        };
        r.iter()
            .zip(t)
            .map(|(r, t)| DAffine3::from_rotation_translation(*r, *t))
            .collect()
    }

    /// `world_from_joint` of every joint at a frame.
    pub fn world_from_joints(&self, frame: usize) -> Vec<DAffine3> {
        let mut out: Vec<DAffine3> = Vec::with_capacity(self.joints.len());
        for (j, local) in self.locals(frame).into_iter().enumerate() {
            let w = match self
                .joints
                .get(j)
                .and_then(|x| x.parent)
                .and_then(|p| out.get(p))
            {
                Some(parent) => *parent * local,
                None => local,
            };
            out.push(w);
        }
        out
    }

    /// Whether joint `j`'s local translation changes over the take.
    pub fn translation_varies(&self, j: usize) -> bool {
        self.translations_varying().get(j).copied().unwrap_or(false)
    }

    /// Per joint, whether its local translation changes over the take
    /// ([`AnimationBlock::mark_varying_translations`] over the whole animation).
    pub fn translations_varying(&self) -> Vec<bool> {
        let n = self.joints.len();
        let mut varies = vec![false; n];
        if let Some(first) = self.local_translations_m.get(..n) {
            self.block().mark_varying_translations(first, &mut varies);
        }
        varies
    }

    /// Every frame of the animation as one block.
    pub fn block(&self) -> AnimationBlock<'_> {
        AnimationBlock {
            rotations: &self.local_rotations,
            translations_m: &self.local_translations_m,
        }
    }

    /// The animation of a solved take.
    pub fn from_solution(skeleton: &Skeleton, take: &SkeletonTake, rate_hz: f64) -> Self {
        let k = take.frame_count() * take.dof_count;
        Self::from_coordinates(
            skeleton,
            take.coordinates.get(..k).unwrap_or(&take.coordinates),
            rate_hz,
        )
    }

    /// The animation of consecutive frames of a skeleton's coordinates (frames ×
    /// `skeleton.dof_count()`; a skeleton without coordinates gives no frames).
    pub fn from_coordinates(skeleton: &Skeleton, coordinates: &[f64], rate_hz: f64) -> Self {
        let joints = skeleton
            .segments
            .iter()
            .map(|s| AnimJoint {
                name: s.name.clone(),
                parent: s.parent,
                offset_m: s.joint.offset_m,
                end_site_m: s.end_site_m,
            })
            .collect();
        let n = skeleton.segments.len();
        let dof = skeleton.dof_count();
        let frames = coordinates.len().checked_div(dof).unwrap_or(0);
        let mut local_rotations = Vec::with_capacity(frames * n);
        let mut local_translations_m = Vec::with_capacity(frames * n);
        for q in coordinates.chunks_exact(dof.max(1)).take(frames) {
            for (i, s) in skeleton.segments.iter().enumerate() {
                let local = s
                    .joint
                    .parent_from_child(skeleton.segment_coordinates(i, q));
                let (_, r, t) = local.to_scale_rotation_translation();
                local_rotations.push(r.normalize());
                local_translations_m.push(t);
            }
        }
        Self {
            joints,
            rate_hz,
            local_rotations,
            local_translations_m,
        }
    }
}

/// What a writer of an animation (GLB, BVH) needs to know before its frames: the hierarchy, the rate,
/// the frame count, the first frame's local transforms (the nodes' rest pose) and which
/// joints' translations move (those get a translation channel).
pub struct AnimationLayout<'a> {
    /// The hierarchy.
    pub joints: &'a [AnimJoint],
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Frames of the animation.
    pub frames: usize,
    /// `parent_from_joint` of every joint at the first frame; empty without frames.
    pub first: Vec<DAffine3>,
    /// Per joint, whether its local translation changes over the take
    /// ([`Animation::translation_varies`]).
    pub translation_varies: Vec<bool>,
}

impl<'a> AnimationLayout<'a> {
    /// The layout of a whole animation in memory.
    pub fn of(anim: &'a Animation) -> Self {
        Self {
            joints: &anim.joints,
            rate_hz: anim.rate_hz,
            frames: anim.frame_count(),
            first: anim.locals(0),
            translation_varies: anim.translations_varying(),
        }
    }
}

/// A run of consecutive frames of an animation: local rotations and translations (Z up),
/// frames × joints, as [`Animation`] holds them.
#[derive(Clone, Copy)]
pub struct AnimationBlock<'b> {
    /// Local rotations, frames × joints.
    pub rotations: &'b [DQuat],
    /// Local translations, frames × joints.
    pub translations_m: &'b [DVec3],
}

/// A local translation further than this from the first frame's moves, metres: the joint
/// gets a translation channel ([`AnimationLayout::translation_varies`]).
pub const TRANSLATION_MOVES_M: f64 = 1e-12;

impl AnimationBlock<'_> {
    /// Sets `varies[j]` for every joint `j` (one entry per joint) whose local translation in
    /// a frame of this block is more than [`TRANSLATION_MOVES_M`] from `first_m[j]` (its
    /// translation in the animation's first frame); the others are left as they are. Over
    /// the blocks of an animation in turn, from all `false`, this is
    /// [`Animation::translations_varying`].
    pub fn mark_varying_translations(&self, first_m: &[DVec3], varies: &mut [bool]) {
        let n = varies.len();
        if n == 0 {
            return;
        }
        for frame in self.translations_m.chunks_exact(n) {
            for ((moved, t), first) in varies.iter_mut().zip(frame).zip(first_m) {
                *moved |= (*t - *first).length() > TRANSLATION_MOVES_M;
            }
        }
    }
}
