//! A prop's markers found among a frame's points, and its pose by weighted least squares.
//!
//! Objective (per frame, over the markers `i` found): minimise
//! `Σᵢ rᵢᵀ Σᵢ⁻¹ rᵢ` with `rᵢ = R·pᵢ + t − xᵢ`, where `pᵢ` is the marker in the body's frame,
//! `xᵢ` its reconstructed point and `Σᵢ` that point's covariance from the triangulation.
//! Gauss–Newton on `R ← exp([θ]×)·R, t ← t + τ` from a weighted Kabsch start (or the
//! predicted pose while tracking); the pose covariance is the inverse of the normal matrix
//! `H = Σᵢ Jᵢᵀ Σᵢ⁻¹ Jᵢ`, `Jᵢ = [−[R·pᵢ]×, I]`, at the solution. While a marker's normalised
//! residual `rᵢᵀ Σᵢ⁻¹ rᵢ` fails a 3-degree-of-freedom χ² test, the marker whose leaving out
//! fits the others best is dropped and the pose solved again, while at least `min_markers`
//! remain. A pattern search needs `min_markers_search` markers (4) to accept a pose. A frame where no hypothesis passes returns
//! `None` and is counted in the [`RigidReport`].

use std::ops::AddAssign;

use glam::{DMat3, DQuat, DVec3};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::RigidBodyDef;

/// Settings of the rigid-body tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigidConfig {
    /// How far a pairwise distance may be from the definition's when a pattern is searched
    /// (and how close a symmetry must be to refuse a definition), metres.
    pub distance_tolerance_m: f64,
    /// Radius around each marker's predicted position searched while tracking, metres.
    pub gate_m: f64,
    /// χ² gate (3 degrees of freedom) of a marker's normalised residual; 21.1 rejects a
    /// good marker with probability 1e-4.
    pub outlier_chi2: f64,
    /// Fewest markers that make a pose while tracking.
    pub min_markers: usize,
    /// Fewest markers that make a pose found by a pattern search (a prop new or lost): more
    /// than `min_markers`, because three of a body's markers can match three of a prop's
    /// distances by chance. Capped at the prop's marker count.
    pub min_markers_search: usize,
    /// Frames a track may be lost before the pattern is searched from scratch (the last
    /// pose is used as the prediction until then).
    pub max_coast_frames: u32,
}

impl Default for RigidConfig {
    fn default() -> Self {
        Self {
            distance_tolerance_m: 0.004,
            gate_m: 0.02,
            outlier_chi2: 21.1,
            min_markers: 3,
            min_markers_search: 4,
            max_coast_frames: 3,
        }
    }
}

impl RigidConfig {
    /// Checks ranges, naming the field.
    pub fn validate(&self) -> Result<(), String> {
        for (field, v) in [
            ("distance_tolerance_m", self.distance_tolerance_m),
            ("gate_m", self.gate_m),
            ("outlier_chi2", self.outlier_chi2),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("rigid.{field} must be positive, got {v}"));
            }
        }
        if self.min_markers_search < self.min_markers {
            return Err(format!(
                "rigid.min_markers_search ({}) must be at least rigid.min_markers ({})",
                self.min_markers_search, self.min_markers
            ));
        }
        if self.min_markers < 3 {
            return Err(format!(
                "rigid.min_markers must be at least 3, got {}",
                self.min_markers
            ));
        }
        Ok(())
    }
}

/// A prop's pose in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePose {
    /// Frame number.
    pub frame: u32,
    /// `world_from_body` rotation.
    pub rotation: DQuat,
    /// `world_from_body` translation (the body origin in the world), metres.
    pub translation_m: DVec3,
    /// Covariance of `(θ, t)`: world-frame rotation error (rad) then origin position (m).
    pub covariance: Matrix6<f64>,
    /// For each marker of the definition, the index of its point in the frame.
    pub point_of_marker: Vec<Option<usize>>,
    /// RMS distance of the markers used from their fitted positions, metres.
    pub residual_rms_m: f64,
    /// `Σᵢ rᵢᵀ Σᵢ⁻¹ rᵢ` at the solution.
    pub chi2: f64,
    /// Markers found but dropped by the χ² test.
    pub outliers: usize,
    /// Found by a pattern search (not by tracking from the previous frame).
    pub searched: bool,
}

impl FramePose {
    /// Markers used.
    pub fn markers_used(&self) -> usize {
        self.point_of_marker.iter().flatten().count()
    }

    /// `world_from_pivot`: rotation and the pivot's position, metres.
    pub fn world_from_pivot(&self, def: &RigidBodyDef) -> (DQuat, DVec3) {
        (
            self.rotation * def.pivot_axes(),
            self.translation_m + self.rotation * def.pivot(),
        )
    }

    /// Covariances of the pivot frame's rotation (world frame, rad²) and of the pivot's
    /// position (m²).
    pub fn pivot_covariance(&self, def: &RigidBodyDef) -> (Matrix3<f64>, Matrix3<f64>) {
        pivot_blocks(&self.covariance, self.rotation * def.pivot())
    }

    /// The fitted position of every marker of the definition, metres, world.
    pub fn marker_positions(&self, def: &RigidBodyDef) -> Vec<DVec3> {
        def.points()
            .iter()
            .map(|p| self.rotation * *p + self.translation_m)
            .collect()
    }
}

/// The rotation block and the covariance of a point `c_in_world_rel` (the point minus the
/// body origin, world axes) carried by the body.
fn pivot_blocks(cov: &Matrix6<f64>, c: DVec3) -> (Matrix3<f64>, Matrix3<f64>) {
    let rot = cov.fixed_view::<3, 3>(0, 0).into_owned();
    // δc = δθ × c + δt = −[c]× δθ + δt.
    let mut j = nalgebra::Matrix3x6::<f64>::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(c)));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    (rot, j * cov * j.transpose())
}

/// What the tracker did over a take.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RigidReport {
    /// Frames pushed.
    pub frames: usize,
    /// Frames with a pose.
    pub tracked: usize,
    /// Frames whose pose came from a pattern search.
    pub searched: usize,
    /// Markers dropped by the χ² test.
    pub outliers: usize,
}

/// One prop tracked frame after frame. Holds only the last two poses.
#[derive(Debug, Clone)]
pub struct RigidTracker {
    def: RigidBodyDef,
    config: RigidConfig,
    body: Vec<DVec3>,
    /// Pairwise distances of the definition, `n × n`.
    distance_m: Vec<f64>,
    /// Order in which markers are assigned in a pattern search (far-apart ones first).
    order: Vec<usize>,
    last: Option<(u32, DQuat, DVec3)>,
    before_last: Option<(u32, DQuat, DVec3)>,
    report: RigidReport,
}

/// One marker in a fit: the body point, the measured point and its information matrix.
#[derive(Debug, Clone, Copy)]
struct Obs {
    marker: usize,
    point: usize,
    body: DVec3,
    at: DVec3,
    info: Matrix3<f64>,
}

struct Fit {
    rotation: DQuat,
    translation: DVec3,
    normal: Matrix6<f64>,
    chi2: Vec<f64>,
    obs: Vec<Obs>,
    outliers: usize,
}

impl RigidTracker {
    /// A tracker for `def` (validated again with the config's tolerance).
    pub fn new(def: RigidBodyDef, config: RigidConfig) -> Result<Self, super::RigidError> {
        config
            .validate()
            .map_err(|what| super::RigidError::Invalid {
                body: def.name.clone(),
                field: "config",
                what,
            })?;
        def.validate(config.distance_tolerance_m)?;
        let body = def.points();
        let n = body.len();
        let mut distance_m = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                distance_m[i * n + j] = body[i].distance(body[j]);
            }
        }
        // Start with the two markers farthest apart, then the rest by their distance to the
        // first: long distances prune the search soonest.
        let (mut a, mut b, mut best) = (0, 1, -1.0);
        for i in 0..n {
            for j in i + 1..n {
                if distance_m[i * n + j] > best {
                    (a, b, best) = (i, j, distance_m[i * n + j]);
                }
            }
        }
        let mut rest: Vec<usize> = (0..n).filter(|&k| k != a && k != b).collect();
        rest.sort_by(|&x, &y| distance_m[a * n + y].total_cmp(&distance_m[a * n + x]));
        let mut order = vec![a, b];
        order.extend(rest);
        Ok(Self {
            def,
            config,
            body,
            distance_m,
            order,
            last: None,
            before_last: None,
            report: RigidReport::default(),
        })
    }

    /// The definition.
    pub fn def(&self) -> &RigidBodyDef {
        &self.def
    }

    /// The report so far.
    pub fn report(&self) -> &RigidReport {
        &self.report
    }

    /// Solves one frame: `positions_m` and `covariance_m2` (upper triangle `xx, xy, xz, yy,
    /// yz, zz`) of every point of the frame; `taken[j]` marks points another prop already
    /// holds (shorter slices: not taken). Frames must come in increasing order.
    pub fn push(
        &mut self,
        frame: u32,
        positions_m: &[DVec3],
        covariance_m2: &[[f64; 6]],
        taken: &[bool],
    ) -> Option<FramePose> {
        self.report.frames += 1;
        let free = |j: usize| !taken.get(j).copied().unwrap_or(false);
        let mut result = None;
        if let Some(pred) = self.predict(frame) {
            result = self
                .track(pred, positions_m, covariance_m2, &free)
                .map(|f| (f, false));
        }
        if result.is_none() {
            result = self
                .search(positions_m, covariance_m2, &free)
                .map(|f| (f, true));
        }
        let (fit, searched) = result?;
        self.report.tracked += 1;
        self.report.searched += usize::from(searched);
        self.report.outliers += fit.outliers;
        self.before_last = self.last;
        self.last = Some((frame, fit.rotation, fit.translation));
        let mut point_of_marker = vec![None; self.body.len()];
        let mut sq = 0.0;
        for o in &fit.obs {
            point_of_marker[o.marker] = Some(o.point);
            sq += (fit.rotation * o.body + fit.translation - o.at).length_squared();
        }
        let covariance = fit
            .normal
            .cholesky()
            .map_or_else(|| Matrix6::from_element(f64::INFINITY), |c| c.inverse());
        Some(FramePose {
            frame,
            rotation: fit.rotation,
            translation_m: fit.translation,
            covariance,
            point_of_marker,
            residual_rms_m: (sq / fit.obs.len().max(1) as f64).sqrt(),
            chi2: fit.chi2.iter().sum(),
            outliers: fit.outliers,
            searched,
        })
    }

    /// The pose expected at `frame`: constant velocity from the last two frames when they
    /// are consecutive, else the last pose while it is recent enough.
    fn predict(&self, frame: u32) -> Option<(DQuat, DVec3)> {
        let (f1, r1, t1) = self.last?;
        let since = frame.checked_sub(f1)?;
        if since == 0 || since > self.config.max_coast_frames + 1 {
            return None;
        }
        match self.before_last {
            Some((f0, r0, t0)) if f1.checked_sub(f0) == Some(1) => {
                let s = f64::from(since);
                let step = (r1 * r0.inverse()).normalize();
                let (axis, angle) = step.to_axis_angle();
                let turn = DQuat::from_axis_angle(axis, angle * s);
                Some(((turn * r1).normalize(), t1 + (t1 - t0) * s))
            }
            _ => Some((r1, t1)),
        }
    }

    /// Each marker takes the nearest free point within the gate of its predicted position
    /// (a point claimed by two markers goes to the nearer); the pose is then fitted.
    fn track(
        &self,
        (rotation, translation): (DQuat, DVec3),
        positions: &[DVec3],
        covariance: &[[f64; 6]],
        free: &dyn Fn(usize) -> bool,
    ) -> Option<Fit> {
        let gate2 = self.config.gate_m * self.config.gate_m;
        let mut pick: Vec<Option<(usize, f64)>> = vec![None; self.body.len()];
        for (k, p) in self.body.iter().enumerate() {
            let want = rotation * *p + translation;
            for (j, x) in positions.iter().enumerate() {
                let d2 = x.distance_squared(want);
                if d2 < gate2 && free(j) && pick[k].is_none_or(|(_, b)| d2 < b) {
                    pick[k] = Some((j, d2));
                }
            }
        }
        for a in 0..pick.len() {
            for b in a + 1..pick.len() {
                if let (Some((ja, da)), Some((jb, db))) = (pick[a], pick[b]) {
                    if ja == jb {
                        if da <= db {
                            pick[b] = None;
                        } else {
                            pick[a] = None;
                        }
                    }
                }
            }
        }
        let assign: Vec<Option<usize>> = pick.iter().map(|p| p.map(|(j, _)| j)).collect();
        self.fit_robust(
            &assign,
            positions,
            covariance,
            Some((rotation, translation)),
        )
    }

    /// Searches the free points for the pattern: every assignment of markers to points (or
    /// to nothing, while enough markers remain) whose pairwise distances match the
    /// definition's within the tolerance; the one with the most markers, then the least χ²,
    /// that passes the fit wins. Handedness is kept by fitting a proper rotation only.
    fn search(
        &self,
        positions: &[DVec3],
        covariance: &[[f64; 6]],
        free: &dyn Fn(usize) -> bool,
    ) -> Option<Fit> {
        let candidates: Vec<usize> = (0..positions.len())
            .filter(|&j| free(j) && positions[j].is_finite())
            .collect();
        let n = self.body.len();
        let mut state = Search {
            assign: vec![None; n],
            best: None,
            nodes: 0,
        };
        self.extend(0, 0, &candidates, positions, covariance, &mut state);
        state.best.map(|(_, _, f)| f)
    }

    fn extend(
        &self,
        depth: usize,
        skipped: usize,
        candidates: &[usize],
        positions: &[DVec3],
        covariance: &[[f64; 6]],
        state: &mut Search,
    ) {
        // Bounded work: a frame full of points that fit every distance (a grid of markers)
        // stops after this many nodes with the best found so far.
        const MAX_NODES: usize = 200_000;
        let n = self.body.len();
        let assigned = depth - skipped;
        if let Some((count, _, _)) = &state.best {
            if assigned + (n - depth) < *count {
                return;
            }
        }
        state.nodes += 1;
        if state.nodes > MAX_NODES {
            return;
        }
        let needed = self.search_min_markers();
        if depth == n {
            if assigned < needed {
                return;
            }
            if let Some(fit) = self
                .fit_robust(&state.assign, positions, covariance, None)
                .filter(|f| f.obs.len() >= needed)
            {
                let used = fit.obs.len();
                let chi2: f64 = fit.chi2.iter().sum();
                let better = match &state.best {
                    None => true,
                    Some((c, x, _)) => used > *c || (used == *c && chi2 < *x),
                };
                if better {
                    state.best = Some((used, chi2, fit));
                }
            }
            return;
        }
        let k = self.order[depth];
        let tol = self.config.distance_tolerance_m;
        for &j in candidates {
            if state.assign.contains(&Some(j)) {
                continue;
            }
            let fits = self.order[..depth].iter().all(|&i| match state.assign[i] {
                Some(pi) => {
                    (positions[pi].distance(positions[j]) - self.distance_m[i * n + k]).abs() < tol
                }
                None => true,
            });
            if fits {
                state.assign[k] = Some(j);
                self.extend(depth + 1, skipped, candidates, positions, covariance, state);
                state.assign[k] = None;
            }
        }
        if skipped + needed < n {
            self.extend(
                depth + 1,
                skipped + 1,
                candidates,
                positions,
                covariance,
                state,
            );
        }
    }

    /// Markers a pattern search needs: `min_markers_search`, at most the prop's count.
    fn search_min_markers(&self) -> usize {
        self.config
            .min_markers_search
            .min(self.body.len())
            .max(self.config.min_markers)
    }

    /// Fits the assignment; while a marker fails the χ² test and more than `min_markers`
    /// remain, drops the marker whose leaving out fits the rest best; `None` when the fit
    /// still fails.
    fn fit_robust(
        &self,
        assign: &[Option<usize>],
        positions: &[DVec3],
        covariance: &[[f64; 6]],
        start: Option<(DQuat, DVec3)>,
    ) -> Option<Fit> {
        let mut obs: Vec<Obs> = assign
            .iter()
            .enumerate()
            .filter_map(|(k, j)| {
                let j = (*j)?;
                let at = *positions.get(j)?;
                let info = information(covariance.get(j)?)?;
                at.is_finite().then_some(Obs {
                    marker: k,
                    point: j,
                    body: self.body[k],
                    at,
                    info,
                })
            })
            .collect();
        let mut outliers = 0;
        let mut start = start;
        loop {
            if obs.len() < self.config.min_markers {
                return None;
            }
            let (rotation, translation, normal, chi2) = gauss_newton(&obs, start)?;
            let (worst, worst_chi2) = chi2
                .iter()
                .copied()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(&b.1))?;
            if worst_chi2 <= self.config.outlier_chi2 {
                return Some(Fit {
                    rotation,
                    translation,
                    normal,
                    chi2,
                    obs,
                    outliers,
                });
            }
            if obs.len() <= self.config.min_markers {
                return None;
            }
            // The marker with the worst residual is not always the outlier (a displaced
            // marker pulls the pose, and its error shows on the others): leave each marker out
            // in turn and keep the set that fits best.
            let mut best: Option<(usize, f64)> = None;
            for leave in 0..obs.len() {
                let rest: Vec<Obs> = obs
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != leave)
                    .map(|(_, o)| *o)
                    .collect();
                if let Some((_, _, _, c)) = gauss_newton(&rest, None) {
                    let total: f64 = c.iter().sum();
                    if best.is_none_or(|(_, b)| total < b) {
                        best = Some((leave, total));
                    }
                }
            }
            obs.remove(best.map_or(worst, |(i, _)| i));
            outliers += 1;
            start = None;
        }
    }
}

struct Search {
    assign: Vec<Option<usize>>,
    best: Option<(usize, f64, Fit)>,
    nodes: usize,
}

/// The inverse of a point covariance (upper triangle), `None` when it is not positive
/// definite or not finite.
fn information(c: &[f64; 6]) -> Option<Matrix3<f64>> {
    if !c.iter().all(|v| v.is_finite()) {
        return None;
    }
    let m = Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]);
    m.cholesky().map(|ch| ch.inverse())
}

fn v3(v: DVec3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

fn skew(v: DVec3) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Gauss–Newton on the weighted objective of the module doc. Returns the pose, the normal
/// matrix at it and each marker's `rᵢᵀ Σᵢ⁻¹ rᵢ`; `None` when the normal matrix is singular.
fn gauss_newton(
    obs: &[Obs],
    start: Option<(DQuat, DVec3)>,
) -> Option<(DQuat, DVec3, Matrix6<f64>, Vec<f64>)> {
    let (mut rotation, mut translation) = match start {
        Some(s) => s,
        None => weighted_kabsch(obs),
    };
    let mut normal = Matrix6::zeros();
    for iteration in 0..12 {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for o in obs {
            let rp = rotation * o.body;
            let r = v3(rp + translation - o.at);
            // J = [−[R p]×, I]; Jᵀ W J and Jᵀ W r by blocks.
            let s = skew(rp);
            let ws = o.info * s;
            let st_w = s.transpose() * o.info;
            h.fixed_view_mut::<3, 3>(0, 0)
                .add_assign(&(s.transpose() * ws));
            h.fixed_view_mut::<3, 3>(0, 3).add_assign(&(-st_w));
            h.fixed_view_mut::<3, 3>(3, 0).add_assign(&(-ws));
            h.fixed_view_mut::<3, 3>(3, 3).add_assign(&o.info);
            let wr = o.info * r;
            g.fixed_view_mut::<3, 1>(0, 0)
                .add_assign(&(-(s.transpose() * wr)));
            g.fixed_view_mut::<3, 1>(3, 0).add_assign(&wr);
        }
        normal = h;
        let step = h.cholesky()?.solve(&(-g));
        let theta = DVec3::new(step[0], step[1], step[2]);
        let tau = DVec3::new(step[3], step[4], step[5]);
        let turn = if theta.length_squared() > 0.0 {
            DQuat::from_scaled_axis(theta)
        } else {
            DQuat::IDENTITY
        };
        rotation = (turn * rotation).normalize();
        translation += tau;
        // 1e-9 rad and 1e-9 m: a thousandth of the noise of any real pose.
        if theta.length() < 1e-9 && tau.length() < 1e-9 || iteration == 11 {
            break;
        }
    }
    let chi2 = obs
        .iter()
        .map(|o| {
            let r = v3(rotation * o.body + translation - o.at);
            (r.transpose() * o.info * r)[0]
        })
        .collect();
    Some((rotation, translation, normal, chi2))
}

/// Weighted Kabsch: the proper rotation and translation minimising `Σ wᵢ |R pᵢ + t − xᵢ|²`
/// with `wᵢ = trace(Σᵢ⁻¹)`.
fn weighted_kabsch(obs: &[Obs]) -> (DQuat, DVec3) {
    let w: Vec<f64> = obs.iter().map(|o| o.info.trace()).collect();
    let total: f64 = w.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let cb = obs.iter().zip(&w).map(|(o, w)| o.body * *w).sum::<DVec3>() / total;
    let cx = obs.iter().zip(&w).map(|(o, w)| o.at * *w).sum::<DVec3>() / total;
    let src: Vec<DVec3> = obs.iter().map(|o| o.body - cb).collect();
    let dst: Vec<DVec3> = obs.iter().map(|o| o.at - cx).collect();
    let r = kabsch(&src, &dst, &w);
    (r, cx - r * cb)
}

/// The proper rotation `R` minimising `Σ wᵢ |R·srcᵢ − dstᵢ|²` (both sets centred).
pub(crate) fn kabsch(src: &[DVec3], dst: &[DVec3], w: &[f64]) -> DQuat {
    let mut h = Matrix3::<f64>::zeros();
    for ((s, d), w) in src.iter().zip(dst).zip(w) {
        h += v3(*s) * v3(*d).transpose() * *w;
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return DQuat::IDENTITY;
    };
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let m = DMat3::from_cols(
        DVec3::new(r[(0, 0)], r[(1, 0)], r[(2, 0)]),
        DVec3::new(r[(0, 1)], r[(1, 1)], r[(2, 1)]),
        DVec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]),
    );
    DQuat::from_mat3(&m).normalize()
}

/// The Cramér–Rao bound of a prop's pose: the inverse of the Fisher information
/// `F = Σᵢ Jᵢᵀ Σᵢ⁻¹ Jᵢ`, `Jᵢ = [−[R·pᵢ]×, I]`, at the true pose (`rotation`, `translation_m`:
/// `world_from_body`), over the markers given as (marker index, point covariance). The
/// rotation block is in the world frame (rad²), the translation block is the body origin's
/// (m²); `None` when fewer than 3 usable markers make `F` singular.
pub fn pose_crlb(
    def: &RigidBodyDef,
    rotation: DQuat,
    markers: &[(usize, [f64; 6])],
) -> Option<Matrix6<f64>> {
    let body = def.points();
    let mut f = Matrix6::<f64>::zeros();
    for (k, c) in markers {
        let p = *body.get(*k)?;
        let info = information(c)?;
        let s = skew(rotation * p);
        let mut j = nalgebra::Matrix3x6::<f64>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-s));
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        f += j.transpose() * info * j;
    }
    f.cholesky().map(|c| c.inverse())
}

/// The bound's blocks for the pivot frame: rotation (rad²) and pivot position (m²).
pub fn crlb_pivot_blocks(
    def: &RigidBodyDef,
    rotation: DQuat,
    bound: &Matrix6<f64>,
) -> (Matrix3<f64>, Matrix3<f64>) {
    pivot_blocks(bound, rotation * def.pivot())
}

/// The rotation angle between two rotations, radians.
pub fn rotation_error_rad(a: DQuat, b: DQuat) -> f64 {
    let d = (a * b.inverse()).normalize();
    2.0 * d.w.abs().min(1.0).acos()
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal, Uniform};

    use super::*;

    fn prop() -> RigidBodyDef {
        RigidBodyDef::new(
            "wand",
            ["A", "B", "C", "D", "E"].map(String::from).to_vec(),
            &[
                DVec3::new(0.0, 0.0, 0.0),
                DVec3::new(0.31, 0.0, 0.01),
                DVec3::new(0.06, 0.11, 0.0),
                DVec3::new(0.16, -0.04, 0.07),
                DVec3::new(0.22, 0.05, -0.05),
            ],
            0.004,
        )
        .expect("asymmetric")
    }

    /// A frame: the prop at a pose with anisotropic noise of known covariance, among
    /// `clutter` random points.
    fn frame(
        def: &RigidBodyDef,
        rotation: DQuat,
        translation: DVec3,
        clutter: usize,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<DVec3>, Vec<[f64; 6]>) {
        let sd = [0.0002, 0.0003, 0.0006];
        let cov = [sd[0] * sd[0], 0.0, 0.0, sd[1] * sd[1], 0.0, sd[2] * sd[2]];
        let unit = Normal::new(0.0, 1.0).expect("normal");
        let mut pos = Vec::new();
        let mut covs = Vec::new();
        let box_m = Uniform::new(-1.0, 1.0);
        for _ in 0..clutter {
            pos.push(DVec3::new(
                box_m.sample(rng),
                box_m.sample(rng),
                box_m.sample(rng) + 1.0,
            ));
            covs.push(cov);
        }
        for p in def.points() {
            let n = DVec3::new(
                unit.sample(rng) * sd[0],
                unit.sample(rng) * sd[1],
                unit.sample(rng) * sd[2],
            );
            pos.push(rotation * p + translation + n);
            covs.push(cov);
        }
        // Interleave so the prop is not at the end.
        pos.rotate_left(clutter / 2);
        covs.rotate_left(clutter / 2);
        (pos, covs)
    }

    #[test]
    fn normal_matrix_is_the_finite_difference_curvature_of_the_cost() {
        let def = prop();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let r = DQuat::from_rotation_y(0.3);
        let t = DVec3::new(0.1, 0.2, 1.0);
        let (pos, cov) = frame(&def, r, t, 0, &mut rng);
        let obs: Vec<Obs> = (0..5)
            .map(|k| Obs {
                marker: k,
                point: k,
                body: def.points()[k],
                at: pos[k],
                info: information(&cov[k]).expect("pd"),
            })
            .collect();
        let (rot, tr, h, _) = gauss_newton(&obs, None).expect("fits");
        let cost = |theta: DVec3, tau: DVec3| -> f64 {
            obs.iter()
                .map(|o| {
                    let rr = DQuat::from_scaled_axis(theta) * rot;
                    let res = v3(rr * o.body + tr + tau - o.at);
                    (res.transpose() * o.info * res)[0]
                })
                .sum()
        };
        let c0 = cost(DVec3::ZERO, DVec3::ZERO);
        for k in 0..6 {
            let h_step = if k < 3 { 1e-4 } else { 1e-5 };
            let mut d = [0.0; 6];
            d[k] = h_step;
            let (a, b) = (DVec3::new(d[0], d[1], d[2]), DVec3::new(d[3], d[4], d[5]));
            let plus = cost(a, b);
            let minus = cost(-a, -b);
            // At the optimum the cost rises both ways, and its curvature is 2 H_kk.
            assert!(
                plus >= c0 && minus >= c0,
                "direction {k} is not at a minimum"
            );
            let fd = (plus + minus - 2.0 * c0) / (h_step * h_step);
            let rel = (fd - 2.0 * h[(k, k)]).abs() / (2.0 * h[(k, k)]);
            // Gauss–Newton leaves out the residuals' own curvature: small at noise level.
            assert!(
                rel < 1e-2,
                "direction {k}: fd {fd} vs 2H {}",
                2.0 * h[(k, k)]
            );
        }
    }

    #[test]
    fn finds_the_pattern_among_clutter_and_meets_the_bound() {
        let def = prop();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut rot2, mut pos2, mut rb, mut pb) = (0.0, 0.0, 0.0, 0.0);
        let frames = 2000;
        for f in 0..frames {
            let mut tracker = RigidTracker::new(def.clone(), RigidConfig::default()).expect("ok");
            let r = DQuat::from_scaled_axis(DVec3::new(0.3, -1.1, 2.0) * (f as f64 * 1e-3));
            let t = DVec3::new(0.2, -0.4, 1.1);
            let (pos, cov) = frame(&def, r, t, 40, &mut rng);
            let pose = tracker.push(f, &pos, &cov, &[]).expect("found");
            assert_eq!(pose.markers_used(), 5);
            rot2 += rotation_error_rad(pose.rotation, r).powi(2);
            pos2 += pose.translation_m.distance_squared(t);
            let used: Vec<(usize, [f64; 6])> = pose
                .point_of_marker
                .iter()
                .enumerate()
                .filter_map(|(k, j)| j.map(|j| (k, cov[j])))
                .collect();
            let b = pose_crlb(&def, r, &used).expect("bound");
            rb += b[(0, 0)] + b[(1, 1)] + b[(2, 2)];
            pb += b[(3, 3)] + b[(4, 4)] + b[(5, 5)];
            // The reported covariance is the bound evaluated at the estimate.
            let rel = (pose.covariance[(0, 0)] - b[(0, 0)]).abs() / b[(0, 0)];
            assert!(rel < 0.05, "covariance vs bound {rel}");
        }
        let rot_ratio = (rot2 / rb).sqrt();
        let pos_ratio = (pos2 / pb).sqrt();
        assert!(
            (0.9..1.1).contains(&rot_ratio) && (0.9..1.1).contains(&pos_ratio),
            "rotation {rot_ratio}, position {pos_ratio}"
        );
    }

    #[test]
    fn survives_a_missing_marker_and_an_outlier() {
        let def = prop();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let r = DQuat::from_rotation_x(0.4);
        let t = DVec3::new(0.0, 0.5, 1.0);
        let (clean, cov) = frame(&def, r, t, 30, &mut rng);
        let mut pos = clean.clone();
        let n = pos.len();
        // Markers are the last five after the rotation: find marker 1 and 3 by position.
        let world: Vec<DVec3> = def.points().iter().map(|p| r * *p + t).collect();
        let idx = |m: usize| {
            (0..n)
                .min_by(|&a, &b| {
                    pos[a]
                        .distance(world[m])
                        .total_cmp(&pos[b].distance(world[m]))
                })
                .expect("points")
        };
        let (i1, i3) = (idx(1), idx(3));
        pos[i1] = DVec3::splat(50.0); // missing (far away)
        pos[i3] += DVec3::new(0.003, 0.0, 0.0); // 3 mm off: within the distance tolerance
                                                // Found from scratch it needs 4 markers: not with one missing and one off.
        let mut fresh = RigidTracker::new(def.clone(), RigidConfig::default()).expect("ok");
        assert!(fresh.push(0, &pos, &cov, &[]).is_none());
        // Tracked on, 3 are enough.
        let mut tracker = RigidTracker::new(def.clone(), RigidConfig::default()).expect("ok");
        let first = tracker.push(0, &clean, &cov, &[]).expect("found");
        assert!(first.searched && first.markers_used() == 5);
        let pose = tracker.push(1, &pos, &cov, &[]).expect("tracked");
        assert!(!pose.searched);
        assert_eq!(pose.point_of_marker[1], None);
        assert_eq!(pose.point_of_marker[3], None, "the outlier is dropped");
        assert_eq!(pose.markers_used(), 3);
        assert!(rotation_error_rad(pose.rotation, r) < 0.01);
        // With the outlier back in place it is taken again.
        let pose2 = tracker.push(2, &clean, &cov, &[]).expect("tracked");
        assert!(!pose2.searched && pose2.markers_used() == 5);
    }

    #[test]
    fn a_mirror_image_is_not_taken_for_the_prop() {
        let def = prop();
        let mirrored: Vec<DVec3> = def
            .points()
            .iter()
            .map(|p| DVec3::new(p.x, p.y, -p.z) + DVec3::new(0.0, 0.0, 1.0))
            .collect();
        let cov = vec![[1e-8, 0.0, 0.0, 1e-8, 0.0, 1e-8]; mirrored.len()];
        let mut tracker = RigidTracker::new(def, RigidConfig::default()).expect("ok");
        let pose = tracker.push(0, &mirrored, &cov, &[]);
        // Three of the markers of a mirror image can still fit by a rotation (any three
        // points are congruent to their mirror image); never all five.
        assert!(
            pose.as_ref().is_none_or(|p| p.markers_used() <= 3),
            "{pose:?}"
        );
    }

    #[test]
    fn nan_points_and_bad_covariances_are_skipped() {
        let def = prop();
        let pts: Vec<DVec3> = def.points();
        let mut pos = pts.clone();
        pos.push(DVec3::NAN);
        let mut cov = vec![[1e-8, 0.0, 0.0, 1e-8, 0.0, 1e-8]; pos.len()];
        cov[0] = [f64::NAN; 6];
        let mut tracker = RigidTracker::new(def, RigidConfig::default()).expect("ok");
        let pose = tracker.push(0, &pos, &cov, &[]).expect("four good markers");
        assert_eq!(pose.markers_used(), 4);
        assert!(pose.translation_m.is_finite());
    }
}
