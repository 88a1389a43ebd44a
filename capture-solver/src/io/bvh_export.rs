//! BVH export of an animated joint hierarchy (a solved skeleton or a ground-truth motion),
//! through the [`super::bvh`] writer: Y up (converted by [`axes`] only), metres, degrees,
//! `Zrotation Yrotation Xrotation` on every joint (R = Rz·Ry·Rx), position channels on the
//! root and on any joint whose translation moves. A position channel holds the joint's
//! whole local translation (for the root, its world position), never the translation minus
//! `OFFSET`: that is how Blender reads it (see [`super::bvh`]), so a root `OFFSET` that is not
//! zero (a skeleton whose root joint sits above its origin) lands where it should.

use super::axes;
use super::bvh::{Bvh, BvhChannel, BvhJoint};
use crate::skeleton::animation::{Animation, AnimationBlock, AnimationLayout};

/// The BVH of an animation. Every channel value comes from [`Bvh::set_local`], so reading
/// the file back gives the same local transforms (to the writer's round-trip formatting).
pub fn bvh_from_animation(anim: &Animation) -> Bvh {
    let mut bvh = bvh_hierarchy(&AnimationLayout::of(anim));
    let frames = anim.frame_count();
    bvh.frame_count = frames;
    bvh.motion = vec![0.0; frames * bvh.channel_count];
    set_frames(
        &mut bvh,
        0,
        AnimationBlock {
            rotations: &anim.local_rotations,
            translations_m: &anim.local_translations_m,
        },
    );
    bvh
}

/// The hierarchy [`bvh_from_animation`] writes for an animation of this layout, with no
/// frames (`frame_count` 0, `motion` empty).
pub fn bvh_hierarchy(layout: &AnimationLayout) -> Bvh {
    let rotations = [
        BvhChannel::Zrotation,
        BvhChannel::Yrotation,
        BvhChannel::Xrotation,
    ];
    let positions = [
        BvhChannel::Xposition,
        BvhChannel::Yposition,
        BvhChannel::Zposition,
    ];
    let mut joints = Vec::with_capacity(layout.joints.len());
    let mut channel_count = 0;
    for (j, joint) in layout.joints.iter().enumerate() {
        let mut channels = Vec::with_capacity(6);
        if joint.parent.is_none() || layout.translation_varies.get(j).copied().unwrap_or(false) {
            channels.extend(positions);
        }
        channels.extend(rotations);
        joints.push(BvhJoint {
            name: joint.name.clone(),
            parent: joint.parent,
            offset: axes::vec_yup_from_zup(joint.offset_m),
            channel_start: channel_count,
            end_site: joint.end_site_m.map(axes::vec_yup_from_zup),
            channels,
        });
        channel_count += joints.last().map_or(0, |x: &BvhJoint| x.channels.len());
    }
    Bvh {
        joints,
        frame_time_secs: 1.0 / layout.rate_hz,
        frame_count: 0,
        channel_count,
        motion: Vec::new(),
    }
}

/// Sets frames `first..` of `bvh.motion` from a block of the animation (frames × joints);
/// frames past `bvh.frame_count` are left out.
pub fn set_frames(bvh: &mut Bvh, first: usize, block: AnimationBlock) {
    let n = bvh.joints.len();
    let frames = block.rotations.len().checked_div(n).unwrap_or(0);
    for f in 0..frames {
        for j in 0..n {
            let (Some(r), Some(t)) = (
                block.rotations.get(f * n + j),
                block.translations_m.get(f * n + j),
            ) else {
                continue;
            };
            bvh.set_local(
                first + f,
                j,
                axes::rot_yup_from_zup(*r),
                Some(axes::vec_yup_from_zup(*t)),
            );
        }
    }
}
