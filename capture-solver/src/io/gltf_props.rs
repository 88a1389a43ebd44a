//! Props in glTF: one node per prop at the scene's root, animated by a translation and a
//! rotation sampler (the pivot frame, `world_from_pivot`), appended to an existing GLB (the
//! solved skeleton's, whose meshes, nodes and animation are kept) or written alone.
//! Keyframes are the frames with a pose (linear interpolation across the others); times are
//! seconds from the take's first frame; Y up through [`super::axes`].

use std::borrow::Cow;

use gltf_json as json;
use json::validation::{Checked::Valid, USize64};

use super::{axes, IoError};
use crate::rigid::PropTrack;

fn format_error(msg: String) -> IoError {
    IoError::Format {
        what: "glb".into(),
        offset: 0,
        msg,
    }
}

/// Appends raw f32 values to `bin` as a buffer view and accessor of buffer 0.
fn push_accessor(
    root: &mut json::Root,
    bin: &mut Vec<u8>,
    values: &[f32],
    count: usize,
    type_: json::accessor::Type,
    min_max: Option<(f32, f32)>,
) -> json::Index<json::Accessor> {
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let offset = bin.len();
    for v in values {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    let view = root.push(json::buffer::View {
        buffer: json::Index::new(0),
        byte_length: USize64::from(values.len() * 4),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        name: None,
        target: None,
        extensions: None,
        extras: json::Extras::default(),
    });
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: Some(USize64(0)),
        count: USize64::from(count),
        component_type: Valid(json::accessor::GenericComponentType(
            json::accessor::ComponentType::F32,
        )),
        extensions: None,
        extras: json::Extras::default(),
        type_: Valid(type_),
        min: min_max.map(|(lo, _)| json::Value::from(vec![lo])),
        max: min_max.map(|(_, hi)| json::Value::from(vec![hi])),
        name: None,
        normalized: false,
        sparse: None,
    })
}

/// The GLB `base` (or an empty scene when `None`) with a node and its animation channels
/// for each prop; channels join the first animation when there is one.
pub fn add_props(
    base: Option<&[u8]>,
    tracks: &[PropTrack],
    rate_hz: f64,
) -> Result<Vec<u8>, IoError> {
    let (mut root, mut bin) = match base {
        Some(bytes) => {
            let glb =
                gltf::binary::Glb::from_slice(bytes).map_err(|e| format_error(e.to_string()))?;
            let root: json::Root =
                serde_json::from_slice(&glb.json).map_err(|e| format_error(e.to_string()))?;
            (root, glb.bin.map(Cow::into_owned).unwrap_or_default())
        }
        None => (
            json::Root {
                asset: json::Asset {
                    generator: Some(format!("capture-solver {}", env!("CARGO_PKG_VERSION"))),
                    ..Default::default()
                },
                ..Default::default()
            },
            Vec::new(),
        ),
    };
    if root.scenes.is_empty() {
        let scene = root.push(json::Scene {
            nodes: Vec::new(),
            name: Some("props".into()),
            extensions: None,
            extras: json::Extras::default(),
        });
        root.scene = Some(scene);
    }
    let scene = root.scene.map_or(0, |s| s.value());
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    for track in tracks {
        let keys: Vec<(f32, glam::DVec3, glam::DQuat)> = track
            .poses
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                p.as_ref().map(|p| {
                    let (q, x) = p.world_from_pivot(&track.def);
                    (
                        (i as f64 / rate_hz) as f32,
                        axes::vec_yup_from_zup(x),
                        axes::rot_yup_from_zup(q),
                    )
                })
            })
            .collect();
        let first = keys.first().copied();
        let node = root.push(json::Node {
            name: Some(track.def.name.clone()),
            translation: first.map(|(_, x, _)| [x.x as f32, x.y as f32, x.z as f32]),
            rotation: first.map(|(_, _, q)| {
                json::scene::UnitQuaternion([q.x as f32, q.y as f32, q.z as f32, q.w as f32])
            }),
            ..Default::default()
        });
        if let Some(s) = root.scenes.get_mut(scene) {
            s.nodes.push(node);
        }
        if keys.is_empty() {
            continue;
        }
        let times: Vec<f32> = keys.iter().map(|k| k.0).collect();
        let (t0, t1) = (times[0], times[times.len() - 1]);
        let input = push_accessor(
            &mut root,
            &mut bin,
            &times,
            keys.len(),
            json::accessor::Type::Scalar,
            Some((t0, t1)),
        );
        let position: Vec<f32> = keys
            .iter()
            .flat_map(|k| [k.1.x as f32, k.1.y as f32, k.1.z as f32])
            .collect();
        let mut rotation = Vec::with_capacity(keys.len() * 4);
        let mut prev: Option<glam::DQuat> = None;
        for k in &keys {
            let mut q = k.2;
            // One hemisphere, so that interpolation takes the short way.
            if prev.is_some_and(|p| p.dot(q) < 0.0) {
                q = -q;
            }
            prev = Some(q);
            rotation.extend([q.x as f32, q.y as f32, q.z as f32, q.w as f32]);
        }
        for (values, type_, property) in [
            (
                position,
                json::accessor::Type::Vec3,
                json::animation::Property::Translation,
            ),
            (
                rotation,
                json::accessor::Type::Vec4,
                json::animation::Property::Rotation,
            ),
        ] {
            let output = push_accessor(&mut root, &mut bin, &values, keys.len(), type_, None);
            let sampler = samplers.len() as u32;
            samplers.push(json::animation::Sampler {
                input,
                interpolation: Valid(json::animation::Interpolation::Linear),
                output,
                extensions: None,
                extras: json::Extras::default(),
            });
            channels.push((sampler, node, property));
        }
    }
    if !channels.is_empty() {
        let to_channel = |offset: u32,
                          (sampler, node, property): (
            u32,
            json::Index<json::Node>,
            json::animation::Property,
        )| {
            json::animation::Channel {
                sampler: json::Index::new(sampler + offset),
                target: json::animation::Target {
                    node,
                    path: Valid(property),
                    extensions: None,
                    extras: json::Extras::default(),
                },
                extensions: None,
                extras: json::Extras::default(),
            }
        };
        if let Some(anim) = root.animations.first_mut() {
            let offset = anim.samplers.len() as u32;
            anim.samplers.extend(samplers);
            anim.channels
                .extend(channels.into_iter().map(|c| to_channel(offset, c)));
        } else {
            let channels = channels.into_iter().map(|c| to_channel(0, c)).collect();
            root.push(json::Animation {
                name: Some("props".into()),
                channels,
                samplers,
                extensions: None,
                extras: json::Extras::default(),
            });
        }
    }
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    if !bin.is_empty() {
        match root.buffers.first_mut() {
            Some(b) => b.byte_length = USize64::from(bin.len()),
            None => {
                root.push(json::Buffer {
                    byte_length: USize64::from(bin.len()),
                    name: None,
                    uri: None,
                    extensions: None,
                    extras: json::Extras::default(),
                });
            }
        }
    }
    let text = json::serialize::to_string(&root).map_err(|e| format_error(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: 0,
        },
        json: Cow::Owned(text.into_bytes()),
        bin: (!bin.is_empty()).then_some(Cow::Owned(bin)),
    };
    glb.to_vec().map_err(|e| format_error(e.to_string()))
}
