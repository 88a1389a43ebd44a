//! Faces: facial markers solved to blend-shape weights, frame after frame.
//!
//! Entry points: [`FaceModel`] (the markers' neutral positions in the head's frame, each
//! shape's displacement of every marker, and which markers are stabilising: read from a
//! head GLB with morph targets or a displacement table by `io::face`), [`FaceSolver`] (one
//! face, frame after frame: [`FaceSolver::push`]) and [`solve_box_qp`] (the bounded
//! least-squares solver it uses).
//!
//! ## The solve
//! Per frame, with `xₖ` the measured markers (world) and `nₖ`, `Dₖₛ` the model's neutral
//! positions and displacements (head frame):
//! 1. The head's rigid motion `world_from_head = (R, t)` from the stabilising markers only
//!    (forehead, temples, nose bridge: markers no shape moves), by Kabsch on
//!    `Σ |R nₖ + t − xₖ|²`.
//! 2. The weights `w ∈ [0, 1]ˢ` minimising
//!    `Σₖ |R⁻¹(xₖ − t) − nₖ − Σₛ wₛ Dₖₛ|² + λ |w − w₋₁|²`
//!    over every present marker, `w₋₁` the previous frame's weights (`λ = 0` on the first
//!    frame and after a frame without a solve). Its normal equations `(DᵀD + λI) w = Dᵀr +
//!    λ w₋₁` are `S × S` (12 × 12 for 12 shapes); `DᵀD` is precomputed for the full marker set
//!    and rebuilt only in frames with a marker missing. The box-constrained problem is solved
//!    exactly by a primal active-set method ([`solve_box_qp`]).
//! 3. The per-marker residual `|R⁻¹(xₖ − t) − nₖ − Dₖ w|` and its RMS over the present
//!    markers.
//!
//! A frame with fewer than [`FaceConfig::min_stabilising`] stabilising markers has no solve
//! (counted in the report); nothing panics on any input.
//!
//! ## Conventions
//! Metres inside; `smoothness_mm2` is the only millimetre setting (converted once, in
//! [`FaceConfig::lambda_m2`]). The head frame is the model's (the GLB mesh's own frame): the
//! rigid motion absorbs any change of axes, so the model is used as it is stored.

use glam::{DQuat, DVec3};
use serde::{Deserialize, Serialize};

/// Errors of face models and settings.
#[derive(Debug, thiserror::Error)]
pub enum FaceError {
    /// A field of the model is unusable.
    #[error("face model {model}: {field}: {what}")]
    Invalid {
        /// The model's name.
        model: String,
        /// The field, as named in face.json.
        field: String,
        /// What is wrong.
        what: String,
    },
    /// A setting is out of range.
    #[error("[face] {field}: {what}")]
    Config {
        /// The setting.
        field: &'static str,
        /// What is wrong.
        what: String,
    },
}

/// A face model: markers on the head and what each blend shape does to them.
#[derive(Debug, Clone, PartialEq)]
pub struct FaceModel {
    /// The model's name.
    pub name: String,
    /// Marker names, in the order of every per-marker array.
    pub markers: Vec<String>,
    /// Whether each marker is stabilising (moved by no shape: forehead, temples, nose bridge).
    pub stabilising: Vec<bool>,
    /// Each marker at the neutral face, head frame, metres.
    pub neutral_in_head_m: Vec<DVec3>,
    /// Shape names.
    pub shapes: Vec<String>,
    /// Displacement of marker `k` by shape `s` at full weight, `delta_m[s * markers + k]`,
    /// head frame, metres.
    pub delta_m: Vec<DVec3>,
}

/// Fewest stabilising markers of a model (a rigid motion needs three).
pub const MIN_STABILISING: usize = 3;

impl FaceModel {
    /// Checks the model: names distinct and non-empty, arrays of matching lengths, finite
    /// values, at least [`MIN_STABILISING`] stabilising markers not all on a line, at least one
    /// shape, and no shape without any displacement of a non-stabilising marker.
    pub fn validate(&self) -> Result<(), FaceError> {
        let bad = |field: &str, what: String| {
            Err(FaceError::Invalid {
                model: self.name.clone(),
                field: field.to_owned(),
                what,
            })
        };
        let n = self.markers.len();
        if n == 0 {
            return bad("markers", "no markers".into());
        }
        for (i, m) in self.markers.iter().enumerate() {
            if m.trim().is_empty() {
                return bad(&format!("markers[{i}].name"), "empty name".into());
            }
            if self.markers[..i].contains(m) {
                return bad(
                    &format!("markers[{i}].name"),
                    format!("{m:?} appears twice"),
                );
            }
        }
        if self.stabilising.len() != n || self.neutral_in_head_m.len() != n {
            return bad(
                "markers",
                format!(
                    "{n} names, {} stabilising flags, {} positions",
                    self.stabilising.len(),
                    self.neutral_in_head_m.len()
                ),
            );
        }
        if let Some(k) = self.neutral_in_head_m.iter().position(|p| !p.is_finite()) {
            return bad(&format!("markers[{k}]"), "position is not finite".into());
        }
        if self.shapes.is_empty() {
            return bad("shapes", "no shapes".into());
        }
        for (i, s) in self.shapes.iter().enumerate() {
            if self.shapes[..i].contains(s) {
                return bad(&format!("shapes[{i}]"), format!("{s:?} appears twice"));
            }
        }
        if self.delta_m.len() != self.shapes.len() * n {
            return bad(
                "shapes",
                format!(
                    "{} displacements for {} shapes × {n} markers",
                    self.delta_m.len(),
                    self.shapes.len()
                ),
            );
        }
        if let Some(i) = self.delta_m.iter().position(|d| !d.is_finite()) {
            return bad(
                &format!("shapes[{}]", self.shapes[i / n]),
                format!(
                    "displacement of marker {} is not finite",
                    self.markers[i % n]
                ),
            );
        }
        let stab: Vec<DVec3> = (0..n)
            .filter(|&k| self.stabilising[k])
            .map(|k| self.neutral_in_head_m[k])
            .collect();
        if stab.len() < MIN_STABILISING {
            return bad(
                "markers",
                format!(
                    "{} stabilising markers; at least {MIN_STABILISING} (forehead, temples, nose \
                     bridge) are needed to remove the head's motion",
                    stab.len()
                ),
            );
        }
        if !spread_in_plane(&stab) {
            return bad(
                "markers",
                "the stabilising markers are (nearly) on a line: the head's rotation about it \
                 could not be found"
                    .into(),
            );
        }
        for (s, name) in self.shapes.iter().enumerate() {
            let moved = (0..n)
                .filter(|&k| !self.stabilising[k])
                .any(|k| self.delta_m[s * n + k].length() > 1e-9);
            if !moved {
                return bad(
                    &format!("shapes[{name}]"),
                    "moves none of the non-stabilising markers, so its weight cannot be measured"
                        .into(),
                );
            }
        }
        Ok(())
    }

    /// Marker positions of the model at weights `w` (head frame).
    pub fn markers_at(&self, w: &[f64]) -> Vec<DVec3> {
        let n = self.markers.len();
        (0..n)
            .map(|k| {
                self.neutral_in_head_m[k]
                    + w.iter()
                        .enumerate()
                        .map(|(s, ws)| {
                            self.delta_m.get(s * n + k).copied().unwrap_or_default() * *ws
                        })
                        .sum::<DVec3>()
            })
            .collect()
    }
}

/// Whether points span a plane (their second principal extent is at least 5 mm).
fn spread_in_plane(points: &[DVec3]) -> bool {
    if points.len() < 3 {
        return false;
    }
    let c = points.iter().copied().sum::<DVec3>() / points.len() as f64;
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for p in points {
        let d = *p - c;
        let v = nalgebra::Vector3::new(d.x, d.y, d.z);
        m += v * v.transpose();
    }
    let mut e: Vec<f64> = m.symmetric_eigenvalues().iter().copied().collect();
    e.sort_by(f64::total_cmp);
    let second = e.get(1).copied().unwrap_or(0.0);
    (second / points.len() as f64).sqrt() >= 0.005
}

/// `[face]` solver settings of `process`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaceConfig {
    /// Weight `λ` of the temporal smoothness term `λ |w − w₋₁|²`, in mm² of marker residual
    /// per unit² of weight change; 0 disables it.
    pub smoothness_mm2: f64,
    /// Fewest stabilising markers that make a frame's head motion (at least 3).
    pub min_stabilising: usize,
    /// Most active-set iterations of the bounded solve per frame.
    pub max_iterations: usize,
    /// Refinements after the stabilising fit: the head's motion again by Kabsch over every
    /// present marker against the model at the current weights, then the weights again;
    /// 0 keeps the stabilising markers' motion.
    pub refine_iterations: usize,
}

impl Default for FaceConfig {
    fn default() -> Self {
        Self {
            smoothness_mm2: 1.0,
            min_stabilising: 3,
            max_iterations: 50,
            refine_iterations: 3,
        }
    }
}

impl FaceConfig {
    /// Checks the settings, naming the field.
    pub fn validate(&self) -> Result<(), FaceError> {
        if !(self.smoothness_mm2.is_finite() && self.smoothness_mm2 >= 0.0) {
            return Err(FaceError::Config {
                field: "smoothness_mm2",
                what: format!("must be finite and ≥ 0, got {}", self.smoothness_mm2),
            });
        }
        if self.min_stabilising < MIN_STABILISING {
            return Err(FaceError::Config {
                field: "min_stabilising",
                what: format!("at least {MIN_STABILISING}, got {}", self.min_stabilising),
            });
        }
        if self.max_iterations == 0 {
            return Err(FaceError::Config {
                field: "max_iterations",
                what: "at least 1".into(),
            });
        }
        Ok(())
    }

    /// `λ` in m².
    pub fn lambda_m2(&self) -> f64 {
        self.smoothness_mm2 * 1e-6
    }
}

/// One frame's solve.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaceFrame {
    /// Shape weights (empty when the frame has no solve).
    pub weights: Vec<f64>,
    /// `world_from_head`, when solved.
    pub world_from_head: Option<(DQuat, DVec3)>,
    /// Per marker, the residual distance after the fit, metres (`None`: marker missing or
    /// frame not solved).
    pub residual_m: Vec<Option<f64>>,
    /// RMS of the present markers' residuals, metres.
    pub rms_m: Option<f64>,
    /// Active-set iterations of the bounded solve.
    pub iterations: usize,
}

/// Counts over a take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaceReport {
    /// Frames pushed.
    pub frames: usize,
    /// Frames with a solve.
    pub solved: usize,
    /// Frames without enough stabilising markers.
    pub too_few_stabilising: usize,
    /// Frames whose bounded solve stopped at the iteration cap (its estimate is kept).
    pub iteration_cap: usize,
}

/// Solves one face frame after frame; keeps only the previous frame's weights
/// (memory O(markers × shapes), the model's).
#[derive(Debug, Clone)]
pub struct FaceSolver {
    model: FaceModel,
    config: FaceConfig,
    /// `DᵀD` over every marker, row-major S × S.
    full_normal: Vec<f64>,
    previous: Option<Vec<f64>>,
    report: FaceReport,
    /// Per-frame buffers (model markers at the current weights, Kabsch pairs).
    scratch: Vec<DVec3>,
    src: Vec<DVec3>,
    dst: Vec<DVec3>,
}

impl FaceSolver {
    /// A solver for `model` (validated) with `config` (validated).
    pub fn new(model: FaceModel, config: FaceConfig) -> Result<Self, FaceError> {
        model.validate()?;
        config.validate()?;
        let present = vec![true; model.markers.len()];
        let full_normal = normal_matrix(&model, &present);
        Ok(Self {
            model,
            config,
            full_normal,
            previous: None,
            report: FaceReport::default(),
            scratch: Vec::new(),
            src: Vec::new(),
            dst: Vec::new(),
        })
    }

    /// The model.
    pub fn model(&self) -> &FaceModel {
        &self.model
    }

    /// Counts so far.
    pub fn report(&self) -> FaceReport {
        self.report
    }

    /// Solves one frame from its markers (world, metres; in the model's marker order,
    /// `None` for a missing marker; a non-finite position counts as missing).
    pub fn push(&mut self, markers_in_world: &[Option<DVec3>]) -> FaceFrame {
        self.report.frames += 1;
        let n = self.model.markers.len();
        let s_count = self.model.shapes.len();
        let at = |k: usize| {
            markers_in_world
                .get(k)
                .copied()
                .flatten()
                .filter(|p| p.is_finite())
        };
        // 1. Head motion from the stabilising markers.
        let stab: Vec<(DVec3, DVec3)> = (0..n)
            .filter(|&k| self.model.stabilising[k])
            .filter_map(|k| at(k).map(|x| (self.model.neutral_in_head_m[k], x)))
            .collect();
        if stab.len() < self.config.min_stabilising {
            self.report.too_few_stabilising += 1;
            self.previous = None;
            return FaceFrame {
                residual_m: vec![None; n],
                ..FaceFrame::default()
            };
        }
        let cn = stab.iter().map(|p| p.0).sum::<DVec3>() / stab.len() as f64;
        let cx = stab.iter().map(|p| p.1).sum::<DVec3>() / stab.len() as f64;
        let src: Vec<DVec3> = stab.iter().map(|p| p.0 - cn).collect();
        let dst: Vec<DVec3> = stab.iter().map(|p| p.1 - cx).collect();
        let w1 = vec![1.0; stab.len()];
        let mut rotation = crate::rigid::solve::kabsch(&src, &dst, &w1);
        let mut translation = cx - rotation * cn;
        let present: Vec<bool> = (0..n).map(|k| at(k).is_some()).collect();
        let ones = vec![1.0; present.iter().filter(|p| **p).count()];
        let all = present.iter().all(|p| *p);
        let mut a = if all {
            self.full_normal.clone()
        } else {
            normal_matrix(&self.model, &present)
        };
        let lambda = if self.previous.is_some() {
            self.config.lambda_m2()
        } else {
            0.0
        };
        // A ridge far below the noise keeps the free-set systems positive definite when a
        // shape's markers are all missing.
        let trace: f64 = (0..s_count).map(|s| a[s * s_count + s]).sum();
        let ridge = 1e-12 * trace.max(f64::MIN_POSITIVE) + lambda;
        for s in 0..s_count {
            a[s * s_count + s] += ridge;
        }
        let mut w = self.previous.clone().unwrap_or_else(|| vec![0.0; s_count]);
        let mut r = vec![DVec3::ZERO; n];
        let mut b = vec![0.0; s_count];
        let mut iterations = 0;
        let mut converged = true;
        for pass in 0..=self.config.refine_iterations {
            if pass > 0 {
                // 2b. The head's motion from every present marker at the current weights.
                let model_at = &mut self.scratch;
                model_at.clear();
                model_at.extend_from_slice(&self.model.neutral_in_head_m);
                for (s, ws) in w.iter().enumerate() {
                    if *ws != 0.0 {
                        for (m, d) in model_at
                            .iter_mut()
                            .zip(&self.model.delta_m[s * n..(s + 1) * n])
                        {
                            *m += *d * *ws;
                        }
                    }
                }
                let (mut cm, mut cx, mut count) = (DVec3::ZERO, DVec3::ZERO, 0.0);
                for (k, m) in model_at.iter().enumerate() {
                    if let Some(x) = at(k) {
                        cm += *m;
                        cx += x;
                        count += 1.0;
                    }
                }
                cm /= count;
                cx /= count;
                self.src.clear();
                self.dst.clear();
                for (k, m) in model_at.iter().enumerate() {
                    if let Some(x) = at(k) {
                        self.src.push(*m - cm);
                        self.dst.push(x - cx);
                    }
                }
                rotation = crate::rigid::solve::kabsch(&self.src, &self.dst, &ones);
                translation = cx - rotation * cm;
            }
            // 2. Weights: residual from the neutral face, in the head frame.
            let head_from_world = rotation.inverse();
            for (k, rk) in r.iter_mut().enumerate() {
                *rk = match at(k) {
                    Some(x) => {
                        head_from_world * (x - translation) - self.model.neutral_in_head_m[k]
                    }
                    None => DVec3::ZERO,
                };
            }
            for (s, bs) in b.iter_mut().enumerate() {
                let d = &self.model.delta_m[s * n..(s + 1) * n];
                // r is zero at a missing marker.
                *bs = d.iter().zip(&r).map(|(d, r)| d.dot(*r)).sum();
            }
            if let Some(p) = &self.previous {
                for (bs, ps) in b.iter_mut().zip(p) {
                    *bs += lambda * ps;
                }
            }
            let (it, ok) = solve_box_qp(&a, &b, &mut w, self.config.max_iterations);
            iterations += it;
            converged &= ok;
        }
        if !converged {
            self.report.iteration_cap += 1;
        }
        // 3. Residuals.
        let mut residual_m = vec![None; n];
        let mut sum2 = 0.0;
        let mut count = 0usize;
        for k in 0..n {
            if !present[k] {
                continue;
            }
            let fit = (0..s_count)
                .map(|s| self.model.delta_m[s * n + k] * w[s])
                .sum::<DVec3>();
            let e = (r[k] - fit).length();
            residual_m[k] = Some(e);
            sum2 += e * e;
            count += 1;
        }
        self.report.solved += 1;
        self.previous = Some(w.clone());
        FaceFrame {
            weights: w,
            world_from_head: Some((rotation, translation)),
            residual_m,
            rms_m: (count > 0).then(|| (sum2 / count as f64).sqrt()),
            iterations,
        }
    }
}

/// `DᵀD` over the present markers, row-major S × S.
fn normal_matrix(model: &FaceModel, present: &[bool]) -> Vec<f64> {
    let n = model.markers.len();
    let s_count = model.shapes.len();
    let mut a = vec![0.0; s_count * s_count];
    for i in 0..s_count {
        for j in i..s_count {
            let v: f64 = (0..n)
                .filter(|&k| present[k])
                .map(|k| model.delta_m[i * n + k].dot(model.delta_m[j * n + k]))
                .sum();
            a[i * s_count + j] = v;
            a[j * s_count + i] = v;
        }
    }
    a
}

/// Largest problem [`solve_box_qp`] takes on the stack.
const MAX_BOX_VARS: usize = 32;

/// Minimises `½ wᵀ A w − bᵀ w` subject to `0 ≤ wᵢ ≤ 1` (`A` symmetric positive definite,
/// row-major n × n), from the feasible start `w` (clamped first), by a primal active-set
/// method: each step solves the equality problem on the free variables (Cholesky), walks
/// towards its solution as far as the box allows and fixes the variable that reaches a
/// bound; when the free solution is feasible, a fixed variable whose gradient points into
/// the box is freed, and the KKT conditions hold when none does.
///
/// Returns the iterations used and whether the KKT conditions were met (`false`: the
/// iteration cap or a non-positive pivot stopped it; `w` is then the last feasible point,
/// never worse than the start). Problems larger than 32 variables use a projected
/// coordinate descent with the same cap.
pub fn solve_box_qp(a: &[f64], b: &[f64], w: &mut [f64], max_iterations: usize) -> (usize, bool) {
    let n = w.len();
    if a.len() != n * n || b.len() != n {
        return (0, false);
    }
    for x in w.iter_mut() {
        *x = if x.is_finite() {
            x.clamp(0.0, 1.0)
        } else {
            0.0
        };
    }
    if n == 0 {
        return (0, true);
    }
    if n > MAX_BOX_VARS {
        return coordinate_descent(a, b, w, max_iterations);
    }
    // fixed[i]: 0 free, 1 at the lower bound, 2 at the upper bound.
    let mut fixed = [0u8; MAX_BOX_VARS];
    for (f, x) in fixed.iter_mut().zip(w.iter()) {
        *f = if *x <= 0.0 {
            1
        } else if *x >= 1.0 {
            2
        } else {
            0
        };
    }
    let mut chol = [0.0f64; MAX_BOX_VARS * MAX_BOX_VARS];
    let mut rhs = [0.0f64; MAX_BOX_VARS];
    let mut target = [0.0f64; MAX_BOX_VARS];
    let mut free = [0usize; MAX_BOX_VARS];
    for it in 1..=max_iterations {
        // The equality problem on the free set: A_FF w_F = b_F − A_FB w_B.
        let mut m = 0;
        for (i, f) in fixed[..n].iter().enumerate() {
            if *f == 0 {
                free[m] = i;
                m += 1;
            }
        }
        for (p, &i) in free[..m].iter().enumerate() {
            let mut v = b[i];
            for j in 0..n {
                if fixed[j] != 0 {
                    v -= a[i * n + j] * w[j];
                }
            }
            rhs[p] = v;
            for (q, &j) in free[..m].iter().enumerate() {
                chol[p * m + q] = a[i * n + j];
            }
        }
        if !cholesky_solve(&mut chol[..m * m], &mut rhs[..m], m) {
            return (it, false);
        }
        target[..n].copy_from_slice(w);
        for (p, &i) in free[..m].iter().enumerate() {
            target[i] = rhs[p];
        }
        // Step towards the target as far as the box allows.
        let mut alpha = 1.0f64;
        let mut blocking = None;
        for &i in &free[..m] {
            let d = target[i] - w[i];
            let limit = if target[i] < 0.0 {
                -w[i] / d
            } else if target[i] > 1.0 {
                (1.0 - w[i]) / d
            } else {
                continue;
            };
            if limit < alpha {
                alpha = limit.max(0.0);
                blocking = Some((i, if target[i] < 0.0 { 1u8 } else { 2u8 }));
            }
        }
        for &i in &free[..m] {
            w[i] = (w[i] + alpha * (target[i] - w[i])).clamp(0.0, 1.0);
        }
        if let Some((i, bound)) = blocking {
            w[i] = if bound == 1 { 0.0 } else { 1.0 };
            fixed[i] = bound;
            continue;
        }
        // Feasible optimum on this free set: free the fixed variable with the largest
        // gradient pointing into the box, if any.
        let mut best: Option<(usize, f64)> = None;
        for i in 0..n {
            if fixed[i] == 0 {
                continue;
            }
            let g: f64 = (0..n).map(|j| a[i * n + j] * w[j]).sum::<f64>() - b[i];
            // At 0 the descent direction is +: g < 0 frees it; at 1, g > 0 does.
            let pull = if fixed[i] == 1 { -g } else { g };
            let scale = a[i * n + i].abs().max(f64::MIN_POSITIVE);
            if pull > 1e-12 * scale && best.is_none_or(|(_, p)| pull > p) {
                best = Some((i, pull));
            }
        }
        match best {
            Some((i, _)) => fixed[i] = 0,
            None => return (it, true),
        }
    }
    (max_iterations, false)
}

/// In-place Cholesky of the m × m row-major `a` and solve of `a x = rhs` (into `rhs`);
/// `false` on a non-positive pivot.
fn cholesky_solve(a: &mut [f64], rhs: &mut [f64], m: usize) -> bool {
    for j in 0..m {
        let mut d = a[j * m + j];
        for k in 0..j {
            d -= a[j * m + k] * a[j * m + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * m + j] = d;
        for i in j + 1..m {
            let mut v = a[i * m + j];
            for k in 0..j {
                v -= a[i * m + k] * a[j * m + k];
            }
            a[i * m + j] = v / d;
        }
    }
    for i in 0..m {
        let mut v = rhs[i];
        for k in 0..i {
            v -= a[i * m + k] * rhs[k];
        }
        rhs[i] = v / a[i * m + i];
    }
    for i in (0..m).rev() {
        let mut v = rhs[i];
        for k in i + 1..m {
            v -= a[k * m + i] * rhs[k];
        }
        rhs[i] = v / a[i * m + i];
    }
    true
}

/// Projected cyclic coordinate descent (large problems): sweeps until no variable moves by
/// more than 1e-12 or the cap.
fn coordinate_descent(a: &[f64], b: &[f64], w: &mut [f64], max_sweeps: usize) -> (usize, bool) {
    let n = w.len();
    for sweep in 1..=max_sweeps {
        let mut moved = 0.0f64;
        for i in 0..n {
            let aii = a[i * n + i];
            if aii <= 0.0 {
                continue;
            }
            let g: f64 = (0..n).map(|j| a[i * n + j] * w[j]).sum::<f64>() - b[i];
            let next = (w[i] - g / aii).clamp(0.0, 1.0);
            moved = moved.max((next - w[i]).abs());
            w[i] = next;
        }
        if moved <= 1e-12 {
            return (sweep, true);
        }
    }
    (max_sweeps, false)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A small model: 4 stabilising markers and 8 moving ones, 3 shapes.
    fn model() -> FaceModel {
        let mut markers = Vec::new();
        let mut stabilising = Vec::new();
        let mut neutral = Vec::new();
        for (i, p) in [
            [0.0, 0.1, 0.08],
            [0.05, 0.08, 0.06],
            [-0.05, 0.08, 0.06],
            [0.0, 0.03, 0.1],
        ]
        .iter()
        .enumerate()
        {
            markers.push(format!("s{i}"));
            stabilising.push(true);
            neutral.push(DVec3::from_array(*p));
        }
        for i in 0..8 {
            let a = f64::from(i) * 0.7;
            markers.push(format!("m{i}"));
            stabilising.push(false);
            neutral.push(DVec3::new(0.04 * a.cos(), -0.03 + 0.02 * a.sin(), 0.09));
        }
        let n = markers.len();
        let mut delta = vec![DVec3::ZERO; 3 * n];
        for k in 4..n {
            let p = neutral[k];
            delta[k] = DVec3::new(0.0, -0.01, 0.0) * (1.0 - p.y.abs() * 10.0);
            delta[n + k] = DVec3::new(0.005 * p.x.signum(), 0.004, 0.0);
            delta[2 * n + k] = DVec3::new(0.0, 0.0, 0.006 * (1.0 + p.x * 10.0));
        }
        FaceModel {
            name: "t".into(),
            markers,
            stabilising,
            neutral_in_head_m: neutral,
            shapes: vec!["jaw".into(), "smile".into(), "pucker".into()],
            delta_m: delta,
        }
    }

    fn observe(m: &FaceModel, w: &[f64], q: DQuat, t: DVec3) -> Vec<Option<DVec3>> {
        m.markers_at(w).iter().map(|p| Some(q * *p + t)).collect()
    }

    #[test]
    fn recovers_weights_and_head_motion_exactly_without_noise() {
        let m = model();
        let mut solver = FaceSolver::new(m.clone(), FaceConfig::default()).expect("valid");
        let q = DQuat::from_euler(glam::EulerRot::ZYX, 0.4, -0.2, 0.1);
        let t = DVec3::new(0.3, 1.2, 1.6);
        let w = [0.3, 0.0, 1.0];
        let f = solver.push(&observe(&m, &w, q, t));
        for (a, b) in f.weights.iter().zip(w) {
            assert!((a - b).abs() < 1e-9, "{:?}", f.weights);
        }
        assert!(f.rms_m.expect("solved") < 1e-9);
        let (r, x) = f.world_from_head.expect("head");
        assert!(r.angle_between(q) < 1e-9 && (x - t).length() < 1e-9);
    }

    #[test]
    fn weights_stay_in_the_box_when_the_markers_ask_for_more() {
        let m = model();
        let mut solver = FaceSolver::new(
            m.clone(),
            FaceConfig {
                smoothness_mm2: 0.0,
                ..FaceConfig::default()
            },
        )
        .expect("valid");
        let f = solver.push(&observe(
            &m,
            &[1.6, -0.5, 0.5],
            DQuat::IDENTITY,
            DVec3::ZERO,
        ));
        assert!(
            f.weights.iter().all(|w| (0.0..=1.0).contains(w)),
            "{:?}",
            f.weights
        );
        assert!((f.weights[0] - 1.0).abs() < 1e-12 && f.weights[1].abs() < 1e-12);
    }

    #[test]
    fn box_qp_meets_the_kkt_conditions_on_random_problems() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let n = 12;
            let rows = 30;
            let j: Vec<f64> = (0..rows * n).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mut a = vec![0.0; n * n];
            for r in 0..rows {
                for p in 0..n {
                    for q in 0..n {
                        a[p * n + q] += j[r * n + p] * j[r * n + q];
                    }
                }
            }
            let b: Vec<f64> = (0..n).map(|_| rng.gen_range(-20.0..20.0)).collect();
            let mut w = vec![0.5; n];
            let (_, ok) = solve_box_qp(&a, &b, &mut w, 100);
            assert!(ok);
            for i in 0..n {
                let g: f64 = (0..n).map(|k| a[i * n + k] * w[k]).sum::<f64>() - b[i];
                assert!((0.0..=1.0).contains(&w[i]));
                if w[i] > 1e-12 && w[i] < 1.0 - 1e-12 {
                    assert!(g.abs() < 1e-8, "free {i}: gradient {g}");
                } else if w[i] <= 1e-12 {
                    assert!(g > -1e-8, "at 0 {i}: gradient {g}");
                } else {
                    assert!(g < 1e-8, "at 1 {i}: gradient {g}");
                }
            }
            // The coordinate-descent path agrees.
            let mut v = vec![0.5; n];
            coordinate_descent(&a, &b, &mut v, 100_000);
            for (x, y) in w.iter().zip(&v) {
                assert!((x - y).abs() < 1e-6, "{x} vs {y}");
            }
        }
    }

    #[test]
    fn too_few_stabilising_markers_is_a_counted_frame_without_a_solve() {
        let m = model();
        let mut solver = FaceSolver::new(m.clone(), FaceConfig::default()).expect("valid");
        let mut obs = observe(&m, &[0.2, 0.2, 0.2], DQuat::IDENTITY, DVec3::ZERO);
        obs[0] = None;
        obs[1] = Some(DVec3::NAN);
        let f = solver.push(&obs);
        assert!(f.weights.is_empty() && f.rms_m.is_none());
        assert_eq!(solver.report().too_few_stabilising, 1);
        // One marker short of the full set is solved without it.
        let mut obs = observe(&m, &[0.2, 0.7, 0.1], DQuat::IDENTITY, DVec3::ZERO);
        obs[6] = None;
        let f = solver.push(&obs);
        assert!(f.residual_m[6].is_none());
        assert!((f.weights[1] - 0.7).abs() < 1e-9, "{:?}", f.weights);
    }

    #[test]
    fn invalid_models_name_the_field() {
        let mut m = model();
        m.stabilising = vec![false; m.markers.len()];
        let e = m.validate().expect_err("no stabilising").to_string();
        assert!(e.contains("stabilising"), "{e}");
        let mut m = model();
        m.markers[3] = "s0".into();
        let e = m.validate().expect_err("twice").to_string();
        assert!(e.contains("markers[3]") && e.contains("twice"), "{e}");
        let mut m = model();
        let n = m.markers.len();
        for k in 0..n {
            m.delta_m[2 * n + k] = DVec3::ZERO;
        }
        let e = m.validate().expect_err("dead shape").to_string();
        assert!(e.contains("pucker"), "{e}");
        assert!(FaceConfig {
            smoothness_mm2: -1.0,
            ..FaceConfig::default()
        }
        .validate()
        .is_err());
    }
}
