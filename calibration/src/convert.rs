//! The one place where glam (geometry) and nalgebra (linear algebra) types meet.

use glam::{DMat3, DVec2, DVec3};
use nalgebra::{Matrix3, Vector2, Vector3};

/// glam vector → nalgebra column vector.
pub fn vector3(v: DVec3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// nalgebra column vector → glam vector.
pub fn dvec3(v: &Vector3<f64>) -> DVec3 {
    DVec3::new(v.x, v.y, v.z)
}

/// glam 2-vector → nalgebra column vector.
pub fn vector2(v: DVec2) -> Vector2<f64> {
    Vector2::new(v.x, v.y)
}

/// glam matrix (column-major) → nalgebra matrix.
pub fn matrix3(m: DMat3) -> Matrix3<f64> {
    Matrix3::from_column_slice(&m.to_cols_array())
}

/// nalgebra matrix → glam matrix.
pub fn dmat3(m: &Matrix3<f64>) -> DMat3 {
    DMat3::from_cols_slice(m.as_slice())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_round_trip_keeps_element_positions() {
        let m = DMat3::from_cols(
            DVec3::new(1.0, 2.0, 3.0),
            DVec3::new(4.0, 5.0, 6.0),
            DVec3::new(7.0, 8.0, 9.0),
        );
        let n = matrix3(m);
        // Column 1, row 0 is 4 in both.
        assert_eq!(n[(0, 1)], 4.0);
        assert_eq!(dmat3(&n), m);
        let v = DVec3::new(1.0, -2.0, 0.5);
        assert_eq!(dvec3(&(n * vector3(v))), m * v);
    }
}
