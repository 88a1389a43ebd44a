//! glTF 2.0 binary (GLB) export of an animated joint hierarchy: a tree of nodes, one per
//! joint (then one per end site), one animation with a rotation sampler per joint and a
//! translation sampler per joint whose translation moves (the root), and a skin over every
//! joint node with a skinned preview mesh ([`super::gltf_skin`]), so importers make an
//! armature. Times in seconds, linear interpolation, metres. glTF is Y up: every local
//! transform is converted by [`axes::vec_yup_from_zup`] / [`axes::rot_yup_from_zup`], which
//! conjugates the whole chain by one rotation, so world poses convert exactly as well.

use std::borrow::Cow;

use gltf_json as json;
use json::validation::{Checked::Valid, USize64};

use super::{axes, gltf_markers, gltf_skin, IoError};
use crate::skeleton::animation::Animation;

/// Appends a linearly interpolated sampler from `input` (times) to `output` (values) and the
/// channel that drives `property` of node `node` with it.
fn add_linear_channel(
    samplers: &mut Vec<json::animation::Sampler>,
    channels: &mut Vec<json::animation::Channel>,
    input: json::Index<json::Accessor>,
    output: json::Index<json::Accessor>,
    node: usize,
    property: json::animation::Property,
) {
    let sampler = json::Index::new(samplers.len() as u32);
    samplers.push(json::animation::Sampler {
        input,
        interpolation: Valid(json::animation::Interpolation::Linear),
        output,
        extensions: None,
        extras: json::Extras::default(),
    });
    channels.push(json::animation::Channel {
        sampler,
        target: json::animation::Target {
            node: json::Index::new(node as u32),
            path: Valid(property),
            extensions: None,
            extras: json::Extras::default(),
        },
        extensions: None,
        extras: json::Extras::default(),
    });
}

fn f32x3(v: glam::DVec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// The binary chunk being built and the accessors that point into it.
pub(super) struct BinBuilder {
    pub(super) bytes: Vec<u8>,
}

impl BinBuilder {
    /// Appends `values` (f32) as one buffer view and accessor of `count` elements.
    pub(super) fn push(
        &mut self,
        root: &mut json::Root,
        values: &[f32],
        count: usize,
        type_: json::accessor::Type,
        min_max: Option<(f32, f32)>,
    ) -> json::Index<json::Accessor> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.push_bytes(
            root,
            &bytes,
            AccessorSpec {
                count,
                component: json::accessor::ComponentType::F32,
                type_,
                min: min_max.map(|(lo, _)| vec![lo]),
                max: min_max.map(|(_, hi)| vec![hi]),
                target: None,
            },
        )
    }

    /// Appends raw little-endian `bytes` as one buffer view (padded to 4 bytes) and an
    /// accessor over it.
    pub(super) fn push_bytes(
        &mut self,
        root: &mut json::Root,
        bytes: &[u8],
        spec: AccessorSpec,
    ) -> json::Index<json::Accessor> {
        let offset = self.bytes.len();
        self.bytes.extend_from_slice(bytes);
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
        let view = root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: spec.target.map(Valid),
            extensions: None,
            extras: json::Extras::default(),
        });
        root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: Some(USize64(0)),
            count: USize64::from(spec.count),
            component_type: Valid(json::accessor::GenericComponentType(spec.component)),
            extensions: None,
            extras: json::Extras::default(),
            type_: Valid(spec.type_),
            min: spec.min.map(json::Value::from),
            max: spec.max.map(json::Value::from),
            name: None,
            normalized: false,
            sparse: None,
        })
    }
}

/// What an accessor pushed by [`BinBuilder::push_bytes`] holds.
pub(super) struct AccessorSpec {
    /// Number of elements.
    pub(super) count: usize,
    /// Component type.
    pub(super) component: json::accessor::ComponentType,
    /// Element type.
    pub(super) type_: json::accessor::Type,
    /// Per-component minimum (required for positions and animation inputs).
    pub(super) min: Option<Vec<f32>>,
    /// Per-component maximum.
    pub(super) max: Option<Vec<f32>>,
    /// Buffer view target (vertex attributes, indices).
    pub(super) target: Option<json::buffer::Target>,
}

/// The GLB bytes of an animation (see the module doc). An animation without frames gives
/// the hierarchy at rest and no animation.
pub fn glb_from_animation(anim: &Animation, name: &str) -> Result<Vec<u8>, IoError> {
    glb_from_animation_with_markers(anim, name, None)
}

/// [`glb_from_animation`], with the take's markers as animated points when given (see
/// [`gltf_markers`]; their frames are the animation's).
pub fn glb_from_animation_with_markers(
    anim: &Animation,
    name: &str,
    markers: Option<&gltf_markers::MarkerPoints>,
) -> Result<Vec<u8>, IoError> {
    let n = anim.joints.len();
    let frames = anim.frame_count();
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("capture-solver {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        ..Default::default()
    };
    let first = anim.locals(0);
    let mut nodes: Vec<json::Node> = anim
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let (r, t) = first
                .get(j)
                .map_or((glam::DQuat::IDENTITY, joint.offset_m), |l| {
                    let (_, r, t) = l.to_scale_rotation_translation();
                    (r, t)
                });
            let r = axes::rot_yup_from_zup(r);
            json::Node {
                name: Some(joint.name.clone()),
                rotation: Some(json::scene::UnitQuaternion([
                    r.x as f32, r.y as f32, r.z as f32, r.w as f32,
                ])),
                translation: Some(f32x3(axes::vec_yup_from_zup(t))),
                ..Default::default()
            }
        })
        .collect();
    let mut roots = Vec::new();
    for (j, joint) in anim.joints.iter().enumerate() {
        match joint.parent.and_then(|p| nodes.get_mut(p)) {
            Some(parent) => parent
                .children
                .get_or_insert_with(Vec::new)
                .push(json::Index::new(j as u32)),
            None => roots.push(json::Index::new(j as u32)),
        }
    }
    // End sites become leaf nodes so that viewers draw the last bone; they are joints of
    // the skin too, so that importers make them bones rather than loose objects.
    let mut rest: Vec<gltf_skin::RestNode> = anim
        .joints
        .iter()
        .map(|j| gltf_skin::RestNode {
            parent: j.parent,
            offset_m: j.offset_m,
            end_site: false,
        })
        .collect();
    for (j, joint) in anim.joints.iter().enumerate() {
        if let Some(end) = joint.end_site_m {
            rest.push(gltf_skin::RestNode {
                parent: Some(j),
                offset_m: end,
                end_site: true,
            });
            let index = json::Index::new(nodes.len() as u32);
            nodes.push(json::Node {
                name: Some(format!("{}_end", joint.name)),
                translation: Some(f32x3(axes::vec_yup_from_zup(end))),
                ..Default::default()
            });
            if let Some(parent) = nodes.get_mut(j) {
                parent.children.get_or_insert_with(Vec::new).push(index);
            }
        }
    }
    for node in nodes {
        root.push(node);
    }
    let mut bin = BinBuilder { bytes: Vec::new() };
    if let Some(preview) = gltf_skin::add_skinned_preview(&mut root, &mut bin, &rest) {
        roots.push(preview);
    }
    let marker_nodes = markers.and_then(|m| {
        let (group, nodes) = gltf_markers::add_marker_nodes(&mut root, &mut bin, m)?;
        roots.push(group);
        Some((m, nodes))
    });
    let scene = root.push(json::Scene {
        nodes: roots,
        name: Some(name.to_owned()),
        extensions: None,
        extras: json::Extras::default(),
    });
    root.scene = Some(scene);

    if frames > 0 {
        let times: Vec<f32> = (0..frames)
            .map(|f| (f as f64 / anim.rate_hz) as f32)
            .collect();
        let (t0, t1) = (
            times.first().copied().unwrap_or(0.0),
            times.last().copied().unwrap_or(0.0),
        );
        let input = bin.push(
            &mut root,
            &times,
            frames,
            json::accessor::Type::Scalar,
            Some((t0, t1)),
        );
        let mut channels = Vec::new();
        let mut samplers = Vec::new();
        for j in 0..n {
            let mut rot = Vec::with_capacity(frames * 4);
            let mut prev: Option<glam::DQuat> = None;
            for f in 0..frames {
                let mut q = axes::rot_yup_from_zup(
                    anim.local_rotations
                        .get(f * n + j)
                        .copied()
                        .unwrap_or_default(),
                );
                // Keep consecutive quaternions in one hemisphere so interpolation is short.
                if prev.is_some_and(|p| p.dot(q) < 0.0) {
                    q = -q;
                }
                prev = Some(q);
                rot.extend([q.x as f32, q.y as f32, q.z as f32, q.w as f32]);
            }
            let output = bin.push(&mut root, &rot, frames, json::accessor::Type::Vec4, None);
            add_linear_channel(
                &mut samplers,
                &mut channels,
                input,
                output,
                j,
                json::animation::Property::Rotation,
            );
            if anim.translation_varies(j) {
                let t: Vec<f32> = (0..frames)
                    .flat_map(|f| {
                        f32x3(axes::vec_yup_from_zup(
                            anim.local_translations_m
                                .get(f * n + j)
                                .copied()
                                .unwrap_or_default(),
                        ))
                    })
                    .collect();
                let output = bin.push(&mut root, &t, frames, json::accessor::Type::Vec3, None);
                add_linear_channel(
                    &mut samplers,
                    &mut channels,
                    input,
                    output,
                    j,
                    json::animation::Property::Translation,
                );
            }
        }
        if let Some((m, nodes)) = &marker_nodes {
            gltf_markers::add_marker_channels(
                &mut root,
                &mut bin,
                (&mut samplers, &mut channels),
                input,
                frames,
                m,
                nodes,
            );
        }
        root.push(json::Animation {
            name: Some(name.to_owned()),
            channels,
            samplers,
            extensions: None,
            extras: json::Extras::default(),
        });
    }
    if !bin.bytes.is_empty() {
        root.push(json::Buffer {
            byte_length: USize64::from(bin.bytes.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: json::Extras::default(),
        });
    }
    let text = json::serialize::to_string(&root).map_err(|e| IoError::Format {
        what: "glb".into(),
        offset: 0,
        msg: e.to_string(),
    })?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: Cow::Owned(text.into_bytes()),
        bin: (!bin.bytes.is_empty()).then_some(Cow::Owned(bin.bytes)),
    };
    glb.to_vec().map_err(|e| IoError::Format {
        what: "glb".into(),
        offset: 0,
        msg: e.to_string(),
    })
}
