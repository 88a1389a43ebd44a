//! Triangulation of one point from two or more calibrated views.

use calibration::Projector;
use glam::{DVec2, DVec3};
use nalgebra::{Matrix3, Vector3};

/// One observation: a camera and the pixel it saw the point at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Camera index in the rig.
    pub camera: usize,
    /// Centroid, pixels.
    pub px: DVec2,
}

/// Why a point could not be triangulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    /// Fewer views than the configured minimum.
    TooFewViews,
    /// A centroid could not be undistorted (outside the lens model's domain).
    Undistortable,
    /// The rays are (nearly) parallel: the linear system is singular.
    Degenerate,
    /// The solution lies behind one of the cameras that saw it.
    BehindCamera,
}

/// Linear triangulation (DLT) in undistorted normalized coordinates.
///
/// Each view gives two equations `x (r₃·X + t₃) − (r₁·X + t₁) = 0` and
/// `y (r₃·X + t₃) − (r₂·X + t₂) = 0` with `(x, y)` the undistorted normalized centroid and
/// `[R | t]` the camera's `camera_from_world`. Each equation pair is divided by the point's
/// depth estimate-free norm `‖(x, y, 1)‖` so that views are weighted alike; the 3×3 normal
/// equations are solved by Cholesky. Returns the point, or why it failed.
pub fn triangulate_dlt(projectors: &[Projector], obs: &[Observation]) -> Result<DVec3, Rejection> {
    if obs.len() < 2 {
        return Err(Rejection::TooFewViews);
    }
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for o in obs {
        let Some(p) = projectors.get(o.camera) else {
            return Err(Rejection::TooFewViews);
        };
        let Some(xy) = p.undistort(o.px) else {
            return Err(Rejection::Undistortable);
        };
        let r = p.rotation.transpose(); // rows of R are columns of Rᵀ
        let (r1, r2, r3) = (r.x_axis, r.y_axis, r.z_axis);
        let t = p.translation;
        let w = 1.0 / (1.0 + xy.x * xy.x + xy.y * xy.y);
        for (a, b) in [
            (xy.x * r3 - r1, t.x - xy.x * t.z),
            (xy.y * r3 - r2, t.y - xy.y * t.z),
        ] {
            let a = Vector3::new(a.x, a.y, a.z);
            ata += a * a.transpose() * w;
            atb += a * b * w;
        }
    }
    let Some(chol) = ata.cholesky() else {
        return Err(Rejection::Degenerate);
    };
    // Condition check: a near-singular system gives a point far along the rays.
    let eig = ata.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if lo.is_nan() || lo <= hi * 1e-12 {
        return Err(Rejection::Degenerate);
    }
    let x = chol.solve(&atb);
    let point = DVec3::new(x.x, x.y, x.z);
    if !point.is_finite() {
        return Err(Rejection::Degenerate);
    }
    for o in obs {
        if let Some(p) = projectors.get(o.camera) {
            if p.to_camera(point).z <= 0.0 {
                return Err(Rejection::BehindCamera);
            }
        }
    }
    Ok(point)
}

/// Reprojection residual of a point in each observing camera, pixels (`None` when the point
/// is behind that camera).
pub fn residuals_px(
    projectors: &[Projector],
    obs: &[Observation],
    point: DVec3,
) -> Vec<Option<f64>> {
    obs.iter()
        .map(|o| {
            projectors
                .get(o.camera)
                .and_then(|p| p.project(point))
                .map(|px| (px - o.px).length())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::rig::{generate_rig, RigConfig};
    use rand::SeedableRng;

    fn rig() -> Vec<Projector> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        generate_rig(&RigConfig::default(), &mut rng)
            .cameras
            .iter()
            .map(calibration::Camera::projector)
            .collect()
    }

    #[test]
    fn triangulate_of_projections_is_the_point() {
        let cams = rig();
        for p in [
            DVec3::new(0.1, -0.3, 1.2),
            DVec3::new(1.0, 1.0, 0.2),
            DVec3::new(-1.2, 0.4, 1.9),
        ] {
            let obs: Vec<_> = cams
                .iter()
                .enumerate()
                .filter_map(|(c, cam)| {
                    cam.project_visible(p)
                        .ok()
                        .map(|px| Observation { camera: c, px })
                })
                .collect();
            assert!(obs.len() >= 2);
            let x = triangulate_dlt(&cams, &obs).expect("triangulates");
            assert!((x - p).length() < 1e-9, "{x} vs {p}");
        }
    }

    #[test]
    fn rejects_single_view_and_parallel_rays() {
        let cams = rig();
        let p = DVec3::new(0.0, 0.0, 1.0);
        let px = cams[0].project(p).expect("front");
        let one = [Observation { camera: 0, px }];
        assert_eq!(triangulate_dlt(&cams, &one), Err(Rejection::TooFewViews));
        let same = [Observation { camera: 0, px }, Observation { camera: 0, px }];
        assert_eq!(triangulate_dlt(&cams, &same), Err(Rejection::Degenerate));
    }
}
