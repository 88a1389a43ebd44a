//! A synthetic face: a procedural head (an ellipsoid of 40 × 64 quads) with 12 smooth local
//! blend shapes (jaw open, jaw left, smile L/R, brow up L/R, blink L/R, pucker, cheek puff
//! L/R, upper lip up), 40 markers on its vertices (6 stabilising: forehead ×3, temples ×2,
//! nose bridge, moved by no shape), weights on seeded smooth curves in [0, 1], the head
//! moving rigidly with a joint of the body, and the markers measured as 3D points with
//! isotropic Gaussian noise (`noise_mm` per axis).
//!
//! The face's markers are not projected into the cameras: they are 3D points of their own
//! (`face_markers.c3d` of `synth`), drawn from random streams of their own, so a scene with
//! a face has exactly the centroids of the same scene without it.
//!
//! Head frame: glTF's (Y up, the face looking along +Z, +X the head's left), metres.

use glam::{DAffine3, DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::body::Motion;
use super::SynthError;
use crate::io::gltf_face::MorphMesh;

/// `face` of scene.json.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaceSceneConfig {
    /// The face's name (its markers are `name:marker` in the take).
    pub name: String,
    /// The joint that carries the head.
    pub joint: String,
    /// The head's centre in the joint's frame, metres.
    pub joint_from_head_m: [f64; 3],
    /// Marker noise, millimetres (standard deviation per axis).
    pub noise_mm: f64,
    /// The slowest weight curve's frequency, Hz (shape `s` runs at `(1 + 0.15 s)` times it).
    pub weight_hz: f64,
}

impl Default for FaceSceneConfig {
    fn default() -> Self {
        Self {
            name: "head".into(),
            joint: "Head".into(),
            joint_from_head_m: [0.0, 0.0, 0.12],
            noise_mm: 0.2,
            weight_hz: 0.3,
        }
    }
}

/// Ellipsoid semi-axes of the head (x: half width, y: half height, z: half depth), metres.
const RADII_M: [f64; 3] = [0.075, 0.105, 0.09];
/// Latitude rings and longitude segments of the head mesh.
const RINGS: usize = 40;
const SEGMENTS: usize = 64;

/// A shape: centre (azimuth, elevation in degrees on the ellipsoid), radius of its compact
/// falloff `(1 − (d/r)²)²`, displacement at full weight (head frame, metres), mirrored to
/// the head's right as well when `mirror` names the right side's shape.
struct ShapeDef {
    name: &'static str,
    at_deg: [f64; 2],
    radius_m: f64,
    delta_m: [f64; 3],
}

const SHAPES: [ShapeDef; 12] = [
    ShapeDef {
        name: "jaw_open",
        at_deg: [0.0, -45.0],
        radius_m: 0.06,
        delta_m: [0.0, -0.020, -0.006],
    },
    ShapeDef {
        name: "jaw_left",
        at_deg: [0.0, -45.0],
        radius_m: 0.06,
        delta_m: [0.010, 0.0, 0.0],
    },
    ShapeDef {
        name: "smile_l",
        at_deg: [20.0, -25.0],
        radius_m: 0.025,
        delta_m: [0.008, 0.008, -0.003],
    },
    ShapeDef {
        name: "smile_r",
        at_deg: [-20.0, -25.0],
        radius_m: 0.025,
        delta_m: [-0.008, 0.008, -0.003],
    },
    ShapeDef {
        name: "brow_up_l",
        at_deg: [25.0, 31.0],
        radius_m: 0.022,
        delta_m: [0.0, 0.010, 0.002],
    },
    ShapeDef {
        name: "brow_up_r",
        at_deg: [-25.0, 31.0],
        radius_m: 0.022,
        delta_m: [0.0, 0.010, 0.002],
    },
    ShapeDef {
        name: "blink_l",
        at_deg: [25.0, 17.0],
        radius_m: 0.016,
        delta_m: [0.0, -0.008, 0.002],
    },
    ShapeDef {
        name: "blink_r",
        at_deg: [-25.0, 17.0],
        radius_m: 0.016,
        delta_m: [0.0, -0.008, 0.002],
    },
    ShapeDef {
        name: "pucker",
        at_deg: [0.0, -25.0],
        radius_m: 0.025,
        delta_m: [0.0, 0.0, 0.012],
    },
    ShapeDef {
        name: "cheek_puff_l",
        at_deg: [42.0, -12.0],
        radius_m: 0.03,
        delta_m: [0.010, 0.0, 0.004],
    },
    ShapeDef {
        name: "cheek_puff_r",
        at_deg: [-42.0, -12.0],
        radius_m: 0.03,
        delta_m: [-0.010, 0.0, 0.004],
    },
    ShapeDef {
        name: "lip_upper_up",
        at_deg: [0.0, -18.0],
        radius_m: 0.015,
        delta_m: [0.0, 0.007, 0.002],
    },
];

/// Markers: name, (azimuth, elevation) in degrees, stabilising.
const MARKERS: [(&str, f64, f64, bool); 40] = [
    ("forehead_c", 0.0, 48.0, true),
    ("forehead_l", 20.0, 46.0, true),
    ("forehead_r", -20.0, 46.0, true),
    ("temple_l", 62.0, 22.0, true),
    ("temple_r", -62.0, 22.0, true),
    ("nose_bridge", 0.0, 16.0, true),
    ("brow_l_in", 12.0, 31.0, false),
    ("brow_l_mid", 25.0, 32.0, false),
    ("brow_l_out", 37.0, 29.0, false),
    ("brow_r_in", -12.0, 31.0, false),
    ("brow_r_mid", -25.0, 32.0, false),
    ("brow_r_out", -37.0, 29.0, false),
    ("lid_l_up", 22.0, 19.0, false),
    ("lid_l_out", 31.0, 17.0, false),
    ("lid_r_up", -22.0, 19.0, false),
    ("lid_r_out", -31.0, 17.0, false),
    ("cheekbone_l", 48.0, 8.0, false),
    ("cheekbone_r", -48.0, 8.0, false),
    ("cheek_l_a", 40.0, -6.0, false),
    ("cheek_l_b", 50.0, -16.0, false),
    ("cheek_l_c", 34.0, -18.0, false),
    ("cheek_r_a", -40.0, -6.0, false),
    ("cheek_r_b", -50.0, -16.0, false),
    ("cheek_r_c", -34.0, -18.0, false),
    ("mouth_l", 19.0, -25.0, false),
    ("mouth_r", -19.0, -25.0, false),
    ("lip_up_c", 0.0, -19.0, false),
    ("lip_up_l", 8.0, -20.0, false),
    ("lip_up_r", -8.0, -20.0, false),
    ("lip_lo_c", 0.0, -30.0, false),
    ("lip_lo_l", 8.0, -29.0, false),
    ("lip_lo_r", -8.0, -29.0, false),
    ("chin_c", 0.0, -46.0, false),
    ("chin_l", 15.0, -42.0, false),
    ("chin_r", -15.0, -42.0, false),
    ("jaw_l", 30.0, -36.0, false),
    ("jaw_r", -30.0, -36.0, false),
    ("nose_tip", 0.0, 4.0, false),
    ("nose_l", 9.0, 0.0, false),
    ("nose_r", -9.0, 0.0, false),
];

/// A point of the ellipsoid at azimuth `az` (from +Z towards +X) and elevation `el`, radians.
fn on_head(az: f64, el: f64) -> DVec3 {
    DVec3::new(
        RADII_M[0] * el.cos() * az.sin(),
        RADII_M[1] * el.sin(),
        RADII_M[2] * el.cos() * az.cos(),
    )
}

/// The procedural head: an ellipsoid mesh with the 12 shapes as morph targets.
pub fn head_mesh(name: &str) -> MorphMesh {
    let mut positions = vec![on_head(0.0, -std::f64::consts::FRAC_PI_2)];
    for ring in 1..RINGS {
        let el = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * ring as f64 / RINGS as f64;
        for seg in 0..SEGMENTS {
            let az = std::f64::consts::TAU * seg as f64 / SEGMENTS as f64;
            positions.push(on_head(az, el));
        }
    }
    positions.push(on_head(0.0, std::f64::consts::FRAC_PI_2));
    let top = (positions.len() - 1) as u32;
    let ring_at = |ring: usize, seg: usize| (1 + (ring - 1) * SEGMENTS + seg % SEGMENTS) as u32;
    let mut triangles = Vec::new();
    for seg in 0..SEGMENTS {
        // Counter-clockwise seen from outside.
        triangles.push([0, ring_at(1, seg + 1), ring_at(1, seg)]);
        triangles.push([top, ring_at(RINGS - 1, seg), ring_at(RINGS - 1, seg + 1)]);
    }
    for ring in 1..RINGS - 1 {
        for seg in 0..SEGMENTS {
            let (a, b) = (ring_at(ring, seg), ring_at(ring, seg + 1));
            let (c, d) = (ring_at(ring + 1, seg), ring_at(ring + 1, seg + 1));
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    let targets = SHAPES
        .iter()
        .map(|s| {
            let centre = on_head(s.at_deg[0].to_radians(), s.at_deg[1].to_radians());
            let delta = DVec3::from_array(s.delta_m);
            positions
                .iter()
                .map(|p| {
                    let u = (*p - centre).length() / s.radius_m;
                    let f = if u < 1.0 { (1.0 - u * u).powi(2) } else { 0.0 };
                    let d = delta * f;
                    [d.x as f32, d.y as f32, d.z as f32]
                })
                .collect()
        })
        .collect();
    MorphMesh {
        name: name.to_owned(),
        positions: positions
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect(),
        triangles,
        target_names: SHAPES.iter().map(|s| s.name.to_owned()).collect(),
        targets,
        mesh_index: 0,
        nodes: vec![0],
    }
}

/// The vertex of `mesh` nearest each marker's place, and whether it is stabilising.
pub fn marker_vertices(mesh: &MorphMesh) -> Vec<(String, u32, bool)> {
    MARKERS
        .iter()
        .map(|&(name, az, el, stabilising)| {
            let at = on_head(az.to_radians(), el.to_radians());
            let v = mesh
                .positions
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let p = DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                    (i, (p - at).length_squared())
                })
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                .map_or(0, |(i, _)| i as u32);
            (name.to_owned(), v, stabilising)
        })
        .collect()
}

/// A face's truth in a generated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceTruth {
    /// The config it came from.
    pub config: FaceSceneConfig,
    /// The head mesh with its morph targets.
    pub mesh: MorphMesh,
    /// Markers: name, vertex, stabilising.
    pub markers: Vec<(String, u32, bool)>,
    /// True weights, `weights[frame * shapes + s]`.
    pub weights: Vec<f64>,
    /// `world_from_head` per frame.
    pub world_from_head: Vec<DAffine3>,
    /// Measured markers (with noise), `measured_m[frame * markers + k]`, world.
    pub measured_m: Vec<DVec3>,
}

impl FaceTruth {
    /// Shape names.
    pub fn shapes(&self) -> &[String] {
        &self.mesh.target_names
    }

    /// Names of its markers in the take, `face:marker`.
    pub fn take_names(&self) -> Vec<String> {
        self.markers
            .iter()
            .map(|m| format!("{}:{}", self.config.name, m.0))
            .collect()
    }
}

/// Checks the face config, naming the field.
pub fn validate(c: &FaceSceneConfig, motion: &Motion) -> Result<(), SynthError> {
    let bad = |field, what: String| Err(SynthError::Config { field, what });
    if motion.joint(&c.joint).is_none() {
        return bad("face.joint", format!("the body has no joint {:?}", c.joint));
    }
    if c.name.trim().is_empty() {
        return bad("face.name", "empty".into());
    }
    if !(c.noise_mm.is_finite() && c.noise_mm >= 0.0) {
        return bad("face.noise_mm", format!("must be ≥ 0, got {}", c.noise_mm));
    }
    if !(c.weight_hz.is_finite() && c.weight_hz >= 0.0) {
        return bad(
            "face.weight_hz",
            format!("must be ≥ 0, got {}", c.weight_hz),
        );
    }
    if !c.joint_from_head_m.iter().all(|v| v.is_finite()) {
        return bad("face.joint_from_head_m", "must be finite".into());
    }
    Ok(())
}

/// The face over `frames` frames: weights on seeded curves, the head on the joint (its
/// glTF Y-up frame turned to stand up in the Z-up world), noisy marker measurements.
pub fn generate(
    c: &FaceSceneConfig,
    motion: &Motion,
    seed: u64,
    frames: usize,
    rate_hz: f64,
) -> Result<FaceTruth, SynthError> {
    validate(c, motion)?;
    let joint = motion.joint(&c.joint).unwrap_or(0);
    let mesh = head_mesh(&c.name);
    let markers = marker_vertices(&mesh);
    let shapes = mesh.targets.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(u64::MAX - 6);
    let phases: Vec<[f64; 2]> = (0..shapes)
        .map(|_| {
            [
                rng.gen_range(0.0..std::f64::consts::TAU),
                rng.gen_range(0.0..std::f64::consts::TAU),
            ]
        })
        .collect();
    let mut weights = Vec::with_capacity(frames * shapes);
    for f in 0..frames {
        let t = f as f64 / rate_hz;
        for (s, ph) in phases.iter().enumerate() {
            let w = std::f64::consts::TAU * c.weight_hz * (1.0 + 0.15 * s as f64) * t;
            let u = 0.5 + 0.5 * (0.7 * (w + ph[0]).sin() + 0.3 * (2.3 * w + ph[1]).sin());
            // Stretched past the box and clamped: each shape rests at 0 and at 1 for a while.
            weights.push((1.25 * u - 0.125).clamp(0.0, 1.0));
        }
    }
    let joint_from_head = DAffine3::from_rotation_translation(
        DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2),
        DVec3::from_array(c.joint_from_head_m),
    );
    let world_from_head: Vec<DAffine3> = (0..frames)
        .map(|f| motion.world_from_joints(f)[joint] * joint_from_head)
        .collect();
    let v = |p: [f32; 3]| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let sigma = c.noise_mm * 1e-3;
    let normal = Normal::new(0.0, sigma.max(0.0)).map_err(|e| SynthError::Config {
        field: "face.noise_mm",
        what: e.to_string(),
    })?;
    let mut noise_rng = ChaCha8Rng::seed_from_u64(seed);
    noise_rng.set_stream(u64::MAX - 7);
    let mut measured_m = Vec::with_capacity(frames * markers.len());
    for f in 0..frames {
        let w = &weights[f * shapes..(f + 1) * shapes];
        for (_, vertex, _) in &markers {
            let i = *vertex as usize;
            let mut p = mesh.positions.get(i).copied().map_or(DVec3::ZERO, v);
            for (s, ws) in w.iter().enumerate() {
                p += mesh.targets[s].get(i).copied().map_or(DVec3::ZERO, v) * *ws;
            }
            let noise = DVec3::new(
                normal.sample(&mut noise_rng),
                normal.sample(&mut noise_rng),
                normal.sample(&mut noise_rng),
            );
            measured_m.push(world_from_head[f].transform_point3(p) + noise);
        }
    }
    Ok(FaceTruth {
        config: c.clone(),
        mesh,
        markers,
        weights,
        world_from_head,
        measured_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markers_sit_on_distinct_vertices_and_no_shape_moves_a_stabilising_one() {
        let mesh = head_mesh("head");
        let markers = marker_vertices(&mesh);
        assert_eq!(markers.len(), 40);
        let mut vertices: Vec<u32> = markers.iter().map(|m| m.1).collect();
        vertices.sort_unstable();
        vertices.dedup();
        assert_eq!(vertices.len(), 40, "two markers share a vertex");
        assert_eq!(mesh.targets.len(), 12);
        for (name, v, stabilising) in &markers {
            let moved = mesh
                .targets
                .iter()
                .map(|t| {
                    let d = t[*v as usize];
                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
                })
                .fold(0.0f32, f32::max);
            if *stabilising {
                assert!(moved == 0.0, "{name} moves by {moved}");
            }
        }
        // Every shape moves at least two markers by 2 mm or more.
        for (s, t) in mesh.targets.iter().enumerate() {
            let moved = markers
                .iter()
                .filter(|m| {
                    let d = t[m.1 as usize];
                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() > 0.002
                })
                .count();
            assert!(moved >= 2, "{}: {moved}", mesh.target_names[s]);
        }
    }
}
