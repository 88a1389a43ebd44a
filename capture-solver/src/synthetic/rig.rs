//! Synthetic camera rigs: cameras on one or two rings around the capture volume.

use calibration::{Camera, CameraRig, Distortion, Intrinsics, RigidTransform};
use glam::{DMat3, DQuat, DVec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How the cameras are arranged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RigLayout {
    /// One ring at `height_m`, heights alternating ±0.3 m.
    Ring,
    /// Two rings, at `height_m` and at 0.6 m, cameras alternating between them.
    TwoRings,
}

/// Configuration of a synthetic rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigConfig {
    /// Number of cameras.
    pub cameras: usize,
    /// Arrangement.
    pub layout: RigLayout,
    /// Ring radius, metres.
    pub radius_m: f64,
    /// Camera height, metres.
    pub height_m: f64,
    /// The point every camera aims at, metres.
    pub aim_m: [f64; 3],
    /// Image width and height, pixels.
    pub image_size_px: [u32; 2],
    /// Nominal focal length, pixels (each camera within ±3 %).
    pub focal_px: f64,
    /// Largest |k1|; k2 is within half of it, tangential terms within 1e-4.
    pub max_k1: f64,
    /// Random jitter of each camera's position, metres.
    pub position_jitter_m: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            cameras: 12,
            layout: RigLayout::Ring,
            radius_m: 5.0,
            height_m: 2.5,
            aim_m: [0.0, 0.0, 1.0],
            image_size_px: [2048, 1088],
            focal_px: 1600.0,
            max_k1: 0.05,
            position_jitter_m: 0.1,
        }
    }
}

/// An OpenCV-frame camera pose at `center` looking at `target`, with the image's up
/// direction towards world +Z.
pub fn look_at(center: DVec3, target: DVec3) -> Option<RigidTransform> {
    let z = (target - center).try_normalize()?;
    let x = z.cross(DVec3::Z).try_normalize()?;
    let y = z.cross(x);
    Some(RigidTransform {
        rotation_xyzw: DQuat::from_mat3(&DMat3::from_cols(x, y, z)).normalize(),
        translation_m: center,
    })
}

/// Generates the rig; camera `i` is named `cam{i:02}`.
pub fn generate_rig(config: &RigConfig, rng: &mut ChaCha8Rng) -> CameraRig {
    let aim = DVec3::from_array(config.aim_m);
    let n = config.cameras.max(1);
    let mut cameras = Vec::with_capacity(n);
    for i in 0..n {
        let angle = std::f64::consts::TAU * i as f64 / n as f64 + 0.1;
        let height = match config.layout {
            RigLayout::Ring => config.height_m + if i % 2 == 0 { 0.3 } else { -0.3 },
            RigLayout::TwoRings => {
                if i % 2 == 0 {
                    config.height_m
                } else {
                    0.6
                }
            }
        };
        let jitter = DVec3::new(
            rng.gen_range(-1.0..=1.0),
            rng.gen_range(-1.0..=1.0),
            rng.gen_range(-1.0..=1.0),
        ) * config.position_jitter_m;
        let center = DVec3::new(
            config.radius_m * angle.cos(),
            config.radius_m * angle.sin(),
            height,
        ) + jitter;
        let target = aim
            + DVec3::new(
                rng.gen_range(-0.2..=0.2),
                rng.gen_range(-0.2..=0.2),
                rng.gen_range(-0.1..=0.1),
            );
        let world_from_camera = look_at(center, target).unwrap_or(RigidTransform::IDENTITY);
        let [w, h] = config.image_size_px;
        let f = config.focal_px * rng.gen_range(0.97..=1.03);
        let k1 = rng.gen_range(-1.0..=1.0) * config.max_k1;
        cameras.push(Camera {
            name: format!("cam{i:02}"),
            image_size_px: config.image_size_px,
            intrinsics: Intrinsics {
                fx: f,
                fy: f * rng.gen_range(0.999..=1.001),
                cx: (f64::from(w) - 1.0) / 2.0 + rng.gen_range(-8.0..=8.0),
                cy: (f64::from(h) - 1.0) / 2.0 + rng.gen_range(-8.0..=8.0),
            },
            distortion: Distortion {
                k1,
                k2: rng.gen_range(-0.5..=0.5) * config.max_k1,
                p1: rng.gen_range(-1e-4..=1e-4),
                p2: rng.gen_range(-1e-4..=1e-4),
                k3: 0.0,
            },
            world_from_camera,
        });
    }
    CameraRig::new(cameras)
}
