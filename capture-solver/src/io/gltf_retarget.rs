//! Rigs for retargeting, read from GLB (the first skin's joints and their ancestors, the
//! bind pose from the inverse bind matrices, the first animation sampled at its keys) and
//! from BVH; and a target GLB written back with one animation added and everything else
//! (meshes, materials, skins, nodes, the existing binary data) kept byte for byte.
//!
//! Axes: glTF and BVH are Y up; every transform is conjugated into our Z-up world by
//! [`axes`] on reading and back on writing.

use std::collections::BTreeMap;

use glam::{DAffine3, DMat3, DQuat, DVec3};

use super::bvh::Bvh;
use super::{axes, IoError};
use crate::retarget::{Rig, RigNode, SourceTake};

fn err(what: &str, msg: impl Into<String>) -> IoError {
    IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg: msg.into(),
    }
}

/// A Y-up affine transform in Z-up coordinates (`C M Cᵀ`).
fn zup_from_yup_affine(m: DAffine3) -> DAffine3 {
    let c = axes::zup_from_yup();
    DAffine3 {
        matrix3: c * m.matrix3 * c.transpose(),
        translation: axes::vec_zup_from_yup(m.translation),
    }
}

fn affine_from_trs(t: [f32; 3], r: [f32; 4], s: [f32; 3]) -> DAffine3 {
    let q = DQuat::from_xyzw(
        f64::from(r[0]),
        f64::from(r[1]),
        f64::from(r[2]),
        f64::from(r[3]),
    );
    DAffine3::from_scale_rotation_translation(
        DVec3::new(f64::from(s[0]), f64::from(s[1]), f64::from(s[2])),
        if q.length_squared() > 1e-12 && q.is_finite() {
            q.normalize()
        } else {
            DQuat::IDENTITY
        },
        DVec3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2])),
    )
}

/// A rig read from a GLB, with the glTF node index of each rig node.
#[derive(Debug, Clone, PartialEq)]
pub struct GlbRig {
    /// The rig (Z up).
    pub rig: Rig,
    /// glTF node index of each rig node.
    pub gltf_nodes: Vec<usize>,
    /// The first animation sampled at its keys, if the file has one.
    pub take: Option<SourceTake>,
}

/// Reads the rig (and its first animation) of a GLB; `what` names the file in errors.
pub fn rig_from_glb(bytes: &[u8], what: &str) -> Result<GlbRig, IoError> {
    let doc =
        gltf::Gltf::from_slice(bytes).map_err(|e| err(what, format!("not a valid glTF: {e}")))?;
    let blob = doc.blob.as_deref();
    let skin = doc.skins().next().ok_or_else(|| {
        err(
            what,
            "no skin: the target must be a skinned character (skins[0])",
        )
    })?;
    let node_count = doc.nodes().count();
    let mut parent_of: Vec<Option<usize>> = vec![None; node_count];
    for n in doc.nodes() {
        for c in n.children() {
            if let Some(slot) = parent_of.get_mut(c.index()) {
                *slot = Some(n.index());
            }
        }
    }
    let mut keep = vec![false; node_count];
    let mut is_joint = vec![false; node_count];
    for j in skin.joints() {
        let mut a = Some(j.index());
        if let Some(slot) = is_joint.get_mut(j.index()) {
            *slot = true;
        }
        while let Some(i) = a {
            match keep.get_mut(i) {
                Some(k) if !*k => *k = true,
                _ => break,
            }
            a = parent_of.get(i).copied().flatten();
        }
    }
    // Parents first: depth-first from the roots, in node order.
    let mut order = Vec::new();
    let mut stack: Vec<usize> = (0..node_count)
        .rev()
        .filter(|&i| parent_of[i].is_none() && keep[i])
        .collect();
    let nodes_vec: Vec<gltf::Node> = doc.nodes().collect();
    while let Some(i) = stack.pop() {
        order.push(i);
        if let Some(n) = nodes_vec.get(i) {
            let kids: Vec<usize> = n
                .children()
                .map(|c| c.index())
                .filter(|&c| keep.get(c).copied().unwrap_or(false))
                .collect();
            stack.extend(kids.into_iter().rev());
        }
    }
    let rig_index: BTreeMap<usize, usize> =
        order.iter().enumerate().map(|(r, g)| (*g, r)).collect();
    let mut rest_trs = Vec::with_capacity(order.len());
    let nodes: Vec<RigNode> = order
        .iter()
        .map(|&g| {
            let n = &nodes_vec[g];
            let (t, r, s) = n.transform().decomposed();
            rest_trs.push((t, r, s));
            RigNode {
                name: n.name().map_or_else(|| format!("node{g}"), str::to_owned),
                parent: parent_of[g].and_then(|p| rig_index.get(&p).copied()),
                rest_local: zup_from_yup_affine(affine_from_trs(t, r, s)),
                joint: is_joint[g],
            }
        })
        .collect();
    let mut rig = Rig {
        nodes,
        bind_world: Vec::new(),
    };
    rig.bind_world = rig.world_from_locals(&rig.rest_locals());
    if skin.inverse_bind_matrices().is_some() {
        let ibms: Vec<[[f32; 4]; 4]> = skin
            .reader(|b| (b.index() == 0).then_some(blob).flatten())
            .read_inverse_bind_matrices()
            .ok_or_else(|| err(what, "skins[0].inverseBindMatrices cannot be read"))?
            .collect();
        for (j, m) in skin.joints().zip(ibms) {
            let m = glam::DMat4::from_cols_array_2d(&m.map(|c| c.map(f64::from)));
            let bind = DAffine3 {
                matrix3: DMat3::from_mat4(m),
                translation: m.w_axis.truncate(),
            };
            if bind.matrix3.determinant().abs() < 1e-12 {
                return Err(err(
                    what,
                    format!(
                        "skins[0]: inverse bind matrix of joint node {} is singular",
                        j.index()
                    ),
                ));
            }
            if let Some(w) = rig_index
                .get(&j.index())
                .and_then(|&r| rig.bind_world.get_mut(r))
            {
                *w = zup_from_yup_affine(bind.inverse());
            }
        }
    }

    let take = match doc.animations().next() {
        None => None,
        Some(anim) => Some(sample_take(&rig, &rig_index, &rest_trs, &anim, blob, what)?),
    };
    Ok(GlbRig {
        rig,
        gltf_nodes: order,
        take,
    })
}

type Trs = ([f32; 3], [f32; 4], [f32; 3]);

fn sample_take(
    rig: &Rig,
    rig_index: &BTreeMap<usize, usize>,
    rest_trs: &[Trs],
    anim: &gltf::Animation,
    blob: Option<&[u8]>,
    what: &str,
) -> Result<SourceTake, IoError> {
    let mut keys: Option<Vec<f32>> = None;
    let mut tracks: Vec<(usize, gltf::animation::util::ReadOutputs)> = Vec::new();
    for (c, ch) in anim.channels().enumerate() {
        let Some(&r) = rig_index.get(&ch.target().node().index()) else {
            continue;
        };
        let reader = ch.reader(|b| (b.index() == 0).then_some(blob).flatten());
        let times: Vec<f32> = reader
            .read_inputs()
            .ok_or_else(|| err(what, format!("animations[0].channels[{c}]: no input times")))?
            .collect();
        match &keys {
            None => keys = Some(times),
            Some(k) if *k == times => {}
            Some(_) => {
                return Err(err(
                    what,
                    format!("animations[0].channels[{c}]: its key times differ from the first channel's; every channel must share one time base (as solved.glb's do)"),
                ))
            }
        }
        let out = reader
            .read_outputs()
            .ok_or_else(|| err(what, format!("animations[0].channels[{c}]: no outputs")))?;
        tracks.push((r, out));
    }
    let keys = keys.unwrap_or_default();
    let frames = keys.len();
    let rate_hz = match (keys.first(), keys.last()) {
        (Some(a), Some(b)) if frames > 1 && b > a => (frames - 1) as f64 / f64::from(b - a),
        _ => 60.0,
    };
    let n = rig.nodes.len();
    let mut trs: Vec<Trs> = Vec::with_capacity(frames * n);
    for _ in 0..frames {
        trs.extend_from_slice(rest_trs);
    }
    for (r, out) in tracks {
        use gltf::animation::util::ReadOutputs;
        match out {
            ReadOutputs::Translations(it) => {
                for (f, v) in it.take(frames).enumerate() {
                    if let Some(x) = trs.get_mut(f * n + r) {
                        x.0 = v;
                    }
                }
            }
            ReadOutputs::Rotations(it) => {
                for (f, v) in it.into_f32().take(frames).enumerate() {
                    if let Some(x) = trs.get_mut(f * n + r) {
                        x.1 = v;
                    }
                }
            }
            ReadOutputs::Scales(it) => {
                for (f, v) in it.take(frames).enumerate() {
                    if let Some(x) = trs.get_mut(f * n + r) {
                        x.2 = v;
                    }
                }
            }
            ReadOutputs::MorphTargetWeights(_) => {}
        }
    }
    let mut world = Vec::with_capacity(frames * n);
    for f in 0..frames {
        let locals: Vec<DAffine3> = trs
            .get(f * n..(f + 1) * n)
            .unwrap_or(&[])
            .iter()
            .map(|(t, r, s)| zup_from_yup_affine(affine_from_trs(*t, *r, *s)))
            .collect();
        world.extend(rig.world_from_locals(&locals));
    }
    Ok(SourceTake {
        rig: rig.clone(),
        rate_hz,
        world,
    })
}

/// The source take of a BVH in metres (our solved.bvh): joints as rig nodes, the rest pose
/// (every channel zero) as bind pose.
pub fn take_from_bvh(bvh: &Bvh) -> SourceTake {
    let nodes: Vec<RigNode> = bvh
        .joints
        .iter()
        .map(|j| RigNode {
            name: j.name.clone(),
            parent: j.parent,
            rest_local: DAffine3::from_translation(axes::vec_zup_from_yup(j.offset)),
            joint: true,
        })
        .collect();
    let bind_world = bvh
        .rest_world_from_joints()
        .into_iter()
        .map(zup_from_yup_affine)
        .collect();
    let mut world = Vec::with_capacity(bvh.frame_count * nodes.len());
    for f in 0..bvh.frame_count {
        if let Some(w) = bvh.world_from_joints(f) {
            world.extend(w.into_iter().map(zup_from_yup_affine));
        }
    }
    SourceTake {
        rig: Rig { nodes, bind_world },
        rate_hz: if bvh.frame_time_secs > 0.0 {
            1.0 / bvh.frame_time_secs
        } else {
            60.0
        },
        world,
    }
}

/// One animated property of a glTF node: per-frame values (3 floats for a translation, 4 for
/// a rotation, Y up).
#[derive(Debug, Clone, PartialEq)]
pub struct NodeTrack {
    /// glTF node index.
    pub node: usize,
    /// Whether the values are rotations (else translations).
    pub rotation: bool,
    /// Values, frames × 3 or 4.
    pub values: Vec<f32>,
}

/// The tracks of a retargeted motion (Z-up locals, frames × rig nodes) for the rig's glTF
/// nodes: a rotation track per rotated node and a translation track for `translated`.
pub fn tracks_from_locals(
    gltf_nodes: &[usize],
    locals: &[DAffine3],
    rotated: &[usize],
    translated: usize,
) -> Vec<NodeTrack> {
    let n = gltf_nodes.len();
    let frames = locals.len().checked_div(n).unwrap_or(0);
    let mut out = Vec::new();
    for &r in rotated {
        let Some(&node) = gltf_nodes.get(r) else {
            continue;
        };
        let mut values = Vec::with_capacity(frames * 4);
        let mut prev: Option<DQuat> = None;
        for f in 0..frames {
            let Some(l) = locals.get(f * n + r) else {
                continue;
            };
            let (_, q, _) = l.to_scale_rotation_translation();
            let mut q = axes::rot_yup_from_zup(q.normalize());
            if prev.is_some_and(|p| p.dot(q) < 0.0) {
                q = -q;
            }
            prev = Some(q);
            values.extend([q.x as f32, q.y as f32, q.z as f32, q.w as f32]);
        }
        out.push(NodeTrack {
            node,
            rotation: true,
            values,
        });
    }
    if let Some(&node) = gltf_nodes.get(translated) {
        let values = (0..frames)
            .filter_map(|f| locals.get(f * n + translated))
            .flat_map(|l| {
                let t = axes::vec_yup_from_zup(l.translation);
                [t.x as f32, t.y as f32, t.z as f32]
            })
            .collect();
        out.push(NodeTrack {
            node,
            rotation: false,
            values,
        });
    }
    out
}

/// `original` (a GLB) with one animation `name` added: its accessors and buffer views are
/// appended, its data appended to the binary chunk; nothing else in the file changes (the
/// JSON is edited as JSON, so unknown extensions and extras are kept).
pub fn glb_with_animation(
    original: &[u8],
    what: &str,
    name: &str,
    rate_hz: f64,
    tracks: &[NodeTrack],
) -> Result<Vec<u8>, IoError> {
    use serde_json::json;
    let frames = tracks
        .first()
        .map_or(0, |t| t.values.len() / if t.rotation { 4 } else { 3 });
    let mut glb = super::gltf_append::GlbAppend::open(original, what, "the target")?;
    if frames == 0 {
        return Err(err(what, "the retargeted motion has no frames"));
    }
    let times: Vec<f32> = (0..frames).map(|f| (f as f64 / rate_hz) as f32).collect();
    let last = times.last().copied().unwrap_or(0.0);
    let input = glb.push_f32(&times, "SCALAR", frames, Some((0.0, last)))?;
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    for t in tracks {
        let (type_, path) = if t.rotation {
            ("VEC4", "rotation")
        } else {
            ("VEC3", "translation")
        };
        let output = glb.push_f32(&t.values, type_, frames, None)?;
        channels
            .push(json!({ "sampler": samplers.len(), "target": { "node": t.node, "path": path } }));
        samplers.push(json!({ "input": input, "output": output, "interpolation": "LINEAR" }));
    }
    glb.push_animation(&json!({ "name": name, "channels": channels, "samplers": samplers }))?;
    glb.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::animation::{AnimJoint, Animation};

    fn two_joint_glb() -> Vec<u8> {
        let joints = vec![
            AnimJoint {
                name: "Hips".into(),
                parent: None,
                offset_m: DVec3::new(0.0, 0.0, 1.0),
                end_site_m: None,
            },
            AnimJoint {
                name: "LeftHip".into(),
                parent: Some(0),
                offset_m: DVec3::new(0.0, 0.1, -0.5),
                end_site_m: Some(DVec3::new(0.0, 0.0, -0.4)),
            },
        ];
        let q = DQuat::from_rotation_y(0.3);
        let anim = Animation {
            joints,
            rate_hz: 50.0,
            local_rotations: vec![DQuat::IDENTITY, DQuat::IDENTITY, q, q],
            local_translations_m: vec![
                DVec3::new(0.0, 0.0, 1.0),
                DVec3::new(0.0, 0.1, -0.5),
                DVec3::new(0.2, 0.0, 1.0),
                DVec3::new(0.0, 0.1, -0.5),
            ],
        };
        super::super::gltf::glb_from_animation(&anim, "t").expect("writes")
    }

    #[test]
    fn reads_our_glb_back_as_a_rig_and_take() {
        let rig = rig_from_glb(&two_joint_glb(), "t.glb").expect("reads");
        let names: Vec<&str> = rig.rig.nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, ["Hips", "LeftHip", "LeftHip_end"]);
        let take = rig.take.expect("animated");
        assert_eq!(take.frame_count(), 2);
        assert!((take.rate_hz - 50.0).abs() < 1e-3);
        // Frame 1: the hips moved 0.2 m along X and turned about Y.
        let w = take.frame(1);
        assert!((w[0].translation - DVec3::new(0.2, 0.0, 1.0)).length() < 1e-6);
        let turned = w[0].matrix3 * DVec3::X;
        assert!((turned - DQuat::from_rotation_y(0.3) * DVec3::X).length() < 1e-6);
        // The bind pose is the rest pose standing on the floor (lowest end site at z = 0).
        let lowest = rig
            .rig
            .bind_world
            .iter()
            .map(|b| b.translation.z)
            .fold(f64::INFINITY, f64::min);
        assert!(lowest.abs() < 1e-6, "{lowest}");
    }

    #[test]
    fn refuses_a_glb_without_a_skin_naming_the_file() {
        let doc = gltf_json::Root {
            nodes: vec![gltf_json::Node {
                name: Some("a".into()),
                ..Default::default()
            }],
            ..Default::default()
        };
        let text = gltf_json::serialize::to_vec(&doc).expect("json");
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length: 0,
            },
            json: std::borrow::Cow::Owned(text),
            bin: None,
        }
        .to_vec()
        .expect("glb");
        let e = rig_from_glb(&glb, "char.glb")
            .expect_err("no skin")
            .to_string();
        assert!(e.contains("char.glb") && e.contains("no skin"), "{e}");
        assert!(rig_from_glb(b"not a glb", "x.glb").is_err());
    }

    #[test]
    fn appending_an_animation_keeps_the_file_as_a_prefix() {
        let original = two_joint_glb();
        let before = gltf::binary::Glb::from_slice(&original).expect("glb");
        let tracks = vec![NodeTrack {
            node: 1,
            rotation: true,
            values: vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        }];
        let out = glb_with_animation(&original, "t.glb", "added", 30.0, &tracks).expect("writes");
        let after = gltf::binary::Glb::from_slice(&out).expect("glb");
        let (b0, b1) = (before.bin.expect("bin"), after.bin.expect("bin"));
        assert_eq!(&b1[..b0.len()], &b0[..]);
        let doc = gltf::Gltf::from_slice(&out).expect("valid");
        assert_eq!(doc.animations().count(), 2);
        let old = gltf::Gltf::from_slice(&original).expect("valid");
        assert_eq!(doc.meshes().count(), old.meshes().count());
        assert_eq!(doc.accessors().count(), old.accessors().count() + 2);
    }
}
