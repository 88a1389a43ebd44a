//! glTF 2.0 binary (GLB) export of an animated joint hierarchy: a tree of nodes, one per
//! joint (then one per end site), one animation with a rotation sampler per joint and a
//! translation sampler per joint whose translation moves (the root), and a skin over every
//! joint node with a skinned preview mesh ([`super::gltf_skin`]), so importers make an
//! armature. Times in seconds, linear interpolation, metres. glTF is Y up: every local
//! transform is converted by [`axes::vec_yup_from_zup`] / [`axes::rot_yup_from_zup`], which
//! conjugates the whole chain by one rotation, so world poses convert exactly as well.

use std::io::{Seek, SeekFrom, Write};

use gltf_json as json;
use json::validation::{Checked::Valid, USize64};

use super::{axes, gltf_markers, gltf_skin, IoError};
use crate::skeleton::animation::{Animation, AnimationBlock, AnimationLayout};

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

/// The binary chunk being built and the accessors that point into it: bytes held in memory,
/// and holes of a known size whose bytes are written later, straight into the file (the
/// animation's samples, which can be an hour long).
pub(super) struct BinBuilder {
    /// The pieces held in memory, in order (the holes between them are not stored).
    bytes: Vec<u8>,
    /// The chunk's length so far, holes included.
    len: usize,
    /// The chunk as pieces: `(offset in the chunk, length, Some(start in bytes) or None for a
    /// hole)`, each padded to 4 bytes.
    pieces: Vec<(usize, usize, Option<usize>)>,
}

impl BinBuilder {
    /// An empty chunk.
    pub(super) fn new() -> Self {
        Self {
            bytes: Vec::new(),
            len: 0,
            pieces: Vec::new(),
        }
    }

    /// The chunk's length, holes included.
    pub(super) fn len(&self) -> usize {
        self.len
    }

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
        let start = self.bytes.len();
        self.bytes.extend_from_slice(bytes);
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
        let padded = self.bytes.len() - start;
        self.pieces.push((self.len, padded, Some(start)));
        self.add_view(root, bytes.len(), padded, spec)
    }

    /// Appends a hole of `len` bytes (padded to 4) as one buffer view and an accessor over
    /// it; returns the accessor and the hole's offset in the chunk.
    pub(super) fn reserve(
        &mut self,
        root: &mut json::Root,
        len: usize,
        spec: AccessorSpec,
    ) -> (json::Index<json::Accessor>, usize) {
        let offset = self.len;
        let padded = len.div_ceil(4) * 4;
        self.pieces.push((offset, padded, None));
        (self.add_view(root, len, padded, spec), offset)
    }

    fn add_view(
        &mut self,
        root: &mut json::Root,
        len: usize,
        padded: usize,
        spec: AccessorSpec,
    ) -> json::Index<json::Accessor> {
        let offset = self.len;
        self.len += padded;
        let view = root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(len),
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

    /// Writes the chunk's in-memory pieces at their places after `start` (the holes are left
    /// for the caller, which may seek past them).
    fn write_pieces<W: Write + Seek>(&self, w: &mut W, start: u64) -> std::io::Result<()> {
        for &(offset, len, data) in &self.pieces {
            if let Some(from) = data {
                let bytes = self.bytes.get(from..from + len).unwrap_or(&[]);
                w.seek(SeekFrom::Start(start + offset as u64))?;
                w.write_all(bytes)?;
            }
        }
        Ok(())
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
    let layout = AnimationLayout::of(anim);
    let mut out = std::io::Cursor::new(Vec::new());
    let mut whole = Some(AnimationBlock {
        rotations: &anim.local_rotations,
        translations_m: &anim.local_translations_m,
    });
    write_glb(&mut out, "glb", &layout, name, markers, |visit| {
        match whole.take() {
            Some(block) => visit(block),
            None => Ok(()),
        }
        .map(|()| true)
    })?;
    Ok(out.into_inner())
}

/// Writes the GLB of an animation to `w` (see the module doc), its frames coming in blocks:
/// `blocks` is called with a visitor, hands it the blocks in order (as many as it has
/// ready; every frame once) and returns whether it is done. What it holds is the
/// hierarchy, the preview mesh, the markers (when given) and one block: the animation's
/// samples go straight to their places in the file (`w` is seeked). `what` names the output
/// in errors; the result is byte-identical to [`glb_from_animation_with_markers`].
pub fn write_glb<W: Write + Seek>(
    w: &mut W,
    what: &str,
    layout: &AnimationLayout,
    name: &str,
    markers: Option<&gltf_markers::MarkerPoints>,
    mut blocks: impl FnMut(
        &mut dyn FnMut(AnimationBlock) -> Result<(), IoError>,
    ) -> Result<bool, IoError>,
) -> Result<(), IoError> {
    let n = layout.joints.len();
    let frames = layout.frames;
    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("capture-solver {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut nodes: Vec<json::Node> = layout
        .joints
        .iter()
        .enumerate()
        .map(|(j, joint)| {
            let (r, t) = layout
                .first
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
    for (j, joint) in layout.joints.iter().enumerate() {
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
    let mut rest: Vec<gltf_skin::RestNode> = layout
        .joints
        .iter()
        .map(|j| gltf_skin::RestNode {
            parent: j.parent,
            offset_m: j.offset_m,
            end_site: false,
        })
        .collect();
    for (j, joint) in layout.joints.iter().enumerate() {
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
    let mut bin = BinBuilder::new();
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

    // Per joint, where its rotation and (when it moves) translation samples go in the chunk.
    let mut holes: Vec<(usize, Option<usize>)> = Vec::with_capacity(n);
    if frames > 0 {
        let times: Vec<f32> = (0..frames)
            .map(|f| (f as f64 / layout.rate_hz) as f32)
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
        drop(times);
        let samples = |components: usize, type_| {
            (
                AccessorSpec {
                    count: frames,
                    component: json::accessor::ComponentType::F32,
                    type_,
                    min: None,
                    max: None,
                    target: None,
                },
                frames * components * 4,
            )
        };
        let mut channels = Vec::new();
        let mut samplers = Vec::new();
        for j in 0..n {
            let (spec, len) = samples(4, json::accessor::Type::Vec4);
            let (output, rot_at) = bin.reserve(&mut root, len, spec);
            add_linear_channel(
                &mut samplers,
                &mut channels,
                input,
                output,
                j,
                json::animation::Property::Rotation,
            );
            let mut trans_at = None;
            if layout.translation_varies.get(j).copied().unwrap_or(false) {
                let (spec, len) = samples(3, json::accessor::Type::Vec3);
                let (output, at) = bin.reserve(&mut root, len, spec);
                trans_at = Some(at);
                add_linear_channel(
                    &mut samplers,
                    &mut channels,
                    input,
                    output,
                    j,
                    json::animation::Property::Translation,
                );
            }
            holes.push((rot_at, trans_at));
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
    if bin.len() > 0 {
        root.push(json::Buffer {
            byte_length: USize64::from(bin.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: json::Extras::default(),
        });
    }
    let format_err = |msg: String| IoError::Format {
        what: what.to_owned(),
        offset: 0,
        msg,
    };
    let mut text = json::serialize::to_vec(&root).map_err(|e| format_err(e.to_string()))?;
    // The GLB container (glTF 2.0, section 4.4): a 12-byte header, the JSON chunk padded
    // with spaces and the binary chunk padded with zeros, each to 4 bytes.
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let bin_len = bin.len();
    let total = 12 + 8 + text.len() + if bin_len > 0 { 8 + bin_len } else { 0 };
    let total = u32::try_from(total)
        .map_err(|_| format_err(format!("{total} bytes do not fit a GLB (at most 4 GiB)")))?;
    let io = |e: std::io::Error| IoError::Os {
        path: what.to_owned(),
        error: e,
    };
    let mut head = Vec::with_capacity(28 + text.len());
    head.extend_from_slice(b"glTF");
    head.extend_from_slice(&2u32.to_le_bytes());
    head.extend_from_slice(&total.to_le_bytes());
    head.extend_from_slice(&(text.len() as u32).to_le_bytes());
    head.extend_from_slice(b"JSON");
    head.extend_from_slice(&text);
    if bin_len > 0 {
        head.extend_from_slice(&(bin_len as u32).to_le_bytes());
        head.extend_from_slice(b"BIN\0");
    }
    w.seek(SeekFrom::Start(0)).map_err(io)?;
    w.write_all(&head).map_err(io)?;
    let bin_start = head.len() as u64;
    drop(head);
    bin.write_pieces(w, bin_start).map_err(io)?;
    if frames == 0 {
        return Ok(());
    }

    // The samples, block by block, each written to its place in every channel's view.
    let mut prev: Vec<Option<glam::DQuat>> = vec![None; n];
    let mut done = 0usize;
    let mut rot = Vec::new();
    let mut trans = Vec::new();
    let mut visit = |block: AnimationBlock| -> Result<(), IoError> {
        let count = block.rotations.len().checked_div(n).unwrap_or(0);
        if block.rotations.len() != count * n
            || block.translations_m.len() != count * n
            || done + count > frames
        {
            return Err(format_err(format!(
                "an animation block of {} rotations and {} translations does not fit {n} joints \
                 and the {} frames left",
                block.rotations.len(),
                block.translations_m.len(),
                frames - done
            )));
        }
        for (j, &(rot_at, trans_at)) in holes.iter().enumerate() {
            rot.clear();
            for f in 0..count {
                let mut q = axes::rot_yup_from_zup(
                    block.rotations.get(f * n + j).copied().unwrap_or_default(),
                );
                // Keep consecutive quaternions in one hemisphere so interpolation is short.
                if prev[j].is_some_and(|p| p.dot(q) < 0.0) {
                    q = -q;
                }
                prev[j] = Some(q);
                for v in [q.x as f32, q.y as f32, q.z as f32, q.w as f32] {
                    rot.extend_from_slice(&v.to_le_bytes());
                }
            }
            w.seek(SeekFrom::Start(bin_start + (rot_at + done * 16) as u64))
                .map_err(io)?;
            w.write_all(&rot).map_err(io)?;
            if let Some(at) = trans_at {
                trans.clear();
                for f in 0..count {
                    let t = block
                        .translations_m
                        .get(f * n + j)
                        .copied()
                        .unwrap_or_default();
                    for v in f32x3(axes::vec_yup_from_zup(t)) {
                        trans.extend_from_slice(&v.to_le_bytes());
                    }
                }
                w.seek(SeekFrom::Start(bin_start + (at + done * 12) as u64))
                    .map_err(io)?;
                w.write_all(&trans).map_err(io)?;
            }
        }
        done += count;
        Ok(())
    };
    while !blocks(&mut visit)? {}
    if done != frames {
        return Err(format_err(format!(
            "the animation's blocks gave {done} of its {frames} frames"
        )));
    }
    w.seek(SeekFrom::Start(u64::from(total))).map_err(io)?;
    Ok(())
}
