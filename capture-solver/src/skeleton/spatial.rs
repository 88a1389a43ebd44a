//! Joints defined by a spatial transform: six transform axes (three rotations, then three
//! translations), each the value of a function of one of the joint's coordinates — OpenSim's
//! `CustomJoint` and, as special cases, its pin, slider, universal, ball, gimbal, planar,
//! free and weld joints.
//!
//! With `F` the joint frame on the parent and `M` the one on the child,
//!
//! ```text
//! F_from_M(q) = [ R1(a1, f1(q)) · R2(a2, f2(q)) · R3(a3, f3(q)) ,  Σ_{i=4..6} f_i(q) a_i ]
//! parent_from_child(q) = parent_from_F · F_from_M(q) · (child_from_M)⁻¹
//! ```
//!
//! The rotations are a body-fixed sequence (each axis is carried by the rotations before it,
//! as in Simbody's function-based mobilizer); the translation axes are fixed in `F`. A
//! coordinate may drive several axes (OpenSim's knee: the angle turns the shank and slides
//! it along two axes through splines), which is how coupled coordinates enter the model.

use glam::{DAffine3, DQuat, DVec3};
use serde::{Deserialize, Serialize};

use super::model::Twist;

/// A rigid transform stored as a rotation and a translation (`b_from_a`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Frame {
    /// Rotation part.
    pub rotation: DQuat,
    /// Translation part, metres.
    pub translation_m: DVec3,
}

impl Default for Frame {
    fn default() -> Self {
        Self {
            rotation: DQuat::IDENTITY,
            translation_m: DVec3::ZERO,
        }
    }
}

impl Frame {
    /// As an affine transform.
    pub fn affine(&self) -> DAffine3 {
        DAffine3::from_rotation_translation(self.rotation, self.translation_m)
    }
}

/// Which end conditions a cubic spline has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplineKind {
    /// OpenSim's `SimmSpline`: the end third derivatives match those of the cubic through the
    /// first (last) four points (Forsythe, Malcolm & Moler 1977, routine `spline`).
    Simm,
    /// Zero second derivative at both ends (OpenSim's `NaturalCubicSpline`).
    Natural,
}

/// A function of one coordinate, as OpenSim's `Function` classes define them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "function", rename_all = "snake_case")]
pub enum Function {
    /// `f(x) = value`.
    Constant {
        /// The value.
        value: f64,
    },
    /// `f(x) = slope · x + intercept`.
    Linear {
        /// Slope.
        slope: f64,
        /// Intercept.
        intercept: f64,
    },
    /// `f(x) = Σ c_i x^(n−i)`, coefficients from the highest power down (as OpenSim's
    /// `PolynomialFunction`).
    Polynomial {
        /// Coefficients, highest power first.
        coefficients: Vec<f64>,
    },
    /// A cubic spline through `(x, y)`; outside `[x₀, x_n]` it continues along the end
    /// slope (as OpenSim's splines do).
    Spline {
        /// End conditions.
        kind: SplineKind,
        /// Knots, increasing.
        x: Vec<f64>,
        /// Values at the knots.
        y: Vec<f64>,
        /// Per-knot coefficients: `f(x) = y_k + b_k t + c_k t² + d_k t³`, `t = x − x_k`.
        b: Vec<f64>,
        /// See `b`.
        c: Vec<f64>,
        /// See `b`.
        d: Vec<f64>,
    },
    /// `f(x) = scale · g(x)`.
    Multiplier {
        /// The inner function.
        inner: Box<Function>,
        /// The factor.
        scale: f64,
    },
}

/// Why a function cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct FunctionError(pub String);

impl Function {
    /// A cubic spline through the knots; at least two, strictly increasing, finite.
    pub fn spline(kind: SplineKind, x: Vec<f64>, y: Vec<f64>) -> Result<Self, FunctionError> {
        if x.len() != y.len() {
            return Err(FunctionError(format!(
                "{} x values but {} y values",
                x.len(),
                y.len()
            )));
        }
        if x.len() < 2 {
            return Err(FunctionError("a spline needs at least two points".into()));
        }
        if x.iter().chain(&y).any(|v| !v.is_finite()) {
            return Err(FunctionError("a spline value is not finite".into()));
        }
        if x.windows(2).any(|w| w[1] <= w[0]) {
            return Err(FunctionError(
                "spline x values must be strictly increasing".into(),
            ));
        }
        let (b, c, d) = match kind {
            SplineKind::Simm => fmm_coefficients(&x, &y),
            SplineKind::Natural => natural_coefficients(&x, &y),
        };
        Ok(Self::Spline {
            kind,
            x,
            y,
            b,
            c,
            d,
        })
    }

    /// `f(x)` and `f'(x)`.
    pub fn eval(&self, x: f64) -> (f64, f64) {
        match self {
            Self::Constant { value } => (*value, 0.0),
            Self::Linear { slope, intercept } => (slope * x + intercept, *slope),
            Self::Polynomial { coefficients } => {
                // Horner for the value and the derivative together.
                let (mut v, mut dv) = (0.0, 0.0);
                for c in coefficients {
                    dv = dv * x + v;
                    v = v * x + c;
                }
                (v, dv)
            }
            Self::Spline {
                x: xs, y, b, c, d, ..
            } => spline_eval(xs, y, b, c, d, x),
            Self::Multiplier { inner, scale } => {
                let (v, dv) = inner.eval(x);
                (scale * v, scale * dv)
            }
        }
    }
}

fn spline_eval(xs: &[f64], y: &[f64], b: &[f64], c: &[f64], d: &[f64], x: f64) -> (f64, f64) {
    let n = xs.len();
    let (Some(&x0), Some(&xn)) = (xs.first(), xs.last()) else {
        return (0.0, 0.0);
    };
    let at = |v: &[f64], k: usize| v.get(k).copied().unwrap_or(0.0);
    if x <= x0 {
        return (at(y, 0) + (x - x0) * at(b, 0), at(b, 0));
    }
    if x >= xn {
        return (at(y, n - 1) + (x - xn) * at(b, n - 1), at(b, n - 1));
    }
    // The interval [x_k, x_{k+1}] holding x.
    let k = xs.partition_point(|&v| v <= x).saturating_sub(1).min(n - 2);
    let t = x - at(xs, k);
    let (bk, ck, dk) = (at(b, k), at(c, k), at(d, k));
    (
        at(y, k) + t * (bk + t * (ck + t * dk)),
        bk + t * (2.0 * ck + 3.0 * t * dk),
    )
}

/// Forsythe–Malcolm–Moler cubic spline coefficients (the end third derivatives equal those of
/// the cubics through the four end points; a parabola through three points; a line through
/// two). `x` strictly increasing, `len ≥ 2`.
fn fmm_coefficients(x: &[f64], y: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = x.len();
    let mut b = vec![0.0; n];
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    if n == 2 {
        let s = (y[1] - y[0]) / (x[1] - x[0]);
        return (vec![s; 2], c, d);
    }
    let last = n - 1;
    // Tridiagonal system for σ_i = s''(x_i)/6: b diagonal, d off-diagonal, c right side.
    d[0] = x[1] - x[0];
    c[1] = (y[1] - y[0]) / d[0];
    for i in 1..last {
        d[i] = x[i + 1] - x[i];
        b[i] = 2.0 * (d[i - 1] + d[i]);
        c[i + 1] = (y[i + 1] - y[i]) / d[i];
        c[i] = c[i + 1] - c[i];
    }
    b[0] = -d[0];
    b[last] = -d[last - 1];
    c[0] = 0.0;
    c[last] = 0.0;
    if n > 3 {
        // Third divided differences at both ends.
        let c0 = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0]);
        let cn = c[last - 1] / (x[last] - x[n - 3]) - c[n - 3] / (x[last - 1] - x[n - 4]);
        c[0] = c0 * d[0] * d[0] / (x[3] - x[0]);
        c[last] = -cn * d[last - 1] * d[last - 1] / (x[last] - x[n - 4]);
    }
    for i in 1..n {
        let t = d[i - 1] / b[i - 1];
        b[i] -= t * d[i - 1];
        c[i] -= t * c[i - 1];
    }
    c[last] /= b[last];
    for i in (0..last).rev() {
        c[i] = (c[i] - d[i] * c[i + 1]) / b[i];
    }
    b[last] = (y[last] - y[last - 1]) / d[last - 1] + d[last - 1] * (c[last - 1] + 2.0 * c[last]);
    for i in 0..last {
        b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i]);
        d[i] = (c[i + 1] - c[i]) / d[i];
        c[i] *= 3.0;
    }
    c[last] *= 3.0;
    d[last] = d[last - 1];
    (b, c, d)
}

/// Natural cubic spline coefficients (zero second derivative at both ends).
fn natural_coefficients(x: &[f64], y: &[f64]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = x.len();
    let h: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
    // Second derivatives m_i with m_0 = m_{n−1} = 0 (Thomas algorithm).
    let mut m = vec![0.0; n];
    if n > 2 {
        let k = n - 2;
        let mut diag = vec![0.0; k];
        let mut rhs = vec![0.0; k];
        for i in 0..k {
            diag[i] = 2.0 * (h[i] + h[i + 1]);
            rhs[i] = 6.0 * ((y[i + 2] - y[i + 1]) / h[i + 1] - (y[i + 1] - y[i]) / h[i]);
        }
        for i in 1..k {
            let w = h[i] / diag[i - 1];
            diag[i] -= w * h[i];
            rhs[i] -= w * rhs[i - 1];
        }
        for i in (0..k).rev() {
            let next = if i + 1 < k { m[i + 2] } else { 0.0 };
            m[i + 1] = (rhs[i] - h[i + 1] * next) / diag[i];
        }
    }
    let mut b = vec![0.0; n];
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    for i in 0..n - 1 {
        b[i] = (y[i + 1] - y[i]) / h[i] - h[i] * (2.0 * m[i] + m[i + 1]) / 6.0;
        c[i] = m[i] / 2.0;
        d[i] = (m[i + 1] - m[i]) / (6.0 * h[i]);
    }
    let hl = h[n - 2];
    b[n - 1] = b[n - 2] + hl * (2.0 * c[n - 2] + 3.0 * hl * d[n - 2]);
    (b, c, d)
}

/// One transform axis: a unit axis and the function of one coordinate (or of none: a
/// constant) that gives the angle (rad) or the distance (m) along it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformAxis {
    /// Unit axis (rotations: carried by the rotations before it; translations: in `F`).
    pub axis: DVec3,
    /// Index of the driving coordinate within the joint, or `None` for a constant axis.
    pub coordinate: Option<usize>,
    /// The function of that coordinate.
    pub function: Function,
}

/// A joint's coordinate as the spatial transform sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpatialCoordinate {
    /// Name (OpenSim's coordinate name, e.g. `knee_angle_r`).
    pub name: String,
    /// Whether the coordinate is an angle (radians; degrees in `.mot`) rather than a length.
    pub rotational: bool,
}

/// A joint given by a spatial transform (see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpatialJoint {
    /// `parent_from_F`: the joint frame on the parent.
    pub parent_from_frame: Frame,
    /// `child_from_M`: the joint frame on the child.
    pub child_from_frame: Frame,
    /// Rotation axes, applied in order (at most three in OpenSim, any number here).
    pub rotations: Vec<TransformAxis>,
    /// Translation axes in `F`.
    pub translations: Vec<TransformAxis>,
    /// The joint's coordinates.
    pub coordinates: Vec<SpatialCoordinate>,
}

impl SpatialJoint {
    /// Number of coordinates.
    pub fn dof_count(&self) -> usize {
        self.coordinates.len()
    }

    fn axis_value(axis: &TransformAxis, q: &[f64]) -> (f64, f64) {
        let x = axis
            .coordinate
            .and_then(|k| q.get(k).copied())
            .unwrap_or(0.0);
        axis.function.eval(x)
    }

    /// Whether an axis never moves (a constant zero: most of a custom joint's axes).
    fn is_idle(axis: &TransformAxis) -> bool {
        axis.coordinate.is_none()
            && matches!(axis.function, Function::Constant { value } if value == 0.0)
    }

    /// `F_from_M` at `q` as a rotation and a translation.
    fn frame_rotation_translation(&self, q: &[f64]) -> (DQuat, DVec3) {
        let mut rotation = DQuat::IDENTITY;
        for a in &self.rotations {
            if Self::is_idle(a) {
                continue;
            }
            let (angle, _) = Self::axis_value(a, q);
            rotation *= DQuat::from_axis_angle(a.axis, angle);
        }
        let mut translation = DVec3::ZERO;
        for a in &self.translations {
            if !Self::is_idle(a) {
                translation += a.axis * Self::axis_value(a, q).0;
            }
        }
        (rotation, translation)
    }

    /// `F_from_M` at `q`.
    pub fn frame_transform(&self, q: &[f64]) -> DAffine3 {
        let (r, t) = self.frame_rotation_translation(q);
        DAffine3::from_rotation_translation(r, t)
    }

    /// `parent_from_child` at `q` as a rotation and a translation.
    fn rotation_translation(&self, q: &[f64]) -> (DQuat, DVec3) {
        let (r_fm, t_fm) = self.frame_rotation_translation(q);
        let p = &self.parent_from_frame;
        let c = &self.child_from_frame;
        // parent_from_F · F_from_M · M_from_child, with M_from_child = [Rcᵀ, −Rcᵀ tc].
        let r_pm = p.rotation * r_fm;
        let t_pm = p.rotation * t_fm + p.translation_m;
        let r_mc = c.rotation.conjugate();
        let t_mc = -(r_mc * c.translation_m);
        (r_pm * r_mc, r_pm * t_mc + t_pm)
    }

    /// `parent_from_child` at `q`.
    pub fn parent_from_child(&self, q: &[f64]) -> DAffine3 {
        let (r, t) = self.rotation_translation(q);
        DAffine3::from_rotation_translation(r, t)
    }

    /// Twists of each coordinate in the parent frame about the child origin (see
    /// [`super::JointModel::dof_twists`]).
    pub fn dof_twists(&self, q: &[f64], out: &mut [Twist]) {
        for t in out.iter_mut() {
            *t = Twist::default();
        }
        let rot_p = self.parent_from_frame.rotation;
        let (_, t_fm) = self.frame_rotation_translation(q);
        let (_, child_origin) = self.rotation_translation(q);
        let m_origin = rot_p * t_fm + self.parent_from_frame.translation_m;
        // ω_F of each coordinate: Σ f_i' · (R_1 … R_{i−1}) a_i.
        let mut carried = DQuat::IDENTITY;
        for a in &self.rotations {
            if Self::is_idle(a) {
                continue;
            }
            let (angle, slope) = Self::axis_value(a, q);
            if let Some(t) = a.coordinate.and_then(|k| out.get_mut(k)) {
                t.omega += rot_p * (carried * a.axis) * slope;
            }
            carried *= DQuat::from_axis_angle(a.axis, angle);
        }
        for a in &self.translations {
            let Some(t) = a.coordinate.and_then(|k| out.get_mut(k)) else {
                continue;
            };
            let (_, slope) = Self::axis_value(a, q);
            t.v += rot_p * a.axis * slope;
        }
        // The M origin moves with v; the child origin also turns about it.
        for t in out.iter_mut() {
            t.v += t.omega.cross(child_origin - m_origin);
        }
    }

    /// The coordinates whose `parent_from_child` is closest to `target` (its rotation, and
    /// its translation too when `use_translation`), by Gauss–Newton from `start`: the cold
    /// start's inverse of a joint, for any axes and functions.
    pub fn coordinates_fitting(
        &self,
        target: DAffine3,
        start: &[f64],
        use_translation: bool,
    ) -> Vec<f64> {
        let n = self.dof_count();
        let mut q: Vec<f64> = (0..n)
            .map(|k| start.get(k).copied().unwrap_or(0.0))
            .collect();
        if n == 0 {
            return q;
        }
        let target_rotation = DQuat::from_mat3(&target.matrix3).normalize();
        let mut twists = vec![Twist::default(); n];
        let rows = if use_translation { 6 } else { 3 };
        for _ in 0..30 {
            let x = self.parent_from_child(&q);
            let rotation = DQuat::from_mat3(&x.matrix3).normalize();
            let e_r = rotvec_from_quat(target_rotation * rotation.inverse());
            let e_t = target.translation - x.translation;
            self.dof_twists(&q, &mut twists);
            let mut jac = nalgebra::DMatrix::<f64>::zeros(rows, n);
            let mut e = nalgebra::DVector::<f64>::zeros(rows);
            for r in 0..3 {
                e[r] = e_r[r];
                if use_translation {
                    e[r + 3] = e_t[r];
                }
            }
            for (k, t) in twists.iter().enumerate() {
                for r in 0..3 {
                    jac[(r, k)] = t.omega[r];
                    if use_translation {
                        jac[(r + 3, k)] = t.v[r];
                    }
                }
            }
            let svd = jac.svd(true, true);
            let Ok(step) = svd.solve(&e, 1e-9) else {
                break;
            };
            let mut moved = 0.0_f64;
            for (qk, dk) in q.iter_mut().zip(step.iter()) {
                // A turn of more than a radian per step overshoots on a curved path.
                let dk = dk.clamp(-1.0, 1.0);
                *qk += dk;
                moved = moved.max(dk.abs());
            }
            if moved < 1e-12 {
                break;
            }
        }
        self.nearest_equivalent(&mut q, start);
        q
    }

    /// Replaces `q` by the coordinates of the same transform closest to `start`, among those
    /// the joint's form makes equivalent: a coordinate that only turns one rotation axis
    /// through a line of slope ±1 may move by 2π, and three such coordinates on mutually
    /// orthogonal axes have a second branch, `(θ₁ + π, π − θ₂, θ₃ + π)` (a ball or gimbal
    /// joint's Euler angles). The Gauss–Newton fit may land on any of them; the IK then stays
    /// on the branch it starts from.
    pub fn nearest_equivalent(&self, q: &mut [f64], start: &[f64]) {
        use std::f64::consts::{PI, TAU};
        let n = self.dof_count();
        let mut uses = vec![0usize; n];
        for a in self.rotations.iter().chain(&self.translations) {
            if let Some(u) = a.coordinate.and_then(|k| uses.get_mut(k)) {
                *u += 1;
            }
        }
        let line = |a: &TransformAxis| match (a.coordinate, &a.function) {
            (Some(k), Function::Linear { slope, intercept })
                if uses.get(k) == Some(&1) && (slope.abs() - 1.0).abs() < 1e-12 =>
            {
                Some((k, *slope, *intercept))
            }
            _ => None,
        };
        let at = |v: &[f64], k: usize| v.get(k).copied().unwrap_or(0.0);
        let toward = |x: f64, s: f64| s + (x - s + PI).rem_euclid(TAU) - PI;
        for a in &self.rotations {
            if let Some((k, _, _)) = line(a) {
                if let Some(v) = q.get_mut(k) {
                    *v = toward(*v, at(start, k));
                }
            }
        }
        let lines: Vec<_> = self.rotations.iter().filter_map(line).collect();
        let orthogonal = self.rotations.len() == 3
            && lines.len() == 3
            && self.rotations[0].axis.dot(self.rotations[1].axis).abs() < 1e-9
            && self.rotations[1].axis.dot(self.rotations[2].axis).abs() < 1e-9
            && self.rotations[0].axis.dot(self.rotations[2].axis).abs() < 1e-9;
        if !orthogonal {
            return;
        }
        let mut alt = q.to_vec();
        for (i, &(k, slope, intercept)) in lines.iter().enumerate() {
            let theta = slope * at(q, k) + intercept;
            let other = if i == 1 { PI - theta } else { theta + PI };
            if let Some(v) = alt.get_mut(k) {
                *v = toward((other - intercept) / slope, at(start, k));
            }
        }
        let dist = |v: &[f64]| {
            lines
                .iter()
                .map(|&(k, _, _)| (at(v, k) - at(start, k)).powi(2))
                .sum::<f64>()
        };
        if dist(&alt) < dist(q) {
            q.copy_from_slice(&alt);
        }
    }
}

fn rotvec_from_quat(q: DQuat) -> DVec3 {
    super::model::rotvec_from_quat(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The knots of gait2354's knee translation (radians printed to six digits, not π/6).
    #[allow(clippy::approx_constant)]
    #[test]
    fn simm_spline_interpolates_and_extrapolates_linearly() {
        let x = vec![
            -2.0944, -1.22173, -0.523599, -0.349066, -0.174533, 0.159149, 2.0944,
        ];
        let y = vec![
            -0.4226, -0.4082, -0.399, -0.3976, -0.3966, -0.395264, -0.396,
        ];
        for kind in [SplineKind::Simm, SplineKind::Natural] {
            let f = Function::spline(kind, x.clone(), y.clone()).expect("valid");
            for (xi, yi) in x.iter().zip(&y) {
                assert!((f.eval(*xi).0 - yi).abs() < 1e-12, "{kind:?} at {xi}");
            }
            // Derivative = finite difference, inside and outside the knots.
            for probe in [-3.0, -1.9, -0.4, 0.0, 1.0, 2.5] {
                let h = 1e-6;
                let fd = (f.eval(probe + h).0 - f.eval(probe - h).0) / (2.0 * h);
                assert!((fd - f.eval(probe).1).abs() < 1e-6, "{kind:?} at {probe}");
            }
            let (v0, s0) = f.eval(x[0]);
            assert!((f.eval(x[0] - 1.0).0 - (v0 - s0)).abs() < 1e-12);
        }
        // Two points: a line; a cubic is reproduced exactly by the FMM end conditions.
        let line = Function::spline(SplineKind::Simm, vec![0.0, 2.0], vec![1.0, 5.0]).expect("ok");
        assert!((line.eval(1.0).0 - 3.0).abs() < 1e-15);
        let xs: Vec<f64> = (0..6).map(|i| f64::from(i) * 0.7 - 1.0).collect();
        let cubic = |x: f64| 0.3 * x * x * x - x * x + 0.5;
        let f = Function::spline(
            SplineKind::Simm,
            xs.clone(),
            xs.iter().map(|&v| cubic(v)).collect(),
        )
        .expect("ok");
        for probe in [-0.9, 0.1, 1.3, 2.4] {
            assert!((f.eval(probe).0 - cubic(probe)).abs() < 1e-12, "{probe}");
        }
    }

    #[test]
    fn polynomial_and_multiplier_evaluate_with_derivatives() {
        let p = Function::Polynomial {
            coefficients: vec![2.0, -1.0, 3.0],
        };
        assert_eq!(p.eval(2.0), (9.0, 7.0));
        let m = Function::Multiplier {
            inner: Box::new(p),
            scale: 0.5,
        };
        assert_eq!(m.eval(2.0), (4.5, 3.5));
        assert!(Function::spline(SplineKind::Simm, vec![0.0, 0.0], vec![1.0, 2.0]).is_err());
    }
}
