//! The skin of `solved.glb` and its preview mesh: every joint node (end sites included) is a
//! joint of one skin, and a body of capsules, one per bone, is bound to it, so that Blender,
//! three.js and game engines import an armature that drives a visible mesh.
//!
//! **Bind pose**: the skeleton at rest (every local rotation the identity, every local
//! translation the joint's rest offset), lifted so that its lowest joint or end site is on
//! the floor. The inverse bind matrices are therefore pure translations.
//!
//! **Skinning**: linear blend skinning (glTF's only skinning model). A capsule's vertices
//! follow its bone; within the last 30 % towards a child joint they blend up to 50/50 with
//! the child, and within the first 30 % from the bone's joint up to 50/50 with that joint's
//! parent, so the mesh bends smoothly at a joint. Dual-quaternion skinning is not a glTF
//! feature; a viewer that has it (Blender: the armature modifier's *Preserve Volume*) can
//! apply it to the same weights.

use glam::DVec3;
use gltf_json as json;
use json::validation::Checked::Valid;

use super::axes;
use super::gltf::{AccessorSpec, BinBuilder};

/// A node of the skeleton at rest, in the order of the GLB's joint nodes (joints, then end
/// sites).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestNode {
    /// Parent node (parents come first).
    pub parent: Option<usize>,
    /// Rest translation of `parent_from_node`, Z-up, metres.
    pub offset_m: DVec3,
    /// Whether the node is an end site (a leaf without a joint of its own).
    pub end_site: bool,
}

/// Segments around a capsule.
const AROUND: usize = 12;
/// Rings in each hemispherical cap (poles excluded).
const CAP_RINGS: usize = 3;
/// Bones shorter than this get no capsule, metres.
const MIN_BONE_M: f64 = 0.01;
/// Fraction of a bone, at each end, over which weights blend with the neighbouring joint.
const BLEND_FRACTION: f64 = 0.3;

/// Capsule radius for a bone of length `length_m`, metres.
fn capsule_radius_m(length_m: f64) -> f64 {
    (0.15 * length_m).clamp(0.02, 0.06)
}

/// Bind-pose world positions of the rest nodes, Y-up (glTF), metres.
pub fn bind_positions_yup(nodes: &[RestNode]) -> Vec<DVec3> {
    let mut zup: Vec<DVec3> = Vec::with_capacity(nodes.len());
    for node in nodes {
        let base = node
            .parent
            .and_then(|p| zup.get(p).copied())
            .unwrap_or(DVec3::ZERO);
        zup.push(base + node.offset_m);
    }
    let floor = zup.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    let lift = if floor.is_finite() { -floor } else { 0.0 };
    zup.iter()
        .map(|p| axes::vec_yup_from_zup(*p + DVec3::Z * lift))
        .collect()
}

/// The mesh's vertices and triangles (mesh space = bind-pose world, Y up).
#[derive(Debug, Default)]
struct MeshData {
    positions: Vec<DVec3>,
    normals: Vec<DVec3>,
    joints: Vec<[u16; 4]>,
    weights: Vec<[f32; 4]>,
    indices: Vec<u32>,
}

/// Weights of a vertex at axial fraction `s` along a bone of `joint`: blends with `before`
/// (the joint's parent) near the start and with `after` (the child) near the end.
fn vertex_weights(
    s: f64,
    joint: usize,
    before: Option<usize>,
    after: Option<usize>,
) -> ([u16; 4], [f32; 4]) {
    let smooth = |x: f64| {
        let x = x.clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    };
    let w_before = before.map_or(0.0, |_| 0.5 * (1.0 - smooth(s / BLEND_FRACTION)));
    let w_after = after.map_or(0.0, |_| {
        0.5 * smooth((s - (1.0 - BLEND_FRACTION)) / BLEND_FRACTION)
    });
    let w_joint = 1.0 - w_before - w_after;
    let mut idx = [0u16; 4];
    let mut w = [0f32; 4];
    let mut k = 0;
    for (j, wj) in [(Some(joint), w_joint), (before, w_before), (after, w_after)] {
        if let (Some(j), true) = (j, wj > 1e-6) {
            if let (Some(slot_i), Some(slot_w), Ok(j)) =
                (idx.get_mut(k), w.get_mut(k), u16::try_from(j))
            {
                *slot_i = j;
                *slot_w = wj as f32;
                k += 1;
            }
        }
    }
    // Renormalise in f32 so the stored weights sum to one to float precision.
    let sum: f32 = w.iter().sum();
    if sum > 0.0 {
        for x in &mut w {
            *x /= sum;
        }
    }
    (idx, w)
}

impl MeshData {
    /// Appends a capsule around the segment `a → b`, skinned to `joint` (see the module
    /// doc for the blend with `before` and `after`).
    fn capsule(
        &mut self,
        a: DVec3,
        b: DVec3,
        joint: usize,
        before: Option<usize>,
        after: Option<usize>,
    ) {
        let axis = b - a;
        let length = axis.length();
        let Some(dir) = axis.try_normalize() else {
            return;
        };
        let r = capsule_radius_m(length);
        let (u, v) = dir.any_orthonormal_pair();
        let Ok(first) = u32::try_from(self.positions.len()) else {
            return;
        };
        let push = |p: DVec3, n: DVec3, mesh: &mut Self| {
            let s = (p - a).dot(dir) / length;
            let (ji, wi) = vertex_weights(s, joint, before, after);
            mesh.positions.push(p);
            mesh.normals.push(n);
            mesh.joints.push(ji);
            mesh.weights.push(wi);
        };
        // Pole at the start, rings from the start cap through the end cap, pole at the end.
        push(a - dir * r, -dir, self);
        let mut rings: Vec<(DVec3, f64)> = Vec::new();
        for k in 1..=CAP_RINGS {
            let phi = -std::f64::consts::FRAC_PI_2 * (1.0 - k as f64 / CAP_RINGS as f64);
            rings.push((a, phi));
        }
        for k in 0..CAP_RINGS {
            let phi = std::f64::consts::FRAC_PI_2 * (k as f64 / CAP_RINGS as f64);
            rings.push((b, phi));
        }
        for &(centre, phi) in &rings {
            for i in 0..AROUND {
                let theta = std::f64::consts::TAU * i as f64 / AROUND as f64;
                let radial = u * theta.cos() + v * theta.sin();
                let n = dir * phi.sin() + radial * phi.cos();
                push(centre + n * r, n, self);
            }
        }
        push(b + dir * r, dir, self);
        let ring_count = rings.len() as u32;
        let around = AROUND as u32;
        let last = first + 1 + ring_count * around;
        let ring = |k: u32, i: u32| first + 1 + k * around + i % around;
        // Counter-clockwise seen from outside.
        for i in 0..around {
            self.indices.extend([first, ring(0, i + 1), ring(0, i)]);
        }
        for k in 0..ring_count.saturating_sub(1) {
            for i in 0..around {
                let (p0, p1, q0, q1) = (
                    ring(k, i),
                    ring(k, i + 1),
                    ring(k + 1, i),
                    ring(k + 1, i + 1),
                );
                self.indices.extend([p0, p1, q1, p0, q1, q0]);
            }
        }
        for i in 0..around {
            let k = ring_count - 1;
            self.indices.extend([ring(k, i), ring(k, i + 1), last]);
        }
    }
}

/// A capsule per bone (a node and its parent) of the rest skeleton.
fn preview_mesh(nodes: &[RestNode], bind: &[DVec3]) -> MeshData {
    let mut mesh = MeshData::default();
    let has_children: Vec<bool> = (0..nodes.len())
        .map(|j| nodes.iter().any(|n| n.parent == Some(j)))
        .collect();
    for (k, node) in nodes.iter().enumerate() {
        let Some(j) = node.parent else { continue };
        let (Some(&a), Some(&b)) = (bind.get(j), bind.get(k)) else {
            continue;
        };
        if (b - a).length() < MIN_BONE_M {
            continue;
        }
        let before = nodes.get(j).and_then(|n| n.parent);
        let after = (!node.end_site && has_children.get(k).copied().unwrap_or(false)).then_some(k);
        mesh.capsule(a, b, j, before, after);
    }
    mesh
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn vec3_bytes(values: &[DVec3]) -> Vec<u8> {
    f32_bytes(
        values
            .iter()
            .flat_map(|v| [v.x as f32, v.y as f32, v.z as f32]),
    )
}

/// Adds the skin (every node of `nodes` a joint, nodes `0..nodes.len()` of `root`), the
/// inverse bind matrices, the preview mesh and a root node holding mesh and skin; returns
/// that node for the scene's roots, or `None` for an empty skeleton (nothing is added).
pub(super) fn add_skinned_preview(
    root: &mut json::Root,
    bin: &mut BinBuilder,
    nodes: &[RestNode],
) -> Option<json::Index<json::Node>> {
    let bind = bind_positions_yup(nodes);
    let mesh = preview_mesh(nodes, &bind);
    if mesh.positions.is_empty() || nodes.len() > usize::from(u16::MAX) {
        return None;
    }
    let ibm = bin.push_bytes(
        root,
        &f32_bytes(bind.iter().flat_map(|p| {
            [
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
                -p.x as f32,
                -p.y as f32,
                -p.z as f32,
                1.0,
            ]
        })),
        AccessorSpec {
            count: bind.len(),
            component: json::accessor::ComponentType::F32,
            type_: json::accessor::Type::Mat4,
            min: None,
            max: None,
            target: None,
        },
    );
    let skin = root.push(json::Skin {
        extensions: None,
        extras: json::Extras::default(),
        inverse_bind_matrices: Some(ibm),
        joints: (0..nodes.len())
            .map(|j| json::Index::new(j as u32))
            .collect(),
        name: Some("skeleton".into()),
        skeleton: Some(json::Index::new(0)),
    });

    let vertex = |count, component, type_| AccessorSpec {
        count,
        component,
        type_,
        min: None,
        max: None,
        target: Some(json::buffer::Target::ArrayBuffer),
    };
    let n = mesh.positions.len();
    let lo = mesh
        .positions
        .iter()
        .fold(DVec3::INFINITY, |m, p| m.min(*p));
    let hi = mesh
        .positions
        .iter()
        .fold(DVec3::NEG_INFINITY, |m, p| m.max(*p));
    let positions = bin.push_bytes(
        root,
        &vec3_bytes(&mesh.positions),
        AccessorSpec {
            min: Some(vec![lo.x as f32, lo.y as f32, lo.z as f32]),
            max: Some(vec![hi.x as f32, hi.y as f32, hi.z as f32]),
            ..vertex(
                n,
                json::accessor::ComponentType::F32,
                json::accessor::Type::Vec3,
            )
        },
    );
    let normals = bin.push_bytes(
        root,
        &vec3_bytes(&mesh.normals),
        vertex(
            n,
            json::accessor::ComponentType::F32,
            json::accessor::Type::Vec3,
        ),
    );
    let joints = bin.push_bytes(
        root,
        &mesh
            .joints
            .iter()
            .flatten()
            .flat_map(|j| j.to_le_bytes())
            .collect::<Vec<u8>>(),
        vertex(
            n,
            json::accessor::ComponentType::U16,
            json::accessor::Type::Vec4,
        ),
    );
    let weights = bin.push_bytes(
        root,
        &f32_bytes(mesh.weights.iter().flatten().copied()),
        vertex(
            n,
            json::accessor::ComponentType::F32,
            json::accessor::Type::Vec4,
        ),
    );
    let indices = bin.push_bytes(
        root,
        &mesh
            .indices
            .iter()
            .flat_map(|i| i.to_le_bytes())
            .collect::<Vec<u8>>(),
        AccessorSpec {
            count: mesh.indices.len(),
            component: json::accessor::ComponentType::U32,
            type_: json::accessor::Type::Scalar,
            min: None,
            max: None,
            target: Some(json::buffer::Target::ElementArrayBuffer),
        },
    );
    let material = root.push(json::Material {
        name: Some("preview".into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([0.55, 0.62, 0.72, 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(0.8),
            ..Default::default()
        },
        ..Default::default()
    });
    let mut attributes = std::collections::BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), positions);
    attributes.insert(Valid(json::mesh::Semantic::Normals), normals);
    attributes.insert(Valid(json::mesh::Semantic::Joints(0)), joints);
    attributes.insert(Valid(json::mesh::Semantic::Weights(0)), weights);
    let mesh_index = root.push(json::Mesh {
        extensions: None,
        extras: json::Extras::default(),
        name: Some("preview".into()),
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
    Some(root.push(json::Node {
        name: Some("preview".into()),
        mesh: Some(mesh_index),
        skin: Some(skin),
        ..Default::default()
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain() -> Vec<RestNode> {
        vec![
            RestNode {
                parent: None,
                offset_m: DVec3::new(0.0, 0.0, 1.0),
                end_site: false,
            },
            RestNode {
                parent: Some(0),
                offset_m: DVec3::new(0.0, 0.0, -0.5),
                end_site: false,
            },
            RestNode {
                parent: Some(1),
                offset_m: DVec3::new(0.0, 0.0, -0.4),
                end_site: true,
            },
        ]
    }

    #[test]
    fn bind_pose_stands_on_the_floor() {
        let bind = bind_positions_yup(&chain());
        // Y up: the end site (lowest) is at height 0, the root 0.9 m above it.
        assert!(bind[2].y.abs() < 1e-12);
        assert!((bind[0].y - 0.9).abs() < 1e-12);
    }

    #[test]
    fn weights_sum_to_one_and_blend_at_joints() {
        for s in [-0.2, 0.0, 0.1, 0.5, 0.9, 1.0, 1.2] {
            let (_, w) = vertex_weights(s, 1, Some(0), Some(2));
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{s}: {w:?}");
        }
        let (j, w) = vertex_weights(1.0, 1, Some(0), Some(2));
        assert_eq!(j[..2], [1, 2]);
        assert!((w[0] - 0.5).abs() < 1e-6);
        let (j, w) = vertex_weights(0.5, 1, Some(0), Some(2));
        assert_eq!((j[0], w[0]), (1, 1.0));
    }

    #[test]
    fn capsules_are_closed_and_indexed_in_range() {
        let nodes = chain();
        let mesh = preview_mesh(&nodes, &bind_positions_yup(&nodes));
        assert!(!mesh.positions.is_empty());
        assert_eq!(mesh.indices.len() % 3, 0);
        assert!(mesh
            .indices
            .iter()
            .all(|&i| (i as usize) < mesh.positions.len()));
        // A closed surface: every edge is shared by exactly two triangles.
        let mut edges = std::collections::BTreeMap::new();
        for t in mesh.indices.chunks(3) {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        assert!(edges.values().all(|&c| c == 2));
        assert!(mesh.normals.iter().all(|n| (n.length() - 1.0).abs() < 1e-9));
    }
}
