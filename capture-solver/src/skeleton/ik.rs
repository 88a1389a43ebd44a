//! Per-frame inverse kinematics: the skeleton's coordinates that best explain a frame of
//! labelled markers.
//!
//! Objective, per frame, over the coordinates `q`:
//!
//! ```text
//! C(q) = Σ_m w_m ‖p_m(q) − y_m‖² + s ‖q − q_prev‖² + Σ_c w_c (q_c − v_c)²
//! ```
//!
//! over the markers `m` measured in the frame (missing markers drop out), with `w_m` the
//! marker's weight in the skeleton times [`IkConfig::filled_weight`] for gap-filled samples,
//! `p_m(q)` the model marker (forward kinematics), `y_m` the measurement and `s` the optional
//! temporal smoothness weight towards the previous frame's solution, and `w_c (q_c − v_c)²`
//! the coordinate tasks ([`IkConfig::coordinate_tasks`], OpenSim's `IKCoordinateTask`).
//! Minimised subject to the joint limits `l ≤ q ≤ u` by an active-set (projected)
//! Levenberg–Marquardt with the analytic Jacobian: a coordinate at a bound whose gradient
//! pushes outwards is held for the iteration and the damped Gauss–Newton system is solved
//! over the others, so a bound never truncates the step of the coordinates coupled to it
//! (which is what makes a merely projected step stall); the step is then projected onto the
//! bounds, and convergence is judged on the projected gradient.
//!
//! Start: the previous frame's solution (warm start) or, for the first frame of a chunk and
//! whenever the warm-started fit is poor compared with the residual the take has shown so
//! far ([`IkConfig::cold_restart_ratio`]), a cold start that places each segment by a rigid
//! fit of its markers (Kabsch for the root, a Wahba rotation about the known joint centre for
//! the others, parents first), which does not fall into flipped limbs.
//!
//! Failure is data: every frame returns its estimate and a [`FrameReport`] (termination,
//! iterations, cost, residuals). A frame with too few markers keeps its start.

use glam::{DAffine3, DMat3, DQuat, DVec3};
use nalgebra::Matrix3;
use rayon::prelude::*;

use super::model::{quat_from_rotvec, rotvec_from_quat, Kinematics, Twist};
use super::{JointKind, JointModel, Skeleton};
use crate::progress::{NoProgress, Progress};

/// Labelled marker positions over a take, in the skeleton's marker order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MarkerTake {
    /// Number of markers per frame (the skeleton's marker count).
    pub marker_count: usize,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Positions, frames × markers, metres, world; `None` when missing.
    pub positions_m: Vec<Option<DVec3>>,
    /// Whether a sample was gap-filled rather than measured (same layout).
    pub filled: Vec<bool>,
}

impl MarkerTake {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.positions_m
            .len()
            .checked_div(self.marker_count)
            .unwrap_or(0)
    }

    /// The samples of one frame (empty when out of range).
    pub fn frame(&self, f: usize) -> (&[Option<DVec3>], &[bool]) {
        let n = self.marker_count;
        (
            self.positions_m.get(f * n..(f + 1) * n).unwrap_or(&[]),
            self.filled.get(f * n..(f + 1) * n).unwrap_or(&[]),
        )
    }

    /// A take of measured (not filled) samples.
    pub fn measured(marker_count: usize, rate_hz: f64, positions_m: Vec<Option<DVec3>>) -> Self {
        let filled = vec![false; positions_m.len()];
        Self {
            marker_count,
            rate_hz,
            positions_m,
            filled,
        }
    }
}

/// IK settings.
#[derive(Debug, Clone, PartialEq)]
pub struct IkConfig {
    /// Most Levenberg–Marquardt iterations per frame.
    pub max_iterations: usize,
    /// Weight factor of gap-filled samples (measured ones have 1).
    pub filled_weight: f64,
    /// Smoothness weight `s` (per rad² or m² of coordinate change, against m² of marker
    /// residual); 0 disables the term.
    pub smoothness_weight: f64,
    /// Converged when the step is below this (max-norm, rad or m).
    pub step_tolerance: f64,
    /// Converged when the gradient is below this (max-norm).
    pub gradient_tolerance: f64,
    /// Converged when an accepted step lowers the cost by less than this fraction.
    pub cost_tolerance: f64,
    /// Fewest markers for a solve.
    pub min_markers: usize,
    /// Frames per independently solved chunk (the unit of parallelism; each chunk starts
    /// cold).
    pub chunk_frames: usize,
    /// A warm-started frame that stops at the iteration cap, or whose marker RMS exceeds
    /// `cold_restart_ratio × expected + cold_restart_rms_m`, is solved again from a cold start
    /// (the better of the two is kept), metres; `expected` is the previous frame's RMS (0 for
    /// the first frame), so a model that leaves a large residual everywhere (a
    /// musculoskeletal model's soft-tissue offsets) does not restart on every frame.
    pub cold_restart_rms_m: f64,
    /// See [`IkConfig::cold_restart_rms_m`].
    pub cold_restart_ratio: f64,
    /// Coordinate tasks: `weight × (q[coordinate] − value)²` added to the objective.
    pub coordinate_tasks: Vec<CoordinateTarget>,
    /// Cold-start every frame (no warm start).
    pub always_cold: bool,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            filled_weight: 0.2,
            smoothness_weight: 0.0,
            step_tolerance: 1e-10,
            gradient_tolerance: 1e-14,
            cost_tolerance: 1e-10,
            min_markers: 3,
            chunk_frames: 120,
            cold_restart_rms_m: 0.005,
            cold_restart_ratio: 1.25,
            coordinate_tasks: Vec::new(),
            always_cold: false,
        }
    }
}

/// A coordinate task: hold a coordinate near a value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoordinateTarget {
    /// Index in the skeleton's coordinate vector.
    pub coordinate: usize,
    /// Weight (per rad² or m², against m² of weighted marker residual).
    pub weight: f64,
    /// Target value, radians or metres.
    pub value: f64,
}

/// Why a frame's iterations stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The step fell below the tolerance.
    StepTolerance,
    /// The gradient fell below the tolerance.
    GradientTolerance,
    /// An accepted step lowered the cost by less than the tolerance.
    CostTolerance,
    /// No step lowered the cost any more (at the numerical floor).
    NoImprovement,
    /// The iteration limit was reached.
    MaxIterations,
    /// Fewer markers than [`IkConfig::min_markers`]; the start is returned.
    TooFewMarkers,
}

/// Outcome of one frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameReport {
    /// Frame index in the take.
    pub frame: usize,
    /// Markers used.
    pub markers_used: usize,
    /// RMS marker residual ‖p_m − y_m‖ over the used markers, metres.
    pub rms_m: Option<f64>,
    /// Largest marker residual, metres.
    pub max_m: Option<f64>,
    /// Index of the marker with the largest residual.
    pub worst_marker: Option<usize>,
    /// Levenberg–Marquardt iterations.
    pub iterations: usize,
    /// Why it stopped.
    pub termination: Termination,
    /// Final value of the objective.
    pub final_cost: f64,
    /// Whether the frame was started cold.
    pub cold_start: bool,
}

/// A solved take: coordinates per frame and the per-frame reports.
#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonTake {
    /// Coordinates per frame (`dof_count`).
    pub dof_count: usize,
    /// Frames × coordinates.
    pub coordinates: Vec<f64>,
    /// One report per frame.
    pub reports: Vec<FrameReport>,
}

impl SkeletonTake {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.reports.len()
    }

    /// Coordinates of one frame (empty when out of range).
    pub fn frame(&self, f: usize) -> &[f64] {
        let n = self.dof_count;
        self.coordinates.get(f * n..(f + 1) * n).unwrap_or(&[])
    }

    /// RMS and maximum marker residual over every used sample, metres.
    pub fn marker_rms_max_m(&self) -> (Option<f64>, Option<f64>) {
        let (mut sum2, mut count, mut max) = (0.0, 0usize, None::<f64>);
        for r in &self.reports {
            if let Some(rms) = r.rms_m {
                sum2 += rms * rms * r.markers_used as f64;
                count += r.markers_used;
            }
            if let Some(m) = r.max_m {
                max = Some(max.map_or(m, |x| x.max(m)));
            }
        }
        ((count > 0).then(|| (sum2 / count as f64).sqrt()), max)
    }
}

/// Reusable per-thread solver state.
pub struct Solver<'a> {
    skeleton: &'a Skeleton,
    config: &'a IkConfig,
    /// Per marker: the coordinates that move it (those of its segment and its ancestors).
    chains: Vec<Vec<usize>>,
    kin: Kinematics,
    world: Vec<DAffine3>,
    h: Vec<f64>,
    g: Vec<f64>,
    a: Vec<f64>,
    step: Vec<f64>,
    jrow: Vec<DVec3>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    free: Vec<usize>,
    rhs: Vec<f64>,
}

impl<'a> Solver<'a> {
    /// A solver for a skeleton.
    pub fn new(skeleton: &'a Skeleton, config: &'a IkConfig) -> Self {
        let owners = skeleton.dof_owners();
        let chains = skeleton
            .markers
            .iter()
            .map(|m| {
                (0..skeleton.dof_count())
                    .filter(|&k| {
                        owners
                            .get(k)
                            .is_some_and(|&(s, _)| skeleton.is_ancestor_or_self(s, m.segment))
                    })
                    .collect()
            })
            .collect();
        let n = skeleton.dof_count();
        let mut lower = vec![f64::NEG_INFINITY; n];
        let mut upper = vec![f64::INFINITY; n];
        for seg in &skeleton.segments {
            for (k, l) in seg.joint.limits.iter().enumerate() {
                if let (Some(lo), Some(hi)) = (
                    lower.get_mut(seg.dof_start + k),
                    upper.get_mut(seg.dof_start + k),
                ) {
                    *lo = l.min;
                    *hi = l.max;
                }
            }
        }
        Self {
            skeleton,
            config,
            chains,
            lower,
            upper,
            free: Vec::with_capacity(n),
            rhs: vec![0.0; n],
            kin: Kinematics::default(),
            world: Vec::new(),
            h: vec![0.0; n * n],
            g: vec![0.0; n],
            a: vec![0.0; n * n],
            step: vec![0.0; n],
            jrow: Vec::new(),
        }
    }

    fn weights(&self, positions: &[Option<DVec3>], filled: &[bool]) -> Vec<Option<(DVec3, f64)>> {
        self.skeleton
            .markers
            .iter()
            .enumerate()
            .map(|(m, mk)| {
                let y = positions.get(m).copied().flatten()?;
                let f = if filled.get(m).copied().unwrap_or(false) {
                    self.config.filled_weight
                } else {
                    1.0
                };
                Some((y, mk.weight * f))
            })
            .collect()
    }

    fn cost(&mut self, q: &[f64], obs: &[Option<(DVec3, f64)>], prior: Option<&[f64]>) -> f64 {
        self.skeleton.forward(q, &mut self.world);
        let mut c = 0.0;
        for (mk, o) in self.skeleton.markers.iter().zip(obs) {
            if let (Some((y, w)), Some(ws)) = (o, self.world.get(mk.segment)) {
                c += w * (ws.transform_point3(mk.segment_from_marker_m) - *y).length_squared();
            }
        }
        c + self.prior_cost(q, prior)
    }

    fn prior_cost(&self, q: &[f64], prior: Option<&[f64]>) -> f64 {
        let s = self.config.smoothness_weight;
        let smooth = match prior {
            Some(p) if s > 0.0 => s * q.iter().zip(p).map(|(a, b)| (a - b).powi(2)).sum::<f64>(),
            _ => 0.0,
        };
        smooth
            + self
                .config
                .coordinate_tasks
                .iter()
                .filter_map(|t| {
                    q.get(t.coordinate)
                        .map(|v| t.weight * (v - t.value).powi(2))
                })
                .sum::<f64>()
    }

    /// Builds `H = Jᵀ W J (+ s I)` and `g = Jᵀ W r (+ s (q − prior))` at `q`. `self.world`
    /// must hold `forward(q)`: [`Solver::refine`] calls it right after the cost at `q`.
    fn linearise(&mut self, q: &[f64], obs: &[Option<(DVec3, f64)>], prior: Option<&[f64]>) {
        let n = self.skeleton.dof_count();
        self.kin.world_from_segment.clone_from(&self.world);
        self.kin.update_twists(self.skeleton, q);
        self.h.iter_mut().for_each(|x| *x = 0.0);
        self.g.iter_mut().for_each(|x| *x = 0.0);
        for (m, mk) in self.skeleton.markers.iter().enumerate() {
            let (Some(Some((y, w))), Some(ws), Some(chain)) = (
                obs.get(m),
                self.kin.world_from_segment.get(mk.segment),
                self.chains.get(m),
            ) else {
                continue;
            };
            let p = ws.transform_point3(mk.segment_from_marker_m);
            let r = p - *y;
            self.jrow.clear();
            for &k in chain {
                let t = self.kin.twists.get(k).copied().unwrap_or(Twist::default());
                self.jrow.push(t.omega.cross(p) + t.v);
            }
            for (ia, &ka) in chain.iter().enumerate() {
                let ja = self.jrow[ia];
                self.g[ka] += w * ja.dot(r);
                let row = ka * n;
                for (ib, &kb) in chain.iter().enumerate().take(ia + 1) {
                    self.h[row + kb] += w * ja.dot(self.jrow[ib]);
                }
            }
        }
        // Mirror the lower triangle.
        for i in 0..n {
            for j in 0..i {
                self.h[j * n + i] = self.h[i * n + j];
            }
        }
        let s = self.config.smoothness_weight;
        if let (Some(p), true) = (prior, s > 0.0) {
            for (k, (qk, pk)) in q.iter().zip(p).enumerate().take(n) {
                self.h[k * n + k] += s;
                self.g[k] += s * (qk - pk);
            }
        }
        for t in &self.config.coordinate_tasks {
            if let (Some(qk), true) = (q.get(t.coordinate), t.coordinate < n) {
                self.h[t.coordinate * n + t.coordinate] += t.weight;
                self.g[t.coordinate] += t.weight * (qk - t.value);
            }
        }
    }

    /// Active-set Levenberg–Marquardt from `q` (updated in place, first projected onto the
    /// limits). Returns the report fields.
    fn refine(
        &mut self,
        q: &mut [f64],
        obs: &[Option<(DVec3, f64)>],
        prior: Option<&[f64]>,
    ) -> (usize, Termination, f64) {
        let n = self.skeleton.dof_count();
        self.skeleton.clamp_to_limits(q);
        let mut cost = self.cost(q, obs, prior);
        let mut lambda = 1e-6;
        let mut trial = q.to_vec();
        for it in 0..self.config.max_iterations {
            self.linearise(q, obs, prior);
            // Held this iteration: fixed coordinates, and those at a bound that the gradient
            // pushes outwards (−g points out of the box).
            self.free.clear();
            for (k, &qk) in q.iter().enumerate().take(n) {
                let (lo, hi, gk) = (self.lower[k], self.upper[k], self.g[k]);
                let held = lo >= hi || (qk <= lo && gk > 0.0) || (qk >= hi && gk < 0.0);
                if !held {
                    self.free.push(k);
                }
            }
            let m = self.free.len();
            let gmax = self
                .free
                .iter()
                .fold(0.0_f64, |a, &k| a.max(self.g[k].abs()));
            if m == 0 || gmax < self.config.gradient_tolerance {
                return (it, Termination::GradientTolerance, cost);
            }
            let dmax = self
                .free
                .iter()
                .fold(0.0_f64, |a, &k| a.max(self.h[k * n + k]));
            let mut improved = false;
            for _ in 0..12 {
                for (ia, &ka) in self.free.iter().enumerate() {
                    for (ib, &kb) in self.free.iter().enumerate() {
                        self.a[ia * m + ib] = self.h[ka * n + kb];
                    }
                    let d = self.h[ka * n + ka];
                    self.a[ia * m + ia] = d + lambda * d + 1e-12 * dmax + 1e-15;
                    self.rhs[ia] = -self.g[ka];
                }
                if !cholesky_solve(&mut self.a, &mut self.rhs, m) {
                    lambda *= 10.0;
                    continue;
                }
                self.step.iter_mut().for_each(|x| *x = 0.0);
                for (ia, &ka) in self.free.iter().enumerate() {
                    self.step[ka] = self.rhs[ia];
                }
                let step_max = self.step.iter().fold(0.0_f64, |a, b| a.max(b.abs()));
                if step_max < self.config.step_tolerance {
                    return (it + 1, Termination::StepTolerance, cost);
                }
                for k in 0..n {
                    trial[k] = q[k] + self.step[k];
                }
                self.skeleton.clamp_to_limits(&mut trial);
                let new_cost = self.cost(&trial, obs, prior);
                if new_cost <= cost {
                    let moved = q
                        .iter()
                        .zip(&trial)
                        .fold(0.0_f64, |a, (x, y)| a.max((x - y).abs()));
                    q.copy_from_slice(&trial);
                    let small = new_cost >= cost * (1.0 - self.config.cost_tolerance);
                    cost = new_cost;
                    lambda = (lambda / 10.0).max(1e-12);
                    if moved < self.config.step_tolerance {
                        return (it + 1, Termination::StepTolerance, cost);
                    }
                    improved = true;
                    if small {
                        return (it + 1, Termination::CostTolerance, cost);
                    }
                    break;
                }
                // A tiny Gauss–Newton step that does not lower the cost is rounding noise at
                // the minimum, not a reason to damp.
                if step_max < 1e-7 && lambda < 1e-3 {
                    return (it + 1, Termination::NoImprovement, cost);
                }
                lambda *= 10.0;
            }
            if !improved {
                return (it + 1, Termination::NoImprovement, cost);
            }
        }
        (self.config.max_iterations, Termination::MaxIterations, cost)
    }

    /// The cold start: each segment placed by a rigid fit of its markers, parents first.
    pub fn cold_start(&mut self, positions: &[Option<DVec3>], filled: &[bool]) -> Vec<f64> {
        let sk = self.skeleton;
        let obs = self.weights(positions, filled);
        let mut q = vec![0.0; sk.dof_count()];
        for (s, seg) in sk.segments.iter().enumerate() {
            if seg.joint.dof_count() == 0 || matches!(seg.joint.kind, JointKind::Slider { .. }) {
                continue;
            }
            // A joint with a translational coordinate (OpenSim's pelvis) is placed like a
            // root: by a rigid fit of rotation and translation.
            let spatial = match &seg.joint.kind {
                JointKind::Spatial(j) => Some(j),
                _ => None,
            };
            let floating = seg.parent.is_none()
                || spatial.is_some_and(|j| j.coordinates.iter().any(|c| !c.rotational));
            sk.forward(&q, &mut self.world);
            let world_from_parent = seg
                .parent
                .and_then(|p| self.world.get(p).copied())
                .unwrap_or(DAffine3::IDENTITY);
            // The segment's frame with its own (and its descendants') coordinates at zero.
            let Some(world_from_seg0) = self.world.get(s).copied() else {
                continue;
            };
            let seg0_from_world = world_from_seg0.inverse();
            let mut pairs: Vec<(DVec3, DVec3, f64)> = Vec::new();
            let need = if floating { 3 } else { 2 };
            for depth in 0..2 {
                for (m, mk) in sk.markers.iter().enumerate() {
                    let own = mk.segment == s;
                    let below = !own && sk.is_ancestor_or_self(s, mk.segment);
                    if (depth == 0 && !own) || (depth == 1 && !below) {
                        continue;
                    }
                    if let (Some(Some((y, w))), Some(ws)) = (obs.get(m), self.world.get(mk.segment))
                    {
                        let x = seg0_from_world
                            .transform_point3(ws.transform_point3(mk.segment_from_marker_m));
                        pairs.push((x, *y, *w));
                    }
                }
                if pairs.len() >= need {
                    break;
                }
            }
            if pairs.is_empty() {
                continue;
            }
            let current: Vec<f64> = sk.segment_coordinates(s, &q).to_vec();
            let coords = if let (true, Some(j)) = (floating, spatial) {
                let Some((rotation, translation)) = kabsch(&pairs) else {
                    continue;
                };
                // The fit is world_from_segment (the points are in the segment frame).
                let target = world_from_parent.inverse()
                    * DAffine3::from_rotation_translation(rotation, translation);
                j.coordinates_fitting(target, &current, true)
            } else if floating {
                let Some((rotation, translation)) = kabsch(&pairs) else {
                    continue;
                };
                // world_from_seg = T(offset + t) R; the fit gives world_from_seg0⁻¹-relative
                // points, and seg0 is the parent frame moved by the offset only.
                let parent_rot = DQuat::from_mat3(&world_from_parent.matrix3);
                let local_rot = parent_rot.inverse() * rotation;
                let local_t =
                    world_from_parent.inverse().transform_point3(translation) - seg.joint.offset_m;
                let mut c = seg.joint.kind.coordinates_from_rotation(local_rot);
                if matches!(seg.joint.kind, JointKind::Free) {
                    // The points are in the segment frame, so the fit is world_from_segment.
                    c[0] = local_t.x;
                    c[1] = local_t.y;
                    c[2] = local_t.z;
                }
                c
            } else {
                // In the parent frame, so that a single marker gives the smallest local turn.
                let center: DVec3 = world_from_seg0.translation;
                let parent_from_world = DQuat::from_mat3(&world_from_parent.matrix3).inverse();
                let rel: Vec<(DVec3, DVec3, f64)> = pairs
                    .iter()
                    .map(|&(x, y, w)| (x, parent_from_world * (y - center), w))
                    .collect();
                let rotation = wahba(&rel);
                match spatial {
                    Some(j) => j.coordinates_fitting(
                        DAffine3::from_rotation_translation(rotation, DVec3::ZERO),
                        &current,
                        false,
                    ),
                    None => seg.joint.kind.coordinates_from_rotation(rotation),
                }
            };
            for (k, v) in coords.into_iter().enumerate() {
                if let Some(slot) = q.get_mut(seg.dof_start + k) {
                    *slot = v;
                }
            }
            sk.clamp_to_limits(&mut q);
        }
        q
    }

    /// Solves one frame from `start` (or cold when `None`); `prior` feeds the smoothness term.
    /// The cold-restart test expects no residual (see [`Solver::solve_frame_expecting`]).
    pub fn solve_frame(
        &mut self,
        frame: usize,
        positions: &[Option<DVec3>],
        filled: &[bool],
        start: Option<&[f64]>,
    ) -> (Vec<f64>, FrameReport) {
        self.solve_frame_expecting(frame, positions, filled, start, None)
    }

    /// [`Solver::solve_frame`] with the marker RMS the frame is expected to leave (the
    /// previous frame's) for the cold-restart test of [`IkConfig::cold_restart_rms_m`].
    pub fn solve_frame_expecting(
        &mut self,
        frame: usize,
        positions: &[Option<DVec3>],
        filled: &[bool],
        start: Option<&[f64]>,
        expected_rms_m: Option<f64>,
    ) -> (Vec<f64>, FrameReport) {
        let obs = self.weights(positions, filled);
        let used = obs.iter().filter(|o| o.is_some()).count();
        let cold = start.is_none() || self.config.always_cold;
        let mut q = match start {
            Some(s) if !self.config.always_cold => s.to_vec(),
            _ => self.cold_start(positions, filled),
        };
        if used < self.config.min_markers.max(1) {
            let cost = self.cost(&q, &obs, None);
            let report = self.report(frame, &q, &obs, 0, Termination::TooFewMarkers, cost, cold);
            return (q, report);
        }
        let prior = if cold { None } else { start };
        let (mut iterations, mut termination, mut cost) = self.refine(&mut q, &obs, prior);
        let mut report = self.report(frame, &q, &obs, iterations, termination, cost, cold);
        let threshold = self.config.cold_restart_ratio * expected_rms_m.unwrap_or(0.0)
            + self.config.cold_restart_rms_m;
        let poor = report.rms_m.is_some_and(|r| r > threshold)
            || termination == Termination::MaxIterations;
        if !cold && poor {
            let mut q2 = self.cold_start(positions, filled);
            let (it2, term2, cost2) = self.refine(&mut q2, &obs, None);
            let cost2_with_prior = cost2 + self.prior_cost(&q2, prior);
            if cost2_with_prior < cost {
                q = q2;
                iterations += it2;
                termination = term2;
                cost = cost2_with_prior;
                report = self.report(frame, &q, &obs, iterations, termination, cost, true);
            }
        }
        canonicalise(self.skeleton, &mut q, start);
        (q, report)
    }

    #[allow(clippy::too_many_arguments)]
    fn report(
        &mut self,
        frame: usize,
        q: &[f64],
        obs: &[Option<(DVec3, f64)>],
        iterations: usize,
        termination: Termination,
        final_cost: f64,
        cold_start: bool,
    ) -> FrameReport {
        self.skeleton.forward(q, &mut self.world);
        let (mut sum2, mut used, mut worst) = (0.0, 0usize, None::<(usize, f64)>);
        for (m, mk) in self.skeleton.markers.iter().enumerate() {
            if let (Some(Some((y, _))), Some(ws)) = (obs.get(m), self.world.get(mk.segment)) {
                let d = (ws.transform_point3(mk.segment_from_marker_m) - *y).length();
                sum2 += d * d;
                used += 1;
                if worst.is_none_or(|(_, w)| d > w) {
                    worst = Some((m, d));
                }
            }
        }
        FrameReport {
            frame,
            markers_used: used,
            rms_m: (used > 0).then(|| (sum2 / used as f64).sqrt()),
            max_m: worst.map(|w| w.1),
            worst_marker: worst.map(|w| w.0),
            iterations,
            termination,
            final_cost,
            cold_start,
        }
    }
}

/// Rotation vectors of ball and free joints re-expressed with angle ≤ π (the same rotation).
/// Spatial joints' coordinates become the equivalent ones (same transform) nearest the
/// frame's start (the previous frame), so that a solve does not hop between Euler branches.
fn canonicalise(skeleton: &Skeleton, q: &mut [f64], reference: Option<&[f64]>) {
    for s in &skeleton.segments {
        if let JointKind::Spatial(j) = &s.joint.kind {
            let range = s.dof_start..s.dof_start + j.dof_count();
            let near: Vec<f64> = reference
                .and_then(|r| r.get(range.clone()))
                .map_or_else(|| vec![0.0; range.len()], <[f64]>::to_vec);
            if let Some(v) = q.get_mut(range) {
                j.nearest_equivalent(v, &near);
            }
            continue;
        }
        let start = match s.joint.kind {
            JointKind::Ball => s.dof_start,
            JointKind::Free => s.dof_start + 3,
            _ => continue,
        };
        if let Some(r) = q.get_mut(start..start + 3) {
            let v = DVec3::new(r[0], r[1], r[2]);
            if v.length() > std::f64::consts::PI {
                let c = rotvec_from_quat(quat_from_rotvec(v));
                r.copy_from_slice(&c.to_array());
            }
        }
    }
}

/// In-place Cholesky solve of `A x = b` (A symmetric positive definite, row-major n × n,
/// lower triangle used); `false` when A is not positive definite.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    if a.len() < n * n || b.len() < n {
        return false;
    }
    // Reciprocal diagonal of L, kept aside so that the inner loops multiply.
    let mut inv = [0.0_f64; 64];
    let mut inv_heap = Vec::new();
    let inv: &mut [f64] = if n <= 64 {
        &mut inv[..n]
    } else {
        inv_heap.resize(n, 0.0);
        &mut inv_heap
    };
    for j in 0..n {
        let (done, rest) = a.split_at_mut(j * n);
        let row_j = &mut rest[..n];
        for k in 0..j {
            let row_k = &done[k * n..k * n + k];
            let s: f64 = row_k.iter().zip(&row_j[..k]).map(|(x, y)| x * y).sum();
            row_j[k] = (row_j[k] - s) * inv[k];
        }
        let d = row_j[j] - row_j[..j].iter().map(|x| x * x).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        row_j[j] = d.sqrt();
        inv[j] = 1.0 / row_j[j];
    }
    for i in 0..n {
        let row = &a[i * n..i * n + i];
        let s: f64 = row.iter().zip(&b[..i]).map(|(x, y)| x * y).sum();
        b[i] = (b[i] - s) * inv[i];
    }
    // Lᵀ x = y by columns: once x_i is known, remove its share from the rows above.
    for i in (0..n).rev() {
        b[i] *= inv[i];
        let xi = b[i];
        let row = &a[i * n..i * n + i];
        for (bk, l) in b[..i].iter_mut().zip(row) {
            *bk -= l * xi;
        }
    }
    true
}

/// Weighted Wahba problem: the rotation `R` minimising `Σ w ‖R x − y‖²` (SVD, Markley 1988).
/// One pair gives the shortest arc; no pair gives the identity.
pub fn wahba(pairs: &[(DVec3, DVec3, f64)]) -> DQuat {
    match pairs {
        [] => DQuat::IDENTITY,
        [(x, y, _)] => match (x.try_normalize(), y.try_normalize()) {
            (Some(a), Some(b)) => DQuat::from_rotation_arc(a, b),
            _ => DQuat::IDENTITY,
        },
        _ => {
            let mut b = Matrix3::<f64>::zeros();
            for (x, y, w) in pairs {
                let yv = nalgebra::Vector3::new(y.x, y.y, y.z);
                let xv = nalgebra::Vector3::new(x.x, x.y, x.z);
                b += yv * xv.transpose() * *w;
            }
            let svd = b.svd(true, true);
            let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
                return DQuat::IDENTITY;
            };
            let d = (u * vt).determinant().signum();
            let r = u * Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, d)) * vt;
            let m = DMat3::from_cols(
                DVec3::new(r[(0, 0)], r[(1, 0)], r[(2, 0)]),
                DVec3::new(r[(0, 1)], r[(1, 1)], r[(2, 1)]),
                DVec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]),
            );
            DQuat::from_mat3(&m).normalize()
        }
    }
}

/// Weighted Kabsch: the rigid motion `(R, t)` minimising `Σ w ‖R x + t − y‖²`; `None` with
/// fewer than three pairs or zero total weight.
pub fn kabsch(pairs: &[(DVec3, DVec3, f64)]) -> Option<(DQuat, DVec3)> {
    let wsum: f64 = pairs.iter().map(|p| p.2).sum();
    if pairs.len() < 3 || wsum <= 0.0 {
        return None;
    }
    let cx = pairs.iter().map(|p| p.0 * p.2).sum::<DVec3>() / wsum;
    let cy = pairs.iter().map(|p| p.1 * p.2).sum::<DVec3>() / wsum;
    let centred: Vec<_> = pairs.iter().map(|&(x, y, w)| (x - cx, y - cy, w)).collect();
    let r = wahba(&centred);
    Some((r, cy - r * cx))
}

/// Solves a take frame by frame, chunks of [`IkConfig::chunk_frames`] in parallel; bitwise
/// the same as [`solve_take_serial`] for any thread count.
pub fn solve_take(skeleton: &Skeleton, take: &MarkerTake, config: &IkConfig) -> SkeletonTake {
    solve_take_with_progress(skeleton, take, config, &NoProgress)
}

/// [`solve_take`], reporting to `progress` as stage `"ik"` in frames: the workers advance
/// it by one per frame solved, in whatever order they run (the result does not depend on
/// it).
pub fn solve_take_with_progress(
    skeleton: &Skeleton,
    take: &MarkerTake,
    config: &IkConfig,
    progress: &dyn Progress,
) -> SkeletonTake {
    let chunk = config.chunk_frames.max(1);
    let frames = take.frame_count();
    progress.start("ik", "frames", frames as u64);
    let starts: Vec<usize> = (0..frames).step_by(chunk).collect();
    let parts: Vec<(Vec<f64>, Vec<FrameReport>)> = starts
        .par_iter()
        .map(|&s| solve_range(skeleton, take, config, s, (s + chunk).min(frames), progress))
        .collect();
    progress.finish();
    assemble(skeleton, parts)
}

/// The serial path of [`solve_take`].
pub fn solve_take_serial(
    skeleton: &Skeleton,
    take: &MarkerTake,
    config: &IkConfig,
) -> SkeletonTake {
    let chunk = config.chunk_frames.max(1);
    let frames = take.frame_count();
    let parts = (0..frames)
        .step_by(chunk)
        .map(|s| {
            solve_range(
                skeleton,
                take,
                config,
                s,
                (s + chunk).min(frames),
                &NoProgress,
            )
        })
        .collect();
    assemble(skeleton, parts)
}

fn assemble(skeleton: &Skeleton, parts: Vec<(Vec<f64>, Vec<FrameReport>)>) -> SkeletonTake {
    let mut out = SkeletonTake {
        dof_count: skeleton.dof_count(),
        coordinates: Vec::new(),
        reports: Vec::new(),
    };
    for (q, r) in parts {
        out.coordinates.extend(q);
        out.reports.extend(r);
    }
    out
}

fn solve_range(
    skeleton: &Skeleton,
    take: &MarkerTake,
    config: &IkConfig,
    start: usize,
    end: usize,
    progress: &dyn Progress,
) -> (Vec<f64>, Vec<FrameReport>) {
    let mut solver = Solver::new(skeleton, config);
    let mut coords = Vec::with_capacity((end - start) * skeleton.dof_count());
    let mut reports = Vec::with_capacity(end - start);
    let mut previous: Option<Vec<f64>> = None;
    let mut expected = None;
    for f in start..end {
        let (positions, filled) = take.frame(f);
        let (q, report) =
            solver.solve_frame_expecting(f, positions, filled, previous.as_deref(), expected);
        expected = report.rms_m;
        coords.extend_from_slice(&q);
        reports.push(report);
        previous = Some(q);
        progress.advance(1);
    }
    (coords, reports)
}

/// Per-coordinate differences `b − a`: for ball and free joints the rotation vector of
/// `R_a⁻¹ R_b` (three angles, well defined however the rotations are parametrised), for
/// hinge and universal angles the difference wrapped to (−π, π], for translations the
/// difference in metres.
pub fn coordinate_errors(skeleton: &Skeleton, a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; skeleton.dof_count()];
    for s in &skeleton.segments {
        let n = s.joint.dof_count();
        let (Some(qa), Some(qb)) = (
            a.get(s.dof_start..s.dof_start + n),
            b.get(s.dof_start..s.dof_start + n),
        ) else {
            continue;
        };
        let rot_start = match s.joint.kind {
            JointKind::Free => 3,
            JointKind::Ball => 0,
            _ => {
                for k in 0..n {
                    let mut d = qb[k] - qa[k];
                    if s.joint.kind.is_rotation(k) {
                        d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI;
                    }
                    out[s.dof_start + k] = d;
                }
                continue;
            }
        };
        for k in 0..rot_start {
            out[s.dof_start + k] = qb[k] - qa[k];
        }
        let ra = quat_from_rotvec(DVec3::new(
            qa[rot_start],
            qa[rot_start + 1],
            qa[rot_start + 2],
        ));
        let rb = quat_from_rotvec(DVec3::new(
            qb[rot_start],
            qb[rot_start + 1],
            qb[rot_start + 2],
        ));
        let d = rotvec_from_quat(ra.inverse() * rb);
        out[s.dof_start + rot_start] = d.x;
        out[s.dof_start + rot_start + 1] = d.y;
        out[s.dof_start + rot_start + 2] = d.z;
    }
    out
}

/// RMS over frames and rotational coordinates of [`coordinate_errors`], radians, and the
/// largest absolute one.
pub fn joint_angle_errors(skeleton: &Skeleton, solved: &SkeletonTake, truth: &[f64]) -> (f64, f64) {
    let n = skeleton.dof_count();
    let owners = skeleton.dof_owners();
    let (mut sum2, mut count, mut max) = (0.0, 0usize, 0.0_f64);
    for f in 0..solved.frame_count() {
        let Some(t) = truth.get(f * n..(f + 1) * n) else {
            break;
        };
        for (k, e) in coordinate_errors(skeleton, t, solved.frame(f))
            .into_iter()
            .enumerate()
        {
            let Some(&(s, j)) = owners.get(k) else {
                continue;
            };
            if skeleton.segments[s].joint.kind.is_rotation(j) {
                sum2 += e * e;
                count += 1;
                max = max.max(e.abs());
            }
        }
    }
    ((sum2 / count.max(1) as f64).sqrt(), max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::default::{from_motion, truth_coordinates, BodySkeleton};
    use crate::skeleton::model::tests::chain_file;
    use crate::synthetic::body::{procedural_walk, Motion};
    use crate::synthetic::markers::plug_in_gait;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn walk(duration_secs: f64) -> (Motion, BodySkeleton, MarkerTake, Vec<f64>) {
        let motion = procedural_walk(duration_secs, 120.0);
        let markers = plug_in_gait(&motion).expect("places");
        let body = from_motion(&motion, &markers).expect("builds");
        let mut positions = Vec::new();
        let mut truth = Vec::new();
        for f in 0..motion.frame_count() {
            let w = motion.world_from_joints(f);
            positions.extend(
                markers
                    .iter()
                    .map(|m| Some(w[m.joint].transform_point3(m.joint_from_marker_m))),
            );
            truth.extend(truth_coordinates(&body, &motion, f));
        }
        let take = MarkerTake::measured(markers.len(), 120.0, positions);
        (motion, body, take, truth)
    }

    #[test]
    fn noise_free_markers_give_the_true_joint_angles() {
        let (_, body, take, truth) = walk(4.0);
        let solved = solve_take(&body.skeleton, &take, &IkConfig::default());
        let (rmse, max) = joint_angle_errors(&body.skeleton, &solved, &truth);
        eprintln!(
            "noise-free: joint-angle max error {:.2e} deg, RMSE {:.2e} deg",
            max.to_degrees(),
            rmse.to_degrees()
        );
        assert!(
            max.to_degrees() < 0.01,
            "max joint-angle error {} deg (rms {})",
            max.to_degrees(),
            rmse.to_degrees()
        );
        let (rms, _) = solved.marker_rms_max_m();
        assert!(rms.expect("markers") < 1e-6);
    }

    #[test]
    fn half_millimetre_noise_meets_the_angle_and_residual_targets() {
        let (_, body, mut take, truth) = walk(10.0);
        let sigma_m = 0.5e-3;
        let normal = Normal::new(0.0, sigma_m).expect("normal");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut noise2 = 0.0;
        for p in take.positions_m.iter_mut().flatten() {
            let n = DVec3::new(
                normal.sample(&mut rng),
                normal.sample(&mut rng),
                normal.sample(&mut rng),
            );
            noise2 += n.length_squared();
            *p += n;
        }
        let noise_rms = (noise2 / take.positions_m.len() as f64).sqrt();
        let solved = solve_take(&body.skeleton, &take, &IkConfig::default());
        let (rmse, max) = joint_angle_errors(&body.skeleton, &solved, &truth);
        let (rms, _) = solved.marker_rms_max_m();
        let rms = rms.expect("markers");
        eprintln!(
            "0.5 mm noise: joint-angle RMSE {:.3} deg (max {:.3}), marker RMS {:.3} mm vs noise RMS {:.3} mm",
            rmse.to_degrees(),
            max.to_degrees(),
            rms * 1e3,
            noise_rms * 1e3
        );
        assert!(
            rmse.to_degrees() <= 1.0,
            "joint-angle RMSE {} deg",
            rmse.to_degrees()
        );
        assert!(
            rms <= 1.1 * noise_rms,
            "marker RMS {rms} vs noise {noise_rms}"
        );
    }

    #[test]
    fn parallel_and_serial_solves_agree_bitwise() {
        let (_, body, take, _) = walk(2.0);
        let config = IkConfig {
            chunk_frames: 50,
            ..IkConfig::default()
        };
        let a = solve_take(&body.skeleton, &take, &config);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .expect("pool");
        let b = pool.install(|| solve_take_serial(&body.skeleton, &take, &config));
        assert_eq!(a, b);
    }

    #[test]
    fn progress_counts_every_frame_from_the_workers_and_changes_nothing() {
        let (_, body, take, _) = walk(1.0);
        let config = IkConfig {
            chunk_frames: 9,
            ..IkConfig::default()
        };
        let plain = solve_take_serial(&body.skeleton, &take, &config);
        for threads in [1, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let p = crate::progress::CountingProgress::new();
            let counted =
                pool.install(|| solve_take_with_progress(&body.skeleton, &take, &config, &p));
            assert_eq!(counted, plain, "{threads} threads");
            let s = p.stages();
            let frames = take.frame_count() as u64;
            assert_eq!(s.len(), 1);
            assert_eq!((s[0].stage.as_str(), s[0].unit.as_str()), ("ik", "frames"));
            assert_eq!(
                (s[0].done, s[0].total, s[0].finished),
                (frames, frames, true)
            );
        }
    }

    #[test]
    fn missing_markers_drop_out_and_filled_ones_weigh_less() {
        let (_, body, mut take, truth) = walk(0.5);
        let n = take.marker_count;
        // Drop two markers everywhere, corrupt a third by 2 cm but flag it filled.
        let lknee = body.skeleton.marker("LKNE").expect("LKNE");
        let rthi = body.skeleton.marker("RTHI").expect("RTHI");
        let lank = body.skeleton.marker("LANK").expect("LANK");
        for f in 0..take.frame_count() {
            take.positions_m[f * n + lknee] = None;
            take.positions_m[f * n + rthi] = None;
            if let Some(p) = take.positions_m[f * n + lank].as_mut() {
                *p += DVec3::new(0.0, 0.0, 0.02);
            }
            take.filled[f * n + lank] = true;
        }
        let solved = solve_take(&body.skeleton, &take, &IkConfig::default());
        assert!(solved.reports.iter().all(|r| r.markers_used == n - 2));
        // The corrupted, filled marker is the worst and absorbs most of its error.
        assert!(solved.reports.iter().all(|r| r.worst_marker == Some(lank)));
        let heavy = solve_take(
            &body.skeleton,
            &take,
            &IkConfig {
                filled_weight: 1.0,
                ..IkConfig::default()
            },
        );
        let (light_err, _) = joint_angle_errors(&body.skeleton, &solved, &truth);
        let (heavy_err, _) = joint_angle_errors(&body.skeleton, &heavy, &truth);
        assert!(light_err < heavy_err, "{light_err} vs {heavy_err}");
    }

    #[test]
    fn smoothness_term_pulls_towards_the_previous_frame() {
        let (_, body, take, _) = walk(0.2);
        let (p0, f0) = take.frame(0);
        let (p1, f1) = take.frame(10);
        let config = IkConfig::default();
        let mut solver = Solver::new(&body.skeleton, &config);
        let (q0, _) = solver.solve_frame(0, p0, f0, None);
        let (free, _) = solver.solve_frame(10, p1, f1, Some(&q0));
        let smooth_config = IkConfig {
            smoothness_weight: 1.0,
            ..IkConfig::default()
        };
        let mut smooth = Solver::new(&body.skeleton, &smooth_config);
        let (held, _) = smooth.solve_frame(10, p1, f1, Some(&q0));
        let dist = |a: &[f64]| {
            coordinate_errors(&body.skeleton, &q0, a)
                .iter()
                .map(|x| x * x)
                .sum::<f64>()
        };
        assert!(
            dist(&held) < 0.5 * dist(&free),
            "{} vs {}",
            dist(&held),
            dist(&free)
        );
    }

    #[test]
    fn joint_limits_are_honoured() {
        let mut file = chain_file();
        file.segments[3].joint.limits = vec![crate::skeleton::Limit {
            min: -0.1,
            max: 0.1,
        }];
        let sk = Skeleton::new(&file).expect("valid");
        let mut q = vec![0.0; sk.dof_count()];
        let hinge = sk.segments[sk.segment("c").expect("c")].dof_start;
        q[hinge] = 0.8; // the markers want 0.8 rad, the limit allows 0.1
        let mut w = Vec::new();
        sk.forward(&q, &mut w);
        let positions: Vec<Option<DVec3>> = sk.markers_in_world(&w).into_iter().map(Some).collect();
        let config = IkConfig::default();
        let mut solver = Solver::new(&sk, &config);
        let filled = vec![false; positions.len()];
        let (solved, report) = solver.solve_frame(0, &positions, &filled, None);
        assert!((solved[hinge] - 0.1).abs() < 1e-12, "{}", solved[hinge]);
        assert!(report.rms_m.expect("rms") > 1e-3);
    }

    #[test]
    fn cold_restarts_follow_the_expected_residual_not_a_fixed_threshold() {
        // Two markers 12 cm off their model place: every frame leaves a residual above the
        // 15 mm allowance, as a musculoskeletal model's soft-tissue offsets do.
        let (_, body, mut take, _) = walk(1.0);
        let n = take.marker_count;
        let off = [
            body.skeleton.marker("LKNE").expect("LKNE"),
            body.skeleton.marker("RASI").expect("RASI"),
        ];
        for f in 0..take.frame_count() {
            for &m in &off {
                if let Some(p) = take.positions_m[f * n + m].as_mut() {
                    *p += DVec3::new(0.12, 0.0, 0.0);
                }
            }
        }
        let config = IkConfig {
            chunk_frames: usize::MAX,
            ..IkConfig::default()
        };
        let solved = solve_take(&body.skeleton, &take, &config);
        let (rms, _) = solved.marker_rms_max_m();
        let cold = solved.reports.iter().filter(|r| r.cold_start).count();
        eprintln!(
            "offset markers: marker RMS {:.1} mm, {cold} cold starts in {} frames",
            rms.expect("rms") * 1e3,
            solved.frame_count()
        );
        assert!(rms.expect("rms") > config.cold_restart_rms_m, "{rms:?}");
        assert_eq!(cold, 1);
        // A warm start that lands in a worse minimum (far off the expected residual, or
        // stopped at the iteration cap) is restarted cold.
        let (p0, f0) = take.frame(0);
        let mut solver = Solver::new(&body.skeleton, &config);
        let (q0, r0) = solver.solve_frame(0, p0, f0, None);
        let flipped: Vec<f64> = q0.iter().map(|v| v + 1.5).collect();
        let (_, r) = solver.solve_frame_expecting(1, p0, f0, Some(&flipped), r0.rms_m);
        eprintln!("from a flipped start: {r:?}");
        assert!(
            r.rms_m.expect("rms") <= r0.rms_m.expect("rms") * (1.0 + 1e-6),
            "{r:?} vs {r0:?}"
        );
    }

    #[test]
    fn too_few_markers_is_reported_not_an_error() {
        let (_, body, take, _) = walk(0.1);
        let config = IkConfig::default();
        let mut solver = Solver::new(&body.skeleton, &config);
        let mut positions = take.frame(0).0.to_vec();
        for p in positions.iter_mut().skip(2) {
            *p = None;
        }
        let (_, report) = solver.solve_frame(0, &positions, &[], None);
        assert_eq!(report.termination, Termination::TooFewMarkers);
    }

    #[test]
    fn cold_start_on_every_cmu_frame_flips_no_limb() {
        let dir = crate::test_support::shared_data("cmu-bvh");
        let limbs = [
            "LeftHip",
            "RightHip",
            "LeftKnee",
            "RightKnee",
            "LeftAnkle",
            "RightAnkle",
            "LeftShoulder",
            "RightShoulder",
            "LeftElbow",
            "RightElbow",
            "LeftWrist",
            "RightWrist",
            "Chest",
            "Chest2",
            "Head",
            "Hips",
        ];
        for file in ["131_01.bvh", "131_02.bvh", "131_03.bvh"] {
            let bvh = crate::io::bvh::read_bvh(&dir.join(file)).expect("reads");
            let motion = crate::io::bvh::motion_from_bvh(&bvh, 0.056444, 0, usize::MAX, true)
                .expect("converts");
            let markers = plug_in_gait(&motion).expect("places");
            let body = from_motion(&motion, &markers).expect("builds");
            let sk = &body.skeleton;
            let mut positions = Vec::new();
            for f in 0..motion.frame_count() {
                let w = motion.world_from_joints(f);
                positions.extend(
                    markers
                        .iter()
                        .map(|m| Some(w[m.joint].transform_point3(m.joint_from_marker_m))),
                );
            }
            let take = MarkerTake::measured(markers.len(), motion.rate_hz, positions);
            let config = IkConfig {
                always_cold: true,
                ..IkConfig::default()
            };
            let solved = solve_take(sk, &take, &config);
            let mut worst = (0.0_f64, String::new(), 0usize);
            let mut worst_hand = (0.0_f64, String::new(), 0usize);
            let mut w = Vec::new();
            for f in 0..solved.frame_count() {
                sk.forward(solved.frame(f), &mut w);
                let truth = motion.world_from_joints(f);
                for name in limbs {
                    let s = sk.segment(name).expect("segment");
                    let j = body.body_joint[s];
                    let a = DQuat::from_mat3(&w[s].matrix3);
                    let b = DQuat::from_mat3(&truth[j].matrix3);
                    // A wrist's twist about the hand is not observed (one marker): compare
                    // where the hand points.
                    let angle = if name.ends_with("Wrist") {
                        let fingers = sk
                            .segments
                            .iter()
                            .position(|x| x.parent == Some(s))
                            .expect("hand");
                        let bone = sk.segments[fingers].joint.offset_m;
                        (a * bone).angle_between(b * bone)
                    } else {
                        a.angle_between(b)
                    };
                    let slot = if name.ends_with("Wrist") {
                        &mut worst_hand
                    } else {
                        &mut worst
                    };
                    if angle > slot.0 {
                        *slot = (angle, name.to_owned(), f);
                    }
                }
            }
            let (rms, max) = solved.marker_rms_max_m();
            eprintln!(
                "{file}: {} frames cold, largest segment orientation error {:.2} deg ({} at frame {}), \
                 hand direction {:.2} deg ({} at {}), marker RMS {:.2} mm, max {:.2} mm",
                solved.frame_count(),
                worst.0.to_degrees(),
                worst.1,
                worst.2,
                worst_hand.0.to_degrees(),
                worst_hand.1,
                worst_hand.2,
                rms.expect("rms") * 1e3,
                max.expect("max") * 1e3
            );
            // A flipped limb is off by far more than the skeleton's approximation of CMU's
            // extra joints (collars, lower back, neck) explains; a hand's unseen twist moves
            // FIN sideways, which the two-axis wrist absorbs by pointing up to ~21° off
            // (2·atan(15 mm / 80 mm)), while a flipped hand points the other way.
            assert!(worst.0.to_degrees() < 30.0, "{file}: {worst:?}");
            assert!(worst_hand.0.to_degrees() < 60.0, "{file}: {worst_hand:?}");
        }
    }
}
