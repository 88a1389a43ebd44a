//! Conversions between our world frame (Z up) and Y-up file conventions (BVH as CMU and
//! most animation tools write it, glTF, OpenSim TRC). Every Y-up import or export goes
//! through exactly these functions.
//!
//! The mapping is the cyclic permutation `(x, y, z)_yup → (z, x, y)_zup`: Y-up's forward
//! (+Z) becomes our +X, its +X becomes our +Y, its up (+Y) our +Z. A cyclic permutation is a
//! proper rotation, so handedness is kept.

use glam::{DMat3, DQuat, DVec3};

/// The rotation taking Y-up coordinates to our Z-up world.
pub fn zup_from_yup() -> DMat3 {
    DMat3::from_cols(DVec3::Y, DVec3::Z, DVec3::X)
}

/// A Y-up vector or point in Z-up coordinates.
pub fn vec_zup_from_yup(v: DVec3) -> DVec3 {
    DVec3::new(v.z, v.x, v.y)
}

/// A Z-up vector or point in Y-up coordinates.
pub fn vec_yup_from_zup(v: DVec3) -> DVec3 {
    DVec3::new(v.y, v.z, v.x)
}

/// A rotation expressed in Y-up coordinates, expressed in Z-up coordinates (`C R Cᵀ`).
pub fn rot_zup_from_yup(q: DQuat) -> DQuat {
    // Quaternion imaginary parts transform as vectors under a proper rotation.
    DQuat::from_xyzw(q.z, q.x, q.y, q.w)
}

/// A rotation expressed in Z-up coordinates, expressed in Y-up coordinates.
pub fn rot_yup_from_zup(q: DQuat) -> DQuat {
    DQuat::from_xyzw(q.y, q.z, q.x, q.w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_agree_with_the_matrix_and_invert() {
        let c = zup_from_yup();
        assert!((c.determinant() - 1.0).abs() < 1e-15);
        let v = DVec3::new(0.3, -1.2, 2.5);
        assert_eq!(c * v, vec_zup_from_yup(v));
        assert_eq!(vec_yup_from_zup(vec_zup_from_yup(v)), v);
        let q = DQuat::from_euler(glam::EulerRot::ZYX, 0.3, -0.7, 1.1);
        let qz = rot_zup_from_yup(q);
        assert!((qz * vec_zup_from_yup(v) - vec_zup_from_yup(q * v)).length() < 1e-12);
        let back = rot_yup_from_zup(qz);
        assert!((back.x - q.x).abs() + (back.w - q.w).abs() < 1e-15);
        // Y-up's up is our up; Y-up's forward (+Z) is our +X.
        assert_eq!(vec_zup_from_yup(DVec3::Y), DVec3::Z);
        assert_eq!(vec_zup_from_yup(DVec3::Z), DVec3::X);
    }
}
