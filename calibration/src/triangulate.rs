//! Multi-view triangulation of one point from calibrated views, used by the bundle
//! adjustment's initial wand poses and by the wand code (L-frame, floor, scale checks).

use glam::{DVec2, DVec3};
use nalgebra::Matrix3;

use crate::camera::Projector;
use crate::convert;

/// Triangulates a point from views (camera, pixel): linear least squares in normalized
/// coordinates, then 5 Gauss–Newton steps on the pixel error. `None` with fewer than 2
/// usable views, a singular system or a point behind a camera.
pub fn triangulate(views: &[(Projector, DVec2)]) -> Option<DVec3> {
    let mut a = Matrix3::<f64>::zeros();
    let mut b = nalgebra::Vector3::<f64>::zeros();
    let mut used = 0;
    for (cam, px) in views {
        let Some(xy) = cam.undistort(*px) else {
            continue;
        };
        let r = cam.rotation;
        let t = cam.translation;
        for (row, coord, tr) in [(r.row(0), xy.x, t.x), (r.row(1), xy.y, t.y)] {
            // coord (r3·X + t3) − (ri·X + ti) = 0
            let n = r.row(2) * coord - row;
            let rhs = tr - coord * t.z;
            let nv = convert::vector3(n);
            a += nv * nv.transpose();
            b += nv * rhs;
        }
        used += 1;
    }
    if used < 2 {
        return None;
    }
    let mut x = convert::dvec3(&a.cholesky()?.solve(&b));
    for _ in 0..5 {
        let mut h = Matrix3::<f64>::zeros();
        let mut g = nalgebra::Vector3::<f64>::zeros();
        for (cam, px) in views {
            let (p, j) = cam.project_with_point_jacobian(x)?;
            let r = p - *px;
            h += j.transpose() * j;
            g += j.transpose() * nalgebra::Vector2::new(r.x, r.y);
        }
        let step = convert::dvec3(&h.cholesky()?.solve(&(-g)));
        x += step;
        if step.length() < 1e-12 {
            break;
        }
    }
    views
        .iter()
        .all(|(cam, _)| cam.to_camera(x).z > 0.0)
        .then_some(x)
}
