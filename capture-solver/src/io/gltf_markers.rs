//! The markers of a take as animated points in a GLB (`solve --glb-markers`): a root node
//! `markers` with a child per marker, each drawing a small octahedron and animated by a
//! translation sampler (linear; a missing sample holds the nearest present one) and a scale
//! sampler (step: 1 where the marker was seen or filled, 0 where it is missing, so a viewer
//! hides it). World positions, converted to Y up by [`axes`].

use glam::DVec3;
use gltf_json as json;
use json::validation::Checked::Valid;

use super::axes;
use super::gltf::{AccessorSpec, BinBuilder};

/// Marker trajectories to draw.
#[derive(Debug, Clone, Copy)]
pub struct MarkerPoints<'a> {
    /// Marker names.
    pub names: &'a [String],
    /// Positions, frames × markers, world (Z up), metres; `None` where missing.
    pub positions_m: &'a [Option<DVec3>],
}

/// Half-size of a marker's octahedron, metres (a 14 mm marker).
const MARKER_RADIUS_M: f32 = 0.007;

fn bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

/// Adds the shared marker mesh and one node per marker under a root node; returns the root
/// (for the scene) and the marker nodes, or `None` without markers.
pub(super) fn add_marker_nodes(
    root: &mut json::Root,
    bin: &mut BinBuilder,
    markers: &MarkerPoints,
) -> Option<(json::Index<json::Node>, Vec<json::Index<json::Node>>)> {
    if markers.names.is_empty() {
        return None;
    }
    let r = MARKER_RADIUS_M;
    let corners: [[f32; 3]; 6] = [
        [r, 0.0, 0.0],
        [-r, 0.0, 0.0],
        [0.0, r, 0.0],
        [0.0, -r, 0.0],
        [0.0, 0.0, r],
        [0.0, 0.0, -r],
    ];
    // Counter-clockwise from outside.
    let faces: [[u16; 3]; 8] = [
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    let positions = bin.push_bytes(
        root,
        &bytes(corners.iter().flatten().copied()),
        AccessorSpec {
            count: corners.len(),
            component: json::accessor::ComponentType::F32,
            type_: json::accessor::Type::Vec3,
            min: Some(vec![-r, -r, -r]),
            max: Some(vec![r, r, r]),
            target: Some(json::buffer::Target::ArrayBuffer),
        },
    );
    let indices = bin.push_bytes(
        root,
        &faces
            .iter()
            .flatten()
            .flat_map(|i| i.to_le_bytes())
            .collect::<Vec<u8>>(),
        AccessorSpec {
            count: faces.len() * 3,
            component: json::accessor::ComponentType::U16,
            type_: json::accessor::Type::Scalar,
            min: None,
            max: None,
            target: Some(json::buffer::Target::ElementArrayBuffer),
        },
    );
    let material = root.push(json::Material {
        name: Some("marker".into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([0.95, 0.75, 0.1, 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            ..Default::default()
        },
        ..Default::default()
    });
    let mut attributes = std::collections::BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), positions);
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: json::Extras::default(),
        name: Some("marker".into()),
        primitives: vec![json::mesh::Primitive {
            attributes,
            extensions: None,
            extras: json::Extras::default(),
            indices: Some(indices),
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });
    let nodes: Vec<json::Index<json::Node>> = markers
        .names
        .iter()
        .map(|name| {
            root.push(json::Node {
                name: Some(name.clone()),
                mesh: Some(mesh),
                ..Default::default()
            })
        })
        .collect();
    let group = root.push(json::Node {
        name: Some("markers".into()),
        children: Some(nodes.clone()),
        ..Default::default()
    });
    Some((group, nodes))
}

/// Per-frame Y-up positions of marker `m` (a missing sample holds the nearest present one,
/// the origin when there is none) and its visibility.
fn marker_track(markers: &MarkerPoints, m: usize, frames: usize) -> (Vec<DVec3>, Vec<bool>) {
    let n = markers.names.len();
    let sample = |f: usize| markers.positions_m.get(f * n + m).copied().flatten();
    let seen: Vec<bool> = (0..frames).map(|f| sample(f).is_some()).collect();
    let mut out = vec![None; frames];
    let mut last = None;
    for (f, slot) in out.iter_mut().enumerate() {
        last = sample(f).or(last);
        *slot = last;
    }
    let mut next = None;
    for f in (0..frames).rev() {
        next = sample(f).or(next);
        if let Some(slot) = out.get_mut(f) {
            if slot.is_none() {
                *slot = next;
            }
        }
    }
    let positions = out
        .into_iter()
        .map(|p| axes::vec_yup_from_zup(p.unwrap_or(DVec3::ZERO)))
        .collect();
    (positions, seen)
}

/// Appends each marker's translation (linear) and scale (step) channels, sampled at `input`'s
/// `frames` times, to an animation's samplers and channels.
pub(super) fn add_marker_channels(
    root: &mut json::Root,
    bin: &mut BinBuilder,
    animation: (
        &mut Vec<json::animation::Sampler>,
        &mut Vec<json::animation::Channel>,
    ),
    input: json::Index<json::Accessor>,
    frames: usize,
    markers: &MarkerPoints,
    nodes: &[json::Index<json::Node>],
) {
    let (samplers, channels) = animation;
    for (m, node) in nodes.iter().enumerate() {
        let (positions, seen) = marker_track(markers, m, frames);
        let t = bin.push(
            root,
            &positions
                .iter()
                .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
                .collect::<Vec<f32>>(),
            frames,
            json::accessor::Type::Vec3,
            None,
        );
        let s = bin.push(
            root,
            &seen
                .iter()
                .flat_map(|&v| if v { [1.0f32; 3] } else { [0.0f32; 3] })
                .collect::<Vec<f32>>(),
            frames,
            json::accessor::Type::Vec3,
            None,
        );
        for (output, property, interpolation) in [
            (
                t,
                json::animation::Property::Translation,
                json::animation::Interpolation::Linear,
            ),
            (
                s,
                json::animation::Property::Scale,
                json::animation::Interpolation::Step,
            ),
        ] {
            let sampler = json::Index::new(samplers.len() as u32);
            samplers.push(json::animation::Sampler {
                input,
                interpolation: Valid(interpolation),
                output,
                extensions: None,
                extras: json::Extras::default(),
            });
            channels.push(json::animation::Channel {
                sampler,
                target: json::animation::Target {
                    node: *node,
                    path: Valid(property),
                    extensions: None,
                    extras: json::Extras::default(),
                },
                extensions: None,
                extras: json::Extras::default(),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_sample_holds_the_nearest_and_is_hidden() {
        let names = vec!["A".to_owned()];
        let p = DVec3::new(1.0, 2.0, 3.0);
        let q = DVec3::new(4.0, 5.0, 6.0);
        let positions = [None, Some(p), None, Some(q)];
        let markers = MarkerPoints {
            names: &names,
            positions_m: &positions,
        };
        let (track, seen) = marker_track(&markers, 0, 4);
        assert_eq!(seen, [false, true, false, true]);
        let y = axes::vec_yup_from_zup;
        assert_eq!(track, [y(p), y(p), y(p), y(q)]);
    }
}
