//! Triangulation of one point from two or more calibrated views.

use calibration::Projector;
use glam::{DVec2, DVec3};
use nalgebra::Matrix3;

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
    /// The rays meet at too small an angle for a stable depth.
    SmallRayAngle,
    /// No subset of at least `min_cameras` views agrees within the residual gate.
    NoConsensus,
}

/// Linear triangulation (DLT) in undistorted normalized coordinates.
///
/// Each view gives two equations `x (r₃·X + t₃) − (r₁·X + t₁) = 0` and
/// `y (r₃·X + t₃) − (r₂·X + t₂) = 0` with `(x, y)` the undistorted normalized centroid and
/// `[R | t]` the camera's `camera_from_world`. Each equation pair is weighted by
/// `1 / ‖(x, y, 1)‖²` so that views count alike whatever the field angle; the 3×3 normal
/// equations are solved by Cholesky. Centroids are undistorted exactly (Newton). Returns the
/// point, or why it failed.
pub fn triangulate_dlt(projectors: &[Projector], obs: &[Observation]) -> Result<DVec3, Rejection> {
    dlt(projectors, obs, true)
}

/// DLT with centroids undistorted exactly, or (`exact = false`) by one fixed-point step,
/// which is enough for a start that Gauss–Newton refines; `check_front` rejects a point
/// behind a camera.
fn dlt(projectors: &[Projector], obs: &[Observation], exact: bool) -> Result<DVec3, Rejection> {
    dlt_of(projectors, obs.iter(), exact, true)
}

fn dlt_of<'a>(
    projectors: &[Projector],
    obs: impl Iterator<Item = &'a Observation> + Clone,
    exact: bool,
    check_front: bool,
) -> Result<DVec3, Rejection> {
    if obs.clone().take(2).count() < 2 {
        return Err(Rejection::TooFewViews);
    }
    // The two equations of a view run side by side in the two lanes of each `DVec2`.
    let mut ata = Sym3Lanes::default();
    let mut atb = [DVec2::ZERO; 3];
    for o in obs.clone() {
        let Some(p) = projectors.get(o.camera) else {
            return Err(Rejection::TooFewViews);
        };
        // Each view's equations as `s·(x r₃ − r₁)` etc. with `(x, y) = n / s`: exact
        // undistortion gives `n = (x, y)` and `s = 1`; the start's one fixed-point step
        // `(x, y) = (x_d − tangential) / radial` gives `n = x_d − tangential` and
        // `s = radial`, with the scale folded into the weight (one division per view). The
        // weight only evens out the views, so the start takes it from the distorted
        // coordinates, off the chain of the undistortion.
        let (n, s, w) = if exact {
            let Some(xy) = p.undistort(o.px) else {
                return Err(Rejection::Undistortable);
            };
            (xy, 1.0, 1.0 / (1.0 + xy.length_squared()))
        } else {
            let i = p.intrinsics;
            let d = DVec2::new((o.px.x - i.cx) / i.fx, (o.px.y - i.cy) / i.fy);
            let (n, s) = p.distortion.undistort_step(d);
            (n, s, 1.0 / ((1.0 + d.length_squared()) * s * s))
        };
        if !(w.is_finite() && n.is_finite()) {
            return Err(Rejection::Undistortable);
        }
        // Row k of the equations is `n_k r₃ − s r_k` with `r_k` the rows of R: its
        // x components over the two equations are `n R₂₀ − s (R₀₀, R₁₀)`, and so on.
        let r = p.rotation;
        let t = p.translation;
        let a = [
            n * r.x_axis.z - s * DVec2::new(r.x_axis.x, r.x_axis.y),
            n * r.y_axis.z - s * DVec2::new(r.y_axis.x, r.y_axis.y),
            n * r.z_axis.z - s * DVec2::new(r.z_axis.x, r.z_axis.y),
        ];
        let wb = (s * DVec2::new(t.x, t.y) - n * t.z) * w;
        ata.add(a, w);
        for (acc, ak) in atb.iter_mut().zip(a) {
            *acc += ak * wb;
        }
    }
    let ata = ata.reduce();
    let atb = DVec3::new(
        atb[0].element_sum(),
        atb[1].element_sum(),
        atb[2].element_sum(),
    );
    // A near-singular system (parallel rays) gives a point far along the rays: the pivots of
    // the Cholesky factor bracket the eigenvalues well enough for a 3×3 conditioning gate.
    let Some(point) = ata.solve(atb, 1e-12) else {
        return Err(Rejection::Degenerate);
    };
    if check_front {
        for o in obs {
            if let Some(p) = projectors.get(o.camera) {
                if p.to_camera(point).z <= 0.0 {
                    return Err(Rejection::BehindCamera);
                }
            }
        }
    }
    Ok(point)
}

/// A symmetric 3×3 matrix, upper triangle `xx, xy, xz, yy, yz, zz`, for the normal
/// equations of one point (kept as six scalars: the hot loop of triangulation).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Sym3([f64; 6]);

impl Sym3 {
    /// `self += w · a aᵀ`.
    #[cfg(test)]
    fn add_outer(&mut self, a: DVec3, w: f64) {
        let m = &mut self.0;
        let (wx, wy, wz) = (a.x * w, a.y * w, a.z * w);
        m[0] += wx * a.x;
        m[1] += wx * a.y;
        m[2] += wx * a.z;
        m[3] += wy * a.y;
        m[4] += wy * a.z;
        m[5] += wz * a.z;
    }

    /// Solves `self · x = b` by an `L D Lᵀ` factorization (no square roots); `None` when not
    /// positive definite or when the smallest pivot of `D` is below `rel_tol` times the
    /// largest.
    #[inline]
    fn solve(&self, b: DVec3, rel_tol: f64) -> Option<DVec3> {
        let [a00, a01, a02, a11, a12, a22] = self.0;
        if a00.is_nan() || a00 <= 0.0 {
            return None;
        }
        let inv0 = 1.0 / a00;
        let l10 = a01 * inv0;
        let l20 = a02 * inv0;
        let d1 = a11 - l10 * a01;
        if d1.is_nan() || d1 <= 0.0 {
            return None;
        }
        let inv1 = 1.0 / d1;
        let e = a12 - l20 * a01;
        let l21 = e * inv1;
        let d2 = a22 - l20 * a02 - l21 * e;
        if d2.is_nan() || d2 <= 0.0 {
            return None;
        }
        let (lo, hi) = (a00.min(d1).min(d2), a00.max(d1).max(d2));
        if lo <= hi * rel_tol {
            return None;
        }
        // L y = b, then D z = y, then Lᵀ x = z.
        let y1 = b.y - l10 * b.x;
        let y2 = b.z - l20 * b.x - l21 * y1;
        let x2 = y2 / d2;
        let x1 = y1 * inv1 - l21 * x2;
        let x0 = b.x * inv0 - l10 * x1 - l20 * x2;
        let x = DVec3::new(x0, x1, x2);
        x.is_finite().then_some(x)
    }

    fn to_matrix(self) -> Matrix3<f64> {
        let [a, b, c, d, e, f] = self.0;
        Matrix3::new(a, b, c, b, d, e, c, e, f)
    }
}

/// A sum of symmetric 3×3 outer products kept in two lanes (`xx, xy, xz, yy, yz, zz`, each
/// a `DVec2`), so that two rows of a Jacobian accumulate side by side; [`Sym3Lanes::reduce`]
/// adds the lanes.
#[derive(Debug, Clone, Copy, Default)]
struct Sym3Lanes([DVec2; 6]);

impl Sym3Lanes {
    /// Adds `w · a_l a_lᵀ` for the two lanes `l`, where `a = [x, y, z]` holds the lanes of
    /// each component.
    #[inline]
    fn add(&mut self, [x, y, z]: [DVec2; 3], w: f64) {
        let m = &mut self.0;
        let (wx, wy, wz) = (x * w, y * w, z * w);
        m[0] += wx * x;
        m[1] += wx * y;
        m[2] += wx * z;
        m[3] += wy * y;
        m[4] += wy * z;
        m[5] += wz * z;
    }

    /// The sum over the lanes.
    #[inline]
    fn reduce(self) -> Sym3 {
        Sym3(self.0.map(DVec2::element_sum))
    }
}

/// Options of robust triangulation.
///
/// The residual gate is a χ² test by default: a view is an outlier when its reprojection
/// residual `r` (2-vector, pixels), corrected for its leverage in the fit, exceeds the χ²
/// quantile of 2 degrees of freedom at `gate_false_rejection`:
/// `rᵀ (I − H_c)⁻¹ r / σ² > −2 ln p`, with `H_c = J_c (JᵀJ)⁻¹ J_cᵀ` the view's block of the
/// fit's hat matrix (`I + H_c` for a view not in the fit). The correction matters with few
/// views: a least-squares fit of `n` views leaves `Σ|r|² ≈ (2n − 3) σ²`, not `2n σ²`, and the
/// view that pins a direction alone keeps almost none of its noise. At the default
/// `p = 1e-4` the gate is `18.4 σ²`, a radius of 4.3 σ for a view of many. `gate_px`, when
/// given, replaces the test by a fixed pixel radius on the raw residual (the behaviour before
/// the χ² gate).
///
/// Why `1e-4` and not `1e-3`: a good view that fails the test is, more often than not, the
/// one that corrects an error the other views made (that is why its residual is large), so
/// dropping it costs far more than its share of the information. Measured on the default
/// labelled scene: at `1e-3`, 0.11 % of views are dropped and the points that lost one have
/// 2.4× their mean squared error with all views, +0.6 % on the take's RMS; at `1e-4` the
/// RMS is 1.004× the Cramér–Rao bound, at `1e-5` 1.003×. Unlabelled reconstruction at
/// σ = 1 px prefers `1e-3` slightly (a wider gate also admits a neighbouring marker's
/// centroid): 1.021× against 1.023×.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriangulationConfig {
    /// Fewest cameras a point needs.
    pub min_cameras: usize,
    /// Centroid noise per axis, pixels: scales the covariance and the χ² residual gate.
    pub centroid_sigma_px: f64,
    /// An explicit residual gate, pixels: a view whose raw reprojection residual exceeds it is
    /// an outlier, whatever σ and the number of views. `None` (the default): the χ² gate.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gate_px: Option<f64>,
    /// Probability that the χ² gate rejects a good view (unused with `gate_px`).
    pub gate_false_rejection: f64,
    /// Smallest angle between the most divergent pair of rays, degrees.
    pub min_ray_angle_deg: f64,
    /// Gauss–Newton iterations at most.
    pub max_iterations: usize,
}

impl Default for TriangulationConfig {
    fn default() -> Self {
        Self {
            min_cameras: 2,
            centroid_sigma_px: 0.2,
            gate_px: None,
            gate_false_rejection: 1e-4,
            min_ray_angle_deg: 2.0,
            max_iterations: 10,
        }
    }
}

impl TriangulationConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), super::ReconstructError> {
        let bad = |field, what: String| Err(super::ReconstructError::Config { field, what });
        if self.min_cameras < 2 {
            return bad(
                "min_cameras",
                format!("must be at least 2, got {}", self.min_cameras),
            );
        }
        if !(self.centroid_sigma_px.is_finite() && self.centroid_sigma_px > 0.0) {
            return bad(
                "centroid_sigma_px",
                format!("must be positive, got {}", self.centroid_sigma_px),
            );
        }
        if let Some(g) = self.gate_px {
            if !(g.is_finite() && g > 0.0) {
                return bad("gate_px", format!("must be positive, got {g}"));
            }
        }
        let p = self.gate_false_rejection;
        if !(p > 0.0 && p < 1.0) {
            return bad(
                "gate_false_rejection",
                format!("must be in (0, 1), got {p}"),
            );
        }
        if !(self.min_ray_angle_deg.is_finite() && (0.0..90.0).contains(&self.min_ray_angle_deg)) {
            return bad(
                "min_ray_angle_deg",
                format!("must be in [0, 90), got {}", self.min_ray_angle_deg),
            );
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1".into());
        }
        Ok(())
    }

    /// The χ² quantile of 2 degrees of freedom at `gate_false_rejection`, `−2 ln p`
    /// (18.4 at 1e-4, 13.8 at 1e-3): the gate on a view's leverage-corrected squared residual
    /// over σ².
    pub fn chi2_gate(&self) -> f64 {
        -2.0 * self.gate_false_rejection.ln()
    }

    /// The gate as a radius on the raw residual of a view that keeps all its noise (no
    /// leverage: a view not in the fit of a well-determined point), pixels: `gate_px` when
    /// given, else `σ · sqrt(χ²)`.
    pub fn gate_radius_px(&self) -> f64 {
        self.gate_px
            .unwrap_or_else(|| self.centroid_sigma_px * self.chi2_gate().sqrt())
    }

    fn gate(&self) -> Gate {
        match self.gate_px {
            Some(g) => Gate {
                limit_px2: g * g,
                leverage: false,
            },
            None => Gate {
                limit_px2: self.chi2_gate() * self.centroid_sigma_px.powi(2),
                leverage: true,
            },
        }
    }
}

/// The residual gate of one configuration: the limit on a view's test statistic (its raw
/// squared residual, or with `leverage` its leverage-corrected one), px².
#[derive(Debug, Clone, Copy)]
struct Gate {
    limit_px2: f64,
    leverage: bool,
}

impl Gate {
    /// The test statistic of a view with residual `r` and Jacobian `j` (lanes, see
    /// [`linearize`]), given `m = (JᵀJ)⁻¹` of the fit and whether the view is in it; NaN and
    /// unknown leverage count as infinite or as no correction.
    fn statistic(&self, r: DVec2, j: &[DVec2; 3], m: Option<&Matrix3<f64>>, in_fit: bool) -> f64 {
        let raw = r.length_squared();
        if !raw.is_finite() {
            return f64::INFINITY;
        }
        let Some(m) = m.filter(|_| self.leverage) else {
            return raw;
        };
        let ju = DVec3::new(j[0].x, j[1].x, j[2].x);
        let jv = DVec3::new(j[0].y, j[1].y, j[2].y);
        let d2 = leverage_corrected_residual2(r, ju, jv, m, in_fit).0;
        if d2.is_nan() {
            f64::INFINITY
        } else {
            d2
        }
    }
}

/// Eigenvalues of `I − H_c` below this are raised to it (see
/// [`leverage_corrected_residual2`]).
const LEVERAGE_FLOOR: f64 = 0.05;

/// A view's squared reprojection residual corrected for its leverage, `rᵀ C⁻¹ r` with
/// `C = I − J_c M J_cᵀ` for a view in the fit (`I + J_c M J_cᵀ` for one outside it),
/// `M = (JᵀJ)⁻¹` of the fit and `ju`, `jv` the rows of the view's 2×3 Jacobian: to first order
/// the residual's covariance is `σ² C`, so the result is `σ² χ²(2)` for a good view.
///
/// With two views (or a view that alone constrains a direction) `C` is (nearly) singular: the
/// fit leaves no residual along that direction. Its eigenvalues are then raised to 0.05, so the
/// statistic is `σ² χ²(1)` there (a test at the 2-dof quantile stays conservative) and
/// rounding in the null direction cannot blow it up. Returns the statistic and whether `C`
/// was well conditioned (no eigenvalue raised).
pub(crate) fn leverage_corrected_residual2(
    r: DVec2,
    ju: DVec3,
    jv: DVec3,
    m: &Matrix3<f64>,
    in_fit: bool,
) -> (f64, bool) {
    let times = |v: DVec3| {
        let w = m * nalgebra::Vector3::new(v.x, v.y, v.z);
        DVec3::new(w.x, w.y, w.z)
    };
    let (mu, mv) = (times(ju), times(jv));
    let s = if in_fit { -1.0 } else { 1.0 };
    let (a, b, c) = (1.0 + s * ju.dot(mu), s * ju.dot(mv), 1.0 + s * jv.dot(mv));
    let mean = 0.5 * (a + c);
    let half = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let (hi, lo) = (mean + half, mean - half);
    if lo >= LEVERAGE_FLOOR {
        let det = a * c - b * b;
        return (
            (c * r.x * r.x - 2.0 * b * r.x * r.y + a * r.y * r.y) / det,
            true,
        );
    }
    // The eigenvector of the larger eigenvalue: (b, hi − a) or (hi − c, b), whichever is the
    // better conditioned.
    let (e1, e2) = (DVec2::new(b, hi - a), DVec2::new(hi - c, b));
    let e = if e1.length_squared() >= e2.length_squared() {
        e1
    } else {
        e2
    };
    let e = e.try_normalize().unwrap_or(DVec2::X);
    let along = e.dot(r);
    let across2 = (r.length_squared() - along * along).max(0.0);
    (
        along * along / hi.max(LEVERAGE_FLOOR) + across2 / LEVERAGE_FLOOR,
        false,
    )
}

/// A robustly triangulated point.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Triangulated {
    /// Position, metres, world.
    pub point: DVec3,
    /// Indices (into the observations given) of the views used.
    pub inliers: Vec<usize>,
    /// Reprojection residual of each inlier, pixels.
    pub residuals_px: Vec<f64>,
    /// `σ² (JᵀJ)⁻¹` at the solution, m².
    pub covariance_m2: Matrix3<f64>,
    /// RMS over the inliers of the distance between the point and each view's ray, metres,
    /// to first order: each reprojection residual scaled by the point's depth over the focal
    /// length (`r_px · z / f`).
    pub residual_3d_m: f64,
    /// Gauss–Newton iterations of the last refinement.
    pub iterations: usize,
}

/// Gauss–Newton refinement of `x0` on the reprojection error through the full camera model:
/// minimises `Σ_c ‖π_c(X) − u_c‖²` over the observations `obs[i]` for `i` in `use_obs`.
/// A step longer than 1 cm that raises the cost is halved (up to 8 times). Stops after a step
/// that leaves an error of about 1e-6 m or less (a step shorter than `sqrt(2 z · 1e-6 m)`
/// with `z` the smallest depth: 1.4 mm at 1 m; the estimate holds for well-spread views —
/// along the depth of a narrow-angle point the error grows roughly as 1/sin of the ray
/// angle). Returns the point, `JᵀJ` at the last
/// linearization and the iterations, or `None` when the normal matrix is singular or the
/// point falls behind a camera.
pub fn refine_gauss_newton(
    projectors: &[Projector],
    obs: &[Observation],
    use_obs: &[usize],
    x0: DVec3,
    max_iterations: usize,
) -> Option<(DVec3, Matrix3<f64>, usize)> {
    gauss_newton(
        projectors,
        obs,
        use_obs,
        x0,
        max_iterations,
        &mut Vec::new(),
    )
    .map(|g| (g.point, g.jtj.to_matrix(), g.iterations))
}

/// One view linearized at a Gauss–Newton iterate: residual `π(x) − u`, its gradients and
/// the point in the camera frame.
#[derive(Debug, Clone, Copy)]
struct Linearized {
    camera: usize,
    residual: DVec2,
    /// `[∂/∂X, ∂/∂Y, ∂/∂Z]` of `(u, v)`.
    jacobian: [DVec2; 3],
    point_in_camera: DVec3,
}

/// The projection of `x` by `p`, the gradients of its two pixel coordinates with respect
/// to the world point as lanes (`[∂/∂X, ∂/∂Y, ∂/∂Z]`, each `(∂u, ∂v)`), and the point in the
/// camera frame; `None` when the point is on or behind the image plane. With `(x, y)` the
/// normalized point, `z` its depth and `rᵢ` the rows of the rotation,
/// `∂(x, y)/∂X = ((r₀ − x r₂)/z, (r₁ − y r₂)/z)`; the pixel gradients follow by the chain
/// rule through the distortion and the focal lengths.
#[inline]
fn linearize(p: &Projector, x: DVec3) -> Option<(DVec2, [DVec2; 3], DVec3)> {
    let pc = p.to_camera(x);
    if pc.z <= 0.0 || !pc.z.is_finite() {
        return None;
    }
    let inv_z = 1.0 / pc.z;
    let xy = DVec2::new(pc.x, pc.y) * inv_z;
    let (d, dd) = p.distortion.apply(xy);
    let i = p.intrinsics;
    let px = DVec2::new(i.fx * d.x + i.cx, i.fy * d.y + i.cy);
    // Lanes (u, v) of ∂(u, v)/∂x and ∂(u, v)/∂y.
    let du_dx = DVec2::new(i.fx * dd[(0, 0)], i.fy * dd[(1, 0)]);
    let du_dy = DVec2::new(i.fx * dd[(0, 1)], i.fy * dd[(1, 1)]);
    let r = p.rotation;
    // Lanes (x, y) of the normalized point's gradient, one world axis at a time.
    let column = |c: DVec3| (DVec2::new(c.x, c.y) - xy * c.z) * inv_z;
    let j = [r.x_axis, r.y_axis, r.z_axis].map(|c| {
        let e = column(c);
        du_dx * e.x + du_dy * e.y
    });
    Some((px, j, pc))
}

/// The outcome of [`gauss_newton`].
struct GaussNewton {
    point: DVec3,
    jtj: Sym3,
    iterations: usize,
    /// The last step, when it was taken whole from the linearization kept in `lin` (so the
    /// residuals at `point` follow from it to second order in the step).
    last_step: Option<DVec3>,
    /// Whether it stopped by the convergence rule (not on a step that no halving made
    /// descend, nor after the last iteration).
    converged: bool,
}

fn gauss_newton(
    projectors: &[Projector],
    obs: &[Observation],
    use_obs: &[usize],
    x0: DVec3,
    max_iterations: usize,
    lin: &mut Vec<Linearized>,
) -> Option<GaussNewton> {
    let cost_at = |x: DVec3| -> Option<f64> {
        let mut c = 0.0;
        for &i in use_obs {
            let o = obs.get(i)?;
            let px = projectors.get(o.camera)?.project(x)?;
            c += (px - o.px).length_squared();
        }
        Some(c)
    };
    let mut x = x0;
    let mut jtj = Sym3::default();
    for iteration in 1..=max_iterations {
        let mut lanes = Sym3Lanes::default();
        let mut jtr = [DVec2::ZERO; 3];
        let mut cost = 0.0;
        let mut z_min = f64::INFINITY;
        lin.clear();
        for &i in use_obs {
            let o = obs.get(i)?;
            let p = projectors.get(o.camera)?;
            let (px, j, pc) = linearize(p, x)?;
            let r = px - o.px;
            cost += r.length_squared();
            z_min = z_min.min(pc.z);
            lanes.add(j, 1.0);
            for (acc, jk) in jtr.iter_mut().zip(j) {
                *acc += jk * r;
            }
            lin.push(Linearized {
                camera: o.camera,
                residual: r,
                jacobian: j,
                point_in_camera: pc,
            });
        }
        jtj = lanes.reduce();
        let jtr = DVec3::new(
            jtr[0].element_sum(),
            jtr[1].element_sum(),
            jtr[2].element_sum(),
        );
        let delta = jtj.solve(-jtr, 1e-15)?;
        let mut step = delta;
        let mut whole = true;
        // Near the solution the Gauss–Newton step is trusted as it is; a large step (a poor
        // start) is halved until the cost does not rise.
        if step.length() > STEP_CHECK_M {
            let mut accepted = false;
            for k in 0..8 {
                if cost_at(x + step).is_some_and(|c| c <= cost) {
                    accepted = true;
                    whole = k == 0;
                    break;
                }
                step *= 0.5;
            }
            if !accepted {
                return Some(GaussNewton {
                    point: x,
                    jtj,
                    iterations: iteration,
                    last_step: None,
                    converged: false,
                });
            }
        }
        x += step;
        // Gauss–Newton on a small-residual problem contracts the error by about
        // ‖r‖·‖∂²π‖/‖J‖² ≈ σ/f (≈1e-4) per step, plus a term of about |step|²/(2 z) from the
        // projection's curvature (z the smallest depth): a step with |step|² < 2 z ε leaves
        // an error of about ε = 1e-6 m, two orders below the centroid-noise error of a marker
        // (a step under 1.4 mm at 1 m, 2.4 mm at 3 m; more along the depth of a point whose
        // rays meet at a narrow angle).
        if step.length_squared() < 2.0 * z_min * CONVERGED_ERROR_M {
            return Some(GaussNewton {
                point: x,
                jtj,
                iterations: iteration,
                last_step: whole.then_some(step),
                converged: true,
            });
        }
    }
    Some(GaussNewton {
        point: x,
        jtj,
        iterations: max_iterations,
        last_step: None,
        converged: false,
    })
}

/// Gauss–Newton stops once the error its last step leaves is below this, metres (see the
/// comment at its use); marker errors are of order 1e-4 m.
const CONVERGED_ERROR_M: f64 = 1e-6;
/// A start (see [`triangulate_robust_with`]) farther than this from the minimum found from
/// it is discarded for the DLT's, metres. At 120 Hz, 2 cm off a constant-velocity prediction
/// is an acceleration of 288 m/s² (29 g); a start from the last point alone (no velocity yet)
/// holds for speeds up to 2.4 m/s, faster markers take the DLT.
const MAX_START_ERROR_M: f64 = 0.02;
/// Steps longer than this are checked against the cost before being taken.
const STEP_CHECK_M: f64 = 1e-2;

fn residual(projectors: &[Projector], o: &Observation, x: DVec3) -> f64 {
    projectors
        .get(o.camera)
        .and_then(|p| p.project(x))
        .map_or(f64::INFINITY, |px| (px - o.px).length())
}

/// One view evaluated at a point: its reprojection residual (length infinite when the point
/// is on or behind that camera) and Jacobian, the gate's statistic of it, the point's depth,
/// the camera's mean focal length, and the point in the camera frame at the last
/// linearization (the ray is formed from it only when needed; see [`rays_diverge`]).
#[derive(Debug, Clone, Copy, Default)]
struct ViewAt {
    residual_px: f64,
    residual: DVec2,
    jacobian: [DVec2; 3],
    /// [`Gate::statistic`] of the view, px² (see [`standardize`]).
    test_px2: f64,
    camera: usize,
    depth_m: f64,
    focal_px: f64,
    linearized_in_camera: DVec3,
}

/// Reusable buffers for [`triangulate_robust_with`]: a reconstruction loop keeps one per
/// thread so that triangulating a point allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    views: Vec<ViewAt>,
    lin: Vec<Linearized>,
    /// `(min_ray_angle_deg, its cosine)` of the last configuration seen.
    ray_cos: Option<(f64, f64)>,
}

/// Evaluates the views `use_obs` of `obs` at `x` into `views` (one linearization per view
/// gives the residual, its Jacobian and the depth).
fn evaluate_views(
    projectors: &[Projector],
    obs: &[Observation],
    use_obs: &[usize],
    x: DVec3,
    views: &mut Vec<ViewAt>,
) {
    views.clear();
    views.extend(
        use_obs
            .iter()
            .map(|&i| evaluate_view(projectors, obs.get(i), x)),
    );
}

/// One observation evaluated at `x` (see [`ViewAt`]).
fn evaluate_view(projectors: &[Projector], o: Option<&Observation>, x: DVec3) -> ViewAt {
    let Some((o, p)) = o.and_then(|o| projectors.get(o.camera).map(|p| (o, p))) else {
        return ViewAt {
            residual_px: f64::INFINITY,
            test_px2: f64::INFINITY,
            camera: usize::MAX,
            depth_m: f64::NAN,
            focal_px: f64::NAN,
            linearized_in_camera: DVec3::NAN,
            ..ViewAt::default()
        };
    };
    let focal_px = 0.5 * (p.intrinsics.fx + p.intrinsics.fy);
    if let Some((px, jacobian, pc)) = linearize(p, x) {
        let residual = px - o.px;
        ViewAt {
            residual_px: residual.length(),
            residual,
            jacobian,
            test_px2: f64::INFINITY,
            camera: o.camera,
            depth_m: pc.z,
            focal_px,
            linearized_in_camera: pc,
        }
    } else {
        let pc = p.to_camera(x);
        ViewAt {
            residual_px: f64::INFINITY,
            residual: DVec2::splat(f64::INFINITY),
            jacobian: [DVec2::ZERO; 3],
            test_px2: f64::INFINITY,
            camera: o.camera,
            depth_m: pc.z,
            focal_px,
            linearized_in_camera: pc,
        }
    }
}

/// Fills each view's [`ViewAt::test_px2`] for the fit whose normal matrix is `jtj`; `in_fit`
/// says whether the views took part in it.
///
/// Most views of a fit pass by one of two bounds on the leverage-corrected statistic `d²`
/// (the floor of [`leverage_corrected_residual2`] only lowers it), which then stores the raw
/// `|r_c|²` (within the limit, and below `d²`, so the worst view is still found exactly):
/// - all views at once when the point's whole squared residual `Σ|r|²` is within the limit:
///   a least-squares residual `r` lies in the range of `I − H`, and `d_c²` is the least `|z|²`
///   over the vectors `z` of that range whose block is `r_c`, so `r` itself bounds it;
/// - a view when `|r_c|² ≤ limit · (1 − h)`, with `h` a bound on the largest eigenvalue of its
///   leverage `H_c`: `λ_max(H_c) ≤ ‖J_c‖²_F λ_max((JᵀJ)⁻¹)` and
///   `λ_max((JᵀJ)⁻¹) ≤ tr(JᵀJ)² / (4 det JᵀJ)` (the two larger eigenvalues' product is at most
///   `(tr/2)²`), and `d_c² ≤ |r_c|² / (1 − λ_max(H_c))`.
///
/// The inverse and the exact statistic are computed only for the views left.
fn standardize(gate: Gate, jtj: &Matrix3<f64>, in_fit: bool, views: &mut [ViewAt]) {
    if gate.leverage && in_fit {
        let total: f64 = views.iter().map(|v| v.residual.length_squared()).sum();
        if total <= gate.limit_px2 {
            for v in views {
                v.test_px2 = v.residual.length_squared();
            }
            return;
        }
        let (tr, det) = (jtj.trace(), jtj.determinant());
        let m_max = if det > 0.0 {
            tr * tr / (4.0 * det)
        } else {
            f64::INFINITY
        };
        let mut open = 0;
        for v in views.iter_mut() {
            let [a, b, c] = v.jacobian;
            let h = (a.length_squared() + b.length_squared() + c.length_squared()) * m_max;
            let raw = v.residual.length_squared();
            if h < 1.0 && raw <= gate.limit_px2 * (1.0 - h) {
                v.test_px2 = raw;
            } else {
                v.test_px2 = f64::NAN;
                open += 1;
            }
        }
        if open == 0 {
            return;
        }
    }
    let m = if gate.leverage {
        jtj.try_inverse()
    } else {
        None
    };
    // Under the bounds, the views already decided hold a number; the others NaN.
    let bounded = gate.leverage && in_fit;
    for v in views {
        if bounded && !v.test_px2.is_nan() {
            continue;
        }
        v.test_px2 = gate.statistic(v.residual, &v.jacobian, m.as_ref(), in_fit);
    }
}

/// Whether some pair of the views' rays meets at an angle whose cosine is at most `max_cos`
/// (no trigonometry per pair). The views were evaluated at the linearization point `x0`
/// and the point is `x0 + shift`. Rays are formed as needed: in a rig that surrounds the
/// volume the first pair usually settles it.
fn rays_diverge(projectors: &[Projector], views: &[ViewAt], shift: DVec3, max_cos: f64) -> bool {
    let mut dirs = [None::<DVec3>; 64];
    // The ray from the camera centre to the point in world axes:
    // x − c = Rᵀ (R x0 + t) + (x − x0).
    let ray = |v: &ViewAt| -> Option<DVec3> {
        let r = projectors.get(v.camera)?.rotation;
        let pc = v.linearized_in_camera;
        (DVec3::new(r.x_axis.dot(pc), r.y_axis.dot(pc), r.z_axis.dot(pc)) + shift).try_normalize()
    };
    let n = views.len().min(dirs.len());
    for a in 0..n {
        let Some(da) = dirs[a].or_else(|| ray(&views[a])) else {
            continue;
        };
        dirs[a] = Some(da);
        for b in a + 1..n {
            let Some(db) = dirs[b].or_else(|| ray(&views[b])) else {
                continue;
            };
            dirs[b] = Some(db);
            if da.dot(db) <= max_cos {
                return true;
            }
        }
    }
    false
}

fn fit(
    projectors: &[Projector],
    obs: &[Observation],
    use_obs: &[usize],
    x0: Option<DVec3>,
    config: &TriangulationConfig,
) -> Result<(DVec3, Matrix3<f64>, usize), Rejection> {
    fit_with(projectors, obs, use_obs, x0, config, &mut Vec::new())
        .map(|g| (g.point, g.jtj.to_matrix(), g.iterations))
}

/// DLT (unless a start is given), then Gauss–Newton; the last linearization is left in `lin`.
fn fit_with(
    projectors: &[Projector],
    obs: &[Observation],
    use_obs: &[usize],
    x0: Option<DVec3>,
    config: &TriangulationConfig,
    lin: &mut Vec<Linearized>,
) -> Result<GaussNewton, Rejection> {
    let x0 = if let Some(x) = x0 {
        x
    } else {
        // The start is not checked against the cameras here: Gauss–Newton fails on a point
        // behind a camera, and the reason is then told apart below.
        dlt_of(
            projectors,
            use_obs.iter().filter_map(|&i| obs.get(i)),
            false,
            false,
        )?
    };
    gauss_newton(projectors, obs, use_obs, x0, config.max_iterations, lin).ok_or_else(|| {
        let behind = use_obs.iter().filter_map(|&i| obs.get(i)).any(|o| {
            projectors
                .get(o.camera)
                .is_some_and(|p| p.to_camera(x0).z <= 0.0)
        });
        if behind {
            Rejection::BehindCamera
        } else {
            Rejection::Degenerate
        }
    })
}

/// The views at `x0 + step` from their linearization at `x0`: the depth exactly (it is
/// affine in the point), the residual `r + J·step` to second order in the step. The only
/// steps taken here are those after which Gauss–Newton stops, `|step|² < 2 z · 1e-6 m` at
/// the smallest depth `z`; with a focal length `f` the second-order term is then below
/// `f·|step|²/z² < 2e-6 f / z` pixels — 2e-3 px for a 1000 px lens at 1 m, and typically
/// 1e-5 px (steps of 0.1–0.5 mm).
fn views_from_linearization(
    projectors: &[Projector],
    lin: &[Linearized],
    step: DVec3,
    views: &mut Vec<ViewAt>,
) {
    views.clear();
    views.extend(lin.iter().map(|l| {
        let (dz, focal_px) = projectors.get(l.camera).map_or((f64::NAN, f64::NAN), |p| {
            let r = p.rotation;
            (
                r.x_axis.z * step.x + r.y_axis.z * step.y + r.z_axis.z * step.z,
                0.5 * (p.intrinsics.fx + p.intrinsics.fy),
            )
        });
        let [jx, jy, jz] = l.jacobian;
        let r = l.residual + jx * step.x + jy * step.y + jz * step.z;
        ViewAt {
            residual_px: r.length(),
            residual: r,
            jacobian: l.jacobian,
            test_px2: f64::INFINITY,
            camera: l.camera,
            depth_m: l.point_in_camera.z + dz,
            focal_px,
            linearized_in_camera: l.point_in_camera,
        }
    }));
}

/// Robust triangulation: DLT, then Gauss–Newton on the reprojection error (the maximum
/// likelihood estimate under Gaussian centroid noise), with outlier views removed.
///
/// Outliers: while the worst view fails the residual gate (the χ² test of
/// [`TriangulationConfig`], or the explicit `gate_px`), it is dropped and the point refitted;
/// "worst" is by the gate's statistic, so a view with high leverage, whose residual the fit
/// shrinks, is judged by what is left of its noise. If no consistent set remains, a
/// RANSAC-style search over camera pairs — at most `4n` pairs for `n` views, so the work
/// grows linearly, not combinatorially — picks the pair whose two-view point has the most
/// views within twice the gate's radius. Dropped views that agree with the final point are
/// taken back. Returns the point with its inliers, residuals and covariance
/// `σ² (JᵀJ)⁻¹`, or the reason it was rejected.
pub fn triangulate_robust(
    projectors: &[Projector],
    obs: &[Observation],
    config: &TriangulationConfig,
) -> Result<Triangulated, Rejection> {
    let mut out = Triangulated::default();
    triangulate_robust_with(
        projectors,
        obs,
        None,
        config,
        &mut Workspace::default(),
        &mut out,
    )?;
    Ok(out)
}

/// [`triangulate_robust`] writing into `out` and reusing the buffers of `out` and
/// `workspace` (the hot loop of labelled reconstruction). On `Err`, `out` is unspecified.
///
/// `start`, when given, is a prediction of the point (from the previous frames of a
/// trajectory): Gauss–Newton starts from it instead of from the DLT, and falls back to the
/// DLT when it fails or does not converge from there, or ends more than 2 cm from it (then
/// the result is exactly that of no start). The solution is normally the same minimum of
/// the reprojection error either way, to within the convergence tolerance of
/// [`refine_gauss_newton`]; a view at the residual gate, or a point at the edge of being
/// rejected, may be decided differently.
pub fn triangulate_robust_with(
    projectors: &[Projector],
    obs: &[Observation],
    start: Option<DVec3>,
    config: &TriangulationConfig,
    workspace: &mut Workspace,
    out: &mut Triangulated,
) -> Result<(), Rejection> {
    if obs.len() < config.min_cameras.max(2) {
        return Err(Rejection::TooFewViews);
    }
    let Workspace {
        views,
        lin,
        ray_cos,
    } = workspace;
    let inliers = &mut out.inliers;
    inliers.clear();
    inliers.extend(0..obs.len());
    // A start from which Gauss–Newton did not converge, or that it had to move far, is a
    // poor prediction (a gap, a swapped label): its result is not trusted, and the DLT's is
    // found instead.
    let predicted = start.and_then(|x0| {
        fit_with(projectors, obs, inliers, Some(x0), config, lin)
            .ok()
            .filter(|g| {
                g.converged && g.point.distance_squared(x0) <= MAX_START_ERROR_M * MAX_START_ERROR_M
            })
    });
    let g = match predicted {
        Some(g) => g,
        None => fit_with(projectors, obs, inliers, None, config, lin)?,
    };
    let (mut x, mut jtj, mut iterations) = (g.point, g.jtj.to_matrix(), g.iterations);
    let mut last_step = g.last_step;
    let gate = config.gate();
    // Whether `views` holds the views of `inliers` at `x`.
    let mut views_fresh = false;
    // The step from where `views` were evaluated to `x`.
    let mut views_shift: DVec3;
    loop {
        if let Some(step) = last_step {
            views_from_linearization(projectors, lin, step, views);
            views_shift = step;
        } else {
            evaluate_views(projectors, obs, inliers, x, views);
            views_shift = DVec3::ZERO;
        }
        standardize(gate, &jtj, true, views);
        let (worst, worst_test) = views
            .iter()
            .map(|v| v.test_px2)
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        if worst_test <= gate.limit_px2 {
            views_fresh = true;
            break;
        }
        if inliers.len() <= config.min_cameras.max(2) {
            let (px, pj, pi, pin) = ransac_pairs(projectors, obs, config)?;
            x = px;
            jtj = pj;
            iterations = pi;
            *inliers = pin;
            break;
        }
        inliers.remove(worst);
        let g = fit_with(projectors, obs, inliers, Some(x), config, lin)
            .or_else(|_| fit_with(projectors, obs, inliers, None, config, lin))?;
        (x, jtj, iterations) = (g.point, g.jtj.to_matrix(), g.iterations);
        last_step = g.last_step;
    }
    // Take back views that agree with the final point: tested as views outside the fit, then
    // (once refitted with them) as views in it; a view that fails the second test is dropped
    // and the point refitted without it.
    if inliers.len() < obs.len() {
        let m = if gate.leverage {
            jtj.try_inverse()
        } else {
            None
        };
        let back: Vec<usize> = (0..obs.len())
            .filter(|i| {
                !inliers.contains(i) && {
                    let v = evaluate_view(projectors, obs.get(*i), x);
                    gate.statistic(v.residual, &v.jacobian, m.as_ref(), false) <= gate.limit_px2
                }
            })
            .collect();
        if !back.is_empty() {
            views_fresh = false;
            inliers.extend(back);
            inliers.sort_unstable();
            (x, jtj, iterations) = fit(projectors, obs, inliers, Some(x), config)?;
            evaluate_views(projectors, obs, inliers, x, views);
            standardize(gate, &jtj, true, views);
            let before = inliers.len();
            let mut k = 0;
            inliers.retain(|_| {
                let keep = views.get(k).is_some_and(|v| v.test_px2 <= gate.limit_px2);
                k += 1;
                keep
            });
            if inliers.len() < config.min_cameras.max(2) {
                return Err(Rejection::NoConsensus);
            }
            if inliers.len() < before {
                (x, jtj, iterations) = fit(projectors, obs, inliers, Some(x), config)?;
            }
        }
    }
    if !views_fresh {
        evaluate_views(projectors, obs, inliers, x, views);
        views_shift = DVec3::ZERO;
    }
    if views.iter().any(|v| v.depth_m.is_nan() || v.depth_m <= 0.0) {
        return Err(Rejection::BehindCamera);
    }
    // The cosine of the smallest ray angle, kept while the configuration does not change.
    let max_cos = match *ray_cos {
        Some((deg, cos)) if deg.to_bits() == config.min_ray_angle_deg.to_bits() => cos,
        _ => {
            let cos = config.min_ray_angle_deg.to_radians().cos();
            *ray_cos = Some((config.min_ray_angle_deg, cos));
            cos
        }
    };
    if !rays_diverge(projectors, views, views_shift, max_cos) {
        return Err(Rejection::SmallRayAngle);
    }
    out.covariance_m2 =
        jtj.try_inverse().ok_or(Rejection::Degenerate)? * config.centroid_sigma_px.powi(2);
    out.residuals_px.clear();
    out.residuals_px.extend(views.iter().map(|v| v.residual_px));
    let mut sum2 = 0.0;
    for v in views.iter() {
        sum2 += (v.residual_px * v.depth_m / v.focal_px).powi(2);
    }
    out.residual_3d_m = (sum2 / inliers.len().max(1) as f64).sqrt();
    out.point = x;
    out.iterations = iterations;
    Ok(())
}

type Fit = (DVec3, Matrix3<f64>, usize, Vec<usize>);

fn ransac_pairs(
    projectors: &[Projector],
    obs: &[Observation],
    config: &TriangulationConfig,
) -> Result<Fit, Rejection> {
    let n = obs.len();
    let gate = config.gate();
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    if n * (n - 1) / 2 <= 4 * n {
        for a in 0..n {
            for b in a + 1..n {
                pairs.push((a, b));
            }
        }
    } else {
        for k in 1..=4 {
            for a in 0..n {
                pairs.push((a, (a + k) % n));
            }
        }
    }
    // A two-view point projects into a third camera with more than that camera's noise: its
    // support is counted within twice the gate's radius, on the raw residual.
    let support_px2 = 4.0 * gate.limit_px2;
    let mut best: Option<(usize, f64, Vec<usize>)> = None;
    for (a, b) in pairs {
        let Ok(x) = triangulate_dlt(projectors, &[obs[a], obs[b]]) else {
            continue;
        };
        let mut set = Vec::new();
        let mut sum = 0.0;
        for (i, o) in obs.iter().enumerate() {
            let r = residual(projectors, o, x);
            if r * r <= support_px2 {
                set.push(i);
                sum += r;
            }
        }
        let better = match &best {
            None => true,
            Some((count, s, _)) => set.len() > *count || (set.len() == *count && sum < *s),
        };
        if better {
            best = Some((set.len(), sum, set));
        }
    }
    let Some((count, _, set)) = best else {
        return Err(Rejection::NoConsensus);
    };
    if count < config.min_cameras.max(2) {
        return Err(Rejection::NoConsensus);
    }
    let (x, jtj, it) = fit(projectors, obs, &set, None, config)?;
    let m = if gate.leverage {
        jtj.try_inverse()
    } else {
        None
    };
    let inliers: Vec<usize> = (0..n)
        .filter(|&i| {
            let v = evaluate_view(projectors, obs.get(i), x);
            let in_fit = set.binary_search(&i).is_ok();
            gate.statistic(v.residual, &v.jacobian, m.as_ref(), in_fit) <= gate.limit_px2
        })
        .collect();
    if inliers.len() < config.min_cameras.max(2) {
        return Err(Rejection::NoConsensus);
    }
    let (x, jtj2, it2) = fit(projectors, obs, &inliers, Some(x), config).unwrap_or((x, jtj, it));
    Ok((x, jtj2, it2, inliers))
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
    fn symmetric_solve_matches_a_general_solver_and_refuses_singular_systems() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let mut m = Sym3::default();
            for _ in 0..4 {
                let a = DVec3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                );
                m.add_outer(a, rng.gen_range(0.1..2.0));
            }
            let b = DVec3::new(rng.gen_range(-1.0..1.0), 0.5, -0.25);
            let want = m
                .to_matrix()
                .lu()
                .solve(&nalgebra::Vector3::new(b.x, b.y, b.z))
                .expect("regular");
            let got = m.solve(b, 1e-15).expect("positive definite");
            let scale = want.norm().max(1.0);
            assert!(
                (got.x - want.x).abs() + (got.y - want.y).abs() + (got.z - want.z).abs()
                    < 1e-9 * scale,
                "{got} vs {want}"
            );
        }
        // Rank 2 (two directions only) and indefinite matrices are refused.
        let mut flat = Sym3::default();
        flat.add_outer(DVec3::X, 1.0);
        flat.add_outer(DVec3::Y, 1.0);
        assert_eq!(flat.solve(DVec3::ONE, 1e-12), None);
        let indefinite = Sym3([1.0, 2.0, 0.0, 1.0, 0.0, 1.0]);
        assert_eq!(indefinite.solve(DVec3::ONE, 1e-12), None);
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
    fn gauss_newton_reaches_the_exact_point_and_rejects_outliers() {
        let cams = rig();
        let p = DVec3::new(0.2, 0.1, 1.1);
        let mut obs: Vec<_> = cams
            .iter()
            .enumerate()
            .filter_map(|(c, cam)| {
                cam.project_visible(p)
                    .ok()
                    .map(|px| Observation { camera: c, px })
            })
            .collect();
        let n = obs.len();
        let cfg = TriangulationConfig::default();
        let t = triangulate_robust(&cams, &obs, &cfg).expect("clean");
        assert!((t.point - p).length() < 1e-10);
        assert_eq!(t.inliers.len(), n);
        // Two gross outliers.
        obs[1].px.x += 30.0;
        obs[4].px.y -= 7.0;
        let t = triangulate_robust(&cams, &obs, &cfg).expect("robust");
        // The refit starts from the point the outliers pulled off, so it ends within the
        // convergence tolerance (1e-6 m), not at rounding level.
        assert!((t.point - p).length() < 1e-6, "{}", t.point - p);
        assert_eq!(t.inliers.len(), n - 2);
        assert!(!t.inliers.contains(&1) && !t.inliers.contains(&4));
        // Half the views wrong in the same way: pairs RANSAC still finds the majority.
        let mut bad = obs.clone();
        for o in bad.iter_mut().take(n / 2 - 1) {
            o.px.x += 12.0;
        }
        let t = triangulate_robust(&cams, &bad, &cfg).expect("ransac");
        assert!((t.point - p).length() < 1e-6, "{}", t.point - p);
    }

    #[test]
    fn a_predicted_start_finds_the_same_minimum_and_a_poor_one_is_discarded() {
        use rand::Rng;
        let cams = rig();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let cfg = TriangulationConfig::default();
        let (mut ws, mut out) = (Workspace::default(), Triangulated::default());
        for k in 0..50 {
            let p = DVec3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(0.2..1.8),
            );
            let obs: Vec<_> = cams
                .iter()
                .enumerate()
                .filter_map(|(c, cam)| {
                    let px = cam.project_visible(p).ok()?;
                    let noise = DVec2::new(rng.gen_range(-0.3..0.3), rng.gen_range(-0.3..0.3));
                    Some(Observation {
                        camera: c,
                        px: px + noise,
                    })
                })
                .collect();
            if obs.len() < 3 {
                continue;
            }
            let cold = triangulate_robust(&cams, &obs, &cfg).expect("cold");
            // A prediction a few millimetres off, as constant velocity leaves it.
            let near = p + DVec3::new(0.003, -0.002, 0.001) * f64::from(k % 3);
            triangulate_robust_with(&cams, &obs, Some(near), &cfg, &mut ws, &mut out)
                .expect("predicted");
            assert!(
                (out.point - cold.point).length() < 2e-6,
                "{k}: {}",
                out.point - cold.point
            );
            assert_eq!(out.inliers, cold.inliers);
            for (a, b) in out.residuals_px.iter().zip(&cold.residuals_px) {
                assert!((a - b).abs() < 1e-3, "{k}: {a} vs {b}");
            }
            // A start 30 cm off is not trusted: the result is the DLT's, exactly.
            triangulate_robust_with(
                &cams,
                &obs,
                Some(p + DVec3::new(0.3, 0.0, 0.0)),
                &cfg,
                &mut ws,
                &mut out,
            )
            .expect("far start");
            assert_eq!(out, cold);
            // Nor is one from which Gauss–Newton cannot descend: next to a camera centre.
            for cam in &cams {
                let c = cam.center_in_world();
                let at = c + (p - c) * 0.005;
                triangulate_robust_with(&cams, &obs, Some(at), &cfg, &mut ws, &mut out)
                    .expect("start at a camera");
                assert_eq!(out, cold, "{k}");
            }
        }
    }

    #[test]
    fn linearization_matches_the_projectors_gradients() {
        let cams = rig();
        let p = DVec3::new(0.3, -0.2, 1.2);
        for cam in &cams {
            let (px, ju, jv, pc) = cam
                .project_with_point_gradients_in_camera(p)
                .expect("in front");
            let (lpx, [jx, jy, jz], lpc) = linearize(cam, p).expect("in front");
            assert!((lpx - px).length() < 1e-9 && (lpc - pc).length() < 1e-12);
            let (lu, lv) = (DVec3::new(jx.x, jy.x, jz.x), DVec3::new(jx.y, jy.y, jz.y));
            assert!((lu - ju).length() < 1e-9 * ju.length(), "{lu} vs {ju}");
            assert!((lv - jv).length() < 1e-9 * jv.length(), "{lv} vs {jv}");
        }
        let behind = cams[0].center_in_world() - (p - cams[0].center_in_world());
        assert!(linearize(&cams[0], behind).is_none());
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
