//! Sparse bundle adjustment of a camera rig from a collinear rigid wand.
//!
//! Unknowns: per camera `camera_from_world` (left perturbation `(ω, δt)`, as in
//! [`Projector::project_with_jacobians`]), optionally `(fx, fy, cx, cy)` and
//! `(k1, k2, p1, p2)`; per frame the wand's centre `x_f` and direction `u_f` (5 degrees of
//! freedom: a collinear body has no roll). Marker `k` is at `x_f + d_k u_f` with `d_k` the
//! spec's positions centred on their mean, so the wand's length fixes the scale exactly.
//!
//! Objective: `E = Σ_obs ρ(‖r‖)`, `r = π_c(x_f + d_k u_f) − z`, Huber `ρ(s) = s²/2` for
//! `s ≤ δ`, `δ(s − δ/2)` beyond (iteratively reweighted). Levenberg–Marquardt on the normal
//! equations `[U V; Vᵀ W] [δc; δf] = −[g_c; g_f]` with Marquardt damping; the per-frame
//! 5 × 5 blocks `W_f` are eliminated (Schur complement `S = U − V W⁻¹ Vᵀ`, dense over the
//! camera parameters) and the frames recovered by back-substitution. One camera's pose is
//! held fixed (the gauge's 6 degrees of freedom).
//!
//! Non-convergence is data: [`BundleReport`] carries the termination, iterations and cost.
//! Linearization and Schur assembly run in parallel over fixed chunks of frames reduced in
//! order, so the result is bitwise independent of the thread count.

use glam::{DMat3, DQuat, DVec2, DVec3};
use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use rayon::prelude::*;
use serde::Serialize;

use crate::camera::{Distortion, Intrinsics, Projector};
use crate::triangulate::triangulate;

/// Parameters per camera: pose 6, intrinsics 4, distortion 5.
const P: usize = 15;
/// Frames per parallel chunk (fixed, so sums do not depend on the thread count).
const CHUNK: usize = 32;

type CamMat = SMatrix<f64, P, P>;
type CamVec = SVector<f64, P>;
type CamWand = SMatrix<f64, P, 5>;
type WandMat = SMatrix<f64, 5, 5>;
type WandVec = SVector<f64, 5>;

/// One camera's view of the whole wand in one frame: the markers' centroids, in spec order,
/// are `points_px[start..start + markers]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WandObservation {
    /// Frame index in the take.
    pub frame: u32,
    /// Camera index in the rig.
    pub camera: u16,
    /// First of the wand's centroids in the points array.
    pub start: u32,
}

/// The wand's pose in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WandPose {
    /// Mean of the marker positions, metres.
    pub center_m: DVec3,
    /// Unit direction from the first to the last marker.
    pub direction: DVec3,
}

impl WandPose {
    /// Position of the marker at centred offset `d`.
    pub fn marker(&self, d: f64) -> DVec3 {
        self.center_m + self.direction * d
    }
}

/// Settings of [`solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct BundleConfig {
    /// Huber threshold, pixels.
    pub huber_px: f64,
    /// Refine fx, fy, cx, cy.
    pub refine_intrinsics: bool,
    /// Refine k1, k2, p1, p2.
    pub refine_distortion: bool,
    /// Most iterations.
    pub max_iterations: usize,
    /// Camera whose pose is held fixed.
    pub fixed_camera: Option<usize>,
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The relative cost decrease or the step fell below tolerance.
    Converged,
    /// The iteration limit was reached.
    MaxIterations,
    /// No step decreased the cost even with heavy damping.
    Stalled,
    /// Nothing to solve.
    NoObservations,
}

/// What the solver did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BundleReport {
    /// Why it stopped.
    pub termination: Termination,
    /// Linearizations performed.
    pub iterations: usize,
    /// Robust cost at the start, px².
    pub initial_cost: f64,
    /// Robust cost at the end, px².
    pub final_cost: f64,
    /// Observations (camera-frames) used.
    pub observations: usize,
    /// Frames (wand poses) estimated.
    pub frames: usize,
}

struct FrameGroup {
    frame: usize,
    obs: std::ops::Range<usize>,
}

fn groups(obs: &[WandObservation], wand: &[Option<WandPose>], active: &[bool]) -> Vec<FrameGroup> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < obs.len() {
        let f = obs[i].frame;
        let mut j = i;
        while j < obs.len() && obs[j].frame == f {
            j += 1;
        }
        let cams = obs[i..j]
            .iter()
            .filter(|o| active.get(o.camera as usize).copied().unwrap_or(false))
            .count();
        if cams >= 1 && wand.get(f as usize).copied().flatten().is_some() {
            out.push(FrameGroup {
                frame: f as usize,
                obs: i..j,
            });
        }
        i = j;
    }
    out
}

fn huber(s: f64, delta: f64) -> (f64, f64) {
    if s <= delta {
        (0.5 * s * s, 1.0)
    } else {
        (delta * (s - 0.5 * delta), delta / s)
    }
}

/// Robust cost of one frame.
fn frame_cost(
    cameras: &[Projector],
    active: &[bool],
    d: &[f64],
    obs: &[WandObservation],
    points_px: &[DVec2],
    pose: &WandPose,
    delta: f64,
) -> f64 {
    let mut cost = 0.0;
    for o in obs {
        let c = o.camera as usize;
        if !active.get(c).copied().unwrap_or(false) {
            continue;
        }
        let Some(cam) = cameras.get(c) else { continue };
        for (k, dk) in d.iter().enumerate() {
            let Some(z) = points_px.get(o.start as usize + k) else {
                continue;
            };
            // A point behind the camera costs as a far outlier.
            let s = cam
                .project(pose.marker(*dk))
                .map_or(1e3 * delta, |px| (px - *z).length());
            cost += huber(s, delta).0;
        }
    }
    cost
}

struct FrameLin {
    frame: usize,
    w: WandMat,
    g: WandVec,
    /// (camera, V block).
    v: Vec<(usize, CamWand)>,
}

struct ChunkLin {
    frames: Vec<FrameLin>,
    u: Vec<CamMat>,
    g: Vec<CamVec>,
    cost: f64,
}

fn masks(n: usize, active: &[bool], config: &BundleConfig) -> Vec<[bool; P]> {
    (0..n)
        .map(|c| {
            let mut m = [false; P];
            if !active.get(c).copied().unwrap_or(false) {
                return m;
            }
            let pose_free = config.fixed_camera != Some(c);
            for v in m.iter_mut().take(6) {
                *v = pose_free;
            }
            if config.refine_intrinsics {
                for v in &mut m[6..10] {
                    *v = true;
                }
            }
            if config.refine_distortion {
                for v in &mut m[10..14] {
                    *v = true;
                }
            }
            m
        })
        .collect()
}

fn linearize_chunk(
    cameras: &[Projector],
    masks: &[[bool; P]],
    d: &[f64],
    obs: &[WandObservation],
    points_px: &[DVec2],
    wand: &[Option<WandPose>],
    groups: &[FrameGroup],
    delta: f64,
) -> ChunkLin {
    let n = cameras.len();
    let mut out = ChunkLin {
        frames: Vec::with_capacity(groups.len()),
        u: vec![CamMat::zeros(); n],
        g: vec![CamVec::zeros(); n],
        cost: 0.0,
    };
    for grp in groups {
        let Some(pose) = wand.get(grp.frame).copied().flatten() else {
            continue;
        };
        let (e1, e2) = tangent_basis(pose.direction);
        let mut fl = FrameLin {
            frame: grp.frame,
            w: WandMat::zeros(),
            g: WandVec::zeros(),
            v: Vec::new(),
        };
        for o in &obs[grp.obs.clone()] {
            let c = o.camera as usize;
            let (Some(cam), Some(mask)) = (cameras.get(c), masks.get(c)) else {
                continue;
            };
            let mut v = CamWand::zeros();
            for (k, dk) in d.iter().enumerate() {
                let Some(z) = points_px.get(o.start as usize + k) else {
                    continue;
                };
                let x = pose.marker(*dk);
                let Some((px, jac)) = cam.project_with_jacobians(x) else {
                    out.cost += huber(1e3 * delta, delta).0;
                    continue;
                };
                let r = px - *z;
                let (cost, weight) = huber(r.length(), delta);
                out.cost += cost;
                let mut jc = SMatrix::<f64, 2, P>::zeros();
                jc.fixed_view_mut::<2, 6>(0, 0).copy_from(&jac.pose);
                jc.fixed_view_mut::<2, 4>(0, 6).copy_from(&jac.intrinsics);
                jc.fixed_view_mut::<2, 5>(0, 10).copy_from(&jac.distortion);
                for (col, free) in mask.iter().enumerate() {
                    if !free {
                        jc[(0, col)] = 0.0;
                        jc[(1, col)] = 0.0;
                    }
                }
                let mut dx = SMatrix::<f64, 3, 5>::zeros();
                dx[(0, 0)] = 1.0;
                dx[(1, 1)] = 1.0;
                dx[(2, 2)] = 1.0;
                for row in 0..3 {
                    dx[(row, 3)] = dk * e1[row];
                    dx[(row, 4)] = dk * e2[row];
                }
                let jw = jac.point * dx;
                let rv = nalgebra::Vector2::new(r.x, r.y);
                let jct = jc.transpose() * weight;
                let jwt = jw.transpose() * weight;
                out.u[c] += jct * jc;
                out.g[c] += jct * rv;
                v += jct * jw;
                fl.w += jwt * jw;
                fl.g += jwt * rv;
            }
            fl.v.push((c, v));
        }
        out.frames.push(fl);
    }
    out
}

fn damp_inverse(w: &WandMat, lambda: f64) -> Option<WandMat> {
    let mut m = *w;
    for i in 0..5 {
        m[(i, i)] += lambda * w[(i, i)].max(1e-12) + 1e-12;
    }
    m.cholesky().map(|c| c.inverse())
}

/// Solves the damped reduced system; returns camera and per-frame steps.
fn solve_step(
    lin: &[ChunkLin],
    u: &[CamMat],
    gc: &[CamVec],
    masks: &[[bool; P]],
    lambda: f64,
) -> Option<(DVector<f64>, Vec<Vec<WandVec>>)> {
    let n = u.len();
    let dim = n * P;
    let partial: Vec<Option<(DMatrix<f64>, DVector<f64>)>> = lin
        .par_iter()
        .map(|chunk| {
            let mut s = DMatrix::<f64>::zeros(dim, dim);
            let mut b = DVector::<f64>::zeros(dim);
            for fl in &chunk.frames {
                let winv = damp_inverse(&fl.w, lambda)?;
                for (a, va) in &fl.v {
                    let vw = va * winv;
                    let mut bb = b.fixed_rows_mut::<P>(a * P);
                    bb += vw * fl.g;
                    for (bc, vb) in &fl.v {
                        let block = vw * vb.transpose();
                        let mut sv = s.fixed_view_mut::<P, P>(a * P, bc * P);
                        sv -= block;
                    }
                }
            }
            Some((s, b))
        })
        .collect();
    let mut s = DMatrix::<f64>::zeros(dim, dim);
    // b = −g_c + V W⁻¹ g_f
    let mut b = DVector::<f64>::zeros(dim);
    for p in partial {
        let (ps, pb) = p?;
        s += ps;
        b += pb;
    }
    for c in 0..n {
        let mut sv = s.fixed_view_mut::<P, P>(c * P, c * P);
        sv += u[c];
        for i in 0..P {
            sv[(i, i)] += lambda * u[c][(i, i)].max(1e-9);
        }
        let mut bb = b.fixed_rows_mut::<P>(c * P);
        bb -= gc[c];
    }
    for (c, mask) in masks.iter().enumerate() {
        for (i, free) in mask.iter().enumerate() {
            if !free {
                let k = c * P + i;
                s.row_mut(k).fill(0.0);
                s.column_mut(k).fill(0.0);
                s[(k, k)] = 1.0;
                b[k] = 0.0;
            }
        }
    }
    let dc = s.cholesky()?.solve(&b);
    let df: Vec<Vec<WandVec>> = lin
        .iter()
        .map(|chunk| {
            chunk
                .frames
                .iter()
                .map(|fl| {
                    let mut rhs = -fl.g;
                    for (c, v) in &fl.v {
                        let x = dc.fixed_rows::<P>(c * P);
                        rhs -= v.transpose() * x;
                    }
                    damp_inverse(&fl.w, lambda).map_or(WandVec::zeros(), |wi| wi * rhs)
                })
                .collect()
        })
        .collect();
    Some((dc, df))
}

fn exp_so3(omega: DVec3) -> DMat3 {
    DMat3::from_quat(DQuat::from_scaled_axis(omega))
}

fn update_camera(cam: &Projector, d: &[f64]) -> Projector {
    let mut out = *cam;
    let omega = DVec3::new(d[0], d[1], d[2]);
    let r = exp_so3(omega);
    out.rotation = r * cam.rotation;
    out.translation = r * cam.translation + DVec3::new(d[3], d[4], d[5]);
    let i = cam.intrinsics;
    out.intrinsics = Intrinsics {
        fx: i.fx + d[6],
        fy: i.fy + d[7],
        cx: i.cx + d[8],
        cy: i.cy + d[9],
    };
    let k = cam.distortion;
    out.distortion = Distortion {
        k1: k.k1 + d[10],
        k2: k.k2 + d[11],
        p1: k.p1 + d[12],
        p2: k.p2 + d[13],
        k3: k.k3 + d[14],
    };
    out
}

fn update_wand(pose: &WandPose, d: &WandVec) -> WandPose {
    let (e1, e2) = tangent_basis(pose.direction);
    let dir = (pose.direction + e1 * d[3] + e2 * d[4])
        .try_normalize()
        .unwrap_or(pose.direction);
    WandPose {
        center_m: pose.center_m + DVec3::new(d[0], d[1], d[2]),
        direction: dir,
    }
}

fn total_cost(
    cameras: &[Projector],
    active: &[bool],
    d: &[f64],
    obs: &[WandObservation],
    points_px: &[DVec2],
    wand: &[Option<WandPose>],
    groups: &[FrameGroup],
    delta: f64,
) -> f64 {
    let parts: Vec<f64> = groups
        .par_chunks(CHUNK)
        .map(|chunk| {
            chunk
                .iter()
                .map(|g| {
                    wand.get(g.frame).copied().flatten().map_or(0.0, |pose| {
                        frame_cost(
                            cameras,
                            active,
                            d,
                            &obs[g.obs.clone()],
                            points_px,
                            &pose,
                            delta,
                        )
                    })
                })
                .sum()
        })
        .collect();
    parts.iter().sum()
}

/// Refines cameras and wand poses in place (see the module doc). `obs` must be sorted by
/// frame; observations of inactive cameras are ignored; frames whose wand pose is `None`
/// are left out. Returns the report; on a failure to factor the system the current (best)
/// estimate is kept and the termination says `stalled`.
pub fn solve(
    cameras: &mut [Projector],
    active: &[bool],
    markers_m: &[f64],
    obs: &[WandObservation],
    points_px: &[DVec2],
    wand: &mut [Option<WandPose>],
    config: &BundleConfig,
) -> BundleReport {
    let d = centred_markers(markers_m);
    let delta = config.huber_px.max(1e-9);
    let active_obs: Vec<WandObservation> = obs
        .iter()
        .copied()
        .filter(|o| active.get(o.camera as usize).copied().unwrap_or(false))
        .collect();
    let obs = &active_obs[..];
    let grps = groups(obs, wand, active);
    let masks = masks(cameras.len(), active, config);
    let mut cost = total_cost(cameras, active, &d, obs, points_px, wand, &grps, delta);
    let mut report = BundleReport {
        termination: Termination::NoObservations,
        iterations: 0,
        initial_cost: cost,
        final_cost: cost,
        observations: grps.iter().map(|g| g.obs.len()).sum(),
        frames: grps.len(),
    };
    if grps.is_empty() {
        return report;
    }
    let mut lambda = 1e-4;
    report.termination = Termination::MaxIterations;
    'outer: for it in 0..config.max_iterations {
        report.iterations = it + 1;
        let lin: Vec<ChunkLin> = grps
            .par_chunks(CHUNK)
            .map(|chunk| linearize_chunk(cameras, &masks, &d, obs, points_px, wand, chunk, delta))
            .collect();
        let n = cameras.len();
        let mut u = vec![CamMat::zeros(); n];
        let mut gc = vec![CamVec::zeros(); n];
        for chunk in &lin {
            for c in 0..n {
                u[c] += chunk.u[c];
                gc[c] += chunk.g[c];
            }
        }
        loop {
            let Some((dc, df)) = solve_step(&lin, &u, &gc, &masks, lambda) else {
                lambda *= 10.0;
                if lambda > 1e12 {
                    report.termination = Termination::Stalled;
                    break 'outer;
                }
                continue;
            };
            let trial_cams: Vec<Projector> = cameras
                .iter()
                .enumerate()
                .map(|(c, cam)| {
                    let s = dc.fixed_rows::<P>(c * P);
                    update_camera(cam, s.as_slice())
                })
                .collect();
            let mut trial_wand = wand.to_vec();
            let mut max_step = dc.amax();
            for (chunk, steps) in lin.iter().zip(&df) {
                for (fl, step) in chunk.frames.iter().zip(steps) {
                    if let Some(Some(p)) = trial_wand.get_mut(fl.frame) {
                        *p = update_wand(p, step);
                        max_step = max_step.max(step.amax());
                    }
                }
            }
            let new_cost = total_cost(
                &trial_cams,
                active,
                &d,
                obs,
                points_px,
                &trial_wand,
                &grps,
                delta,
            );
            if new_cost.is_finite() && new_cost <= cost {
                let decrease = (cost - new_cost) / cost.max(1e-300);
                cameras.copy_from_slice(&trial_cams);
                wand.copy_from_slice(&trial_wand);
                cost = new_cost;
                lambda = (lambda / 3.0).max(1e-12);
                if decrease < 1e-10 || max_step < 1e-12 {
                    report.termination = Termination::Converged;
                    break 'outer;
                }
                break;
            }
            lambda *= 4.0;
            if lambda > 1e12 {
                report.termination = Termination::Stalled;
                break 'outer;
            }
        }
    }
    report.final_cost = cost;
    report
}

/// Triangulates the wand in every frame seen by ≥ 2 of the given cameras and fits its
/// centre and direction; `None` for other frames. Indexed by take frame.
pub fn initial_wand_poses(
    cameras: &[Projector],
    markers_m: &[f64],
    obs: &[WandObservation],
    points_px: &[DVec2],
) -> Vec<Option<WandPose>> {
    let d = centred_markers(markers_m);
    let frames = obs.iter().map(|o| o.frame as usize + 1).max().unwrap_or(0);
    let mut out = vec![None; frames];
    let mut i = 0;
    while i < obs.len() {
        let f = obs[i].frame;
        let mut j = i;
        while j < obs.len() && obs[j].frame == f {
            j += 1;
        }
        if j - i >= 2 {
            let mut pts = Vec::with_capacity(d.len());
            for k in 0..d.len() {
                let views: Vec<(Projector, DVec2)> = obs[i..j]
                    .iter()
                    .filter_map(|o| {
                        Some((
                            *cameras.get(o.camera as usize)?,
                            *points_px.get(o.start as usize + k)?,
                        ))
                    })
                    .collect();
                pts.push(triangulate(&views));
            }
            if let Some(pts) = pts.into_iter().collect::<Option<Vec<DVec3>>>() {
                out[f as usize] = fit_wand(&d, &pts);
            }
        }
        i = j;
    }
    out
}

/// Least-squares centre and direction of points at centred offsets `d`.
pub fn fit_wand(d: &[f64], pts: &[DVec3]) -> Option<WandPose> {
    let n = pts.len() as f64;
    if pts.len() < 2 || pts.len() != d.len() {
        return None;
    }
    let center = pts.iter().copied().sum::<DVec3>() / n;
    let dir: DVec3 = pts.iter().zip(d).map(|(p, dk)| (*p - center) * *dk).sum();
    Some(WandPose {
        center_m: center,
        direction: dir.try_normalize()?,
    })
}

/// Per-axis reprojection residuals `(u, v)` of one observation's markers, pixels.
pub fn observation_residuals(
    camera: &Projector,
    d: &[f64],
    o: &WandObservation,
    points_px: &[DVec2],
    pose: &WandPose,
) -> Option<Vec<DVec2>> {
    d.iter()
        .enumerate()
        .map(|(k, dk)| {
            let z = points_px.get(o.start as usize + k)?;
            Some(camera.project(pose.marker(*dk))? - *z)
        })
        .collect()
}

/// Pose of one camera from its observations with the wand poses held fixed (Gauss–Newton
/// on `Σ ‖π(x) − z‖²`, 10 iterations from `camera`). Returns the refined camera, the 6 × 6
/// information matrix `JᵀJ / σ̂²` of the pose (left perturbation) and the per-axis RMS
/// residual, or `None` with fewer than 3 observations or a singular system.
pub fn resect(
    camera: &Projector,
    markers_m: &[f64],
    obs: &[WandObservation],
    points_px: &[DVec2],
    wand: &[Option<WandPose>],
) -> Option<(Projector, SMatrix<f64, 6, 6>, f64)> {
    let d = centred_markers(markers_m);
    if obs.len() < 3 {
        return None;
    }
    let mut cam = *camera;
    let mut info = SMatrix::<f64, 6, 6>::zeros();
    let mut rms = 0.0;
    for _ in 0..10 {
        let mut h = SMatrix::<f64, 6, 6>::zeros();
        let mut g = SVector::<f64, 6>::zeros();
        let (mut sum2, mut n) = (0.0, 0usize);
        for o in obs {
            let Some(pose) = wand.get(o.frame as usize).copied().flatten() else {
                continue;
            };
            for (k, dk) in d.iter().enumerate() {
                let Some(z) = points_px.get(o.start as usize + k) else {
                    continue;
                };
                let Some((px, jac)) = cam.project_with_jacobians(pose.marker(*dk)) else {
                    continue;
                };
                let r = px - *z;
                let rv = nalgebra::Vector2::new(r.x, r.y);
                h += jac.pose.transpose() * jac.pose;
                g += jac.pose.transpose() * rv;
                sum2 += r.length_squared();
                n += 2;
            }
        }
        if n < 12 {
            return None;
        }
        rms = (sum2 / n as f64).sqrt();
        let sigma2 = (sum2 / (n as f64 - 6.0).max(1.0)).max(1e-12);
        info = h / sigma2;
        let step = h.cholesky()?.solve(&(-g));
        let mut full = [0.0; P];
        full[..6].copy_from_slice(step.as_slice());
        cam = update_camera(&cam, &full);
        if step.amax() < 1e-12 {
            break;
        }
    }
    Some((cam, info, rms))
}

/// The wand's marker positions along its axis (`markers_m`, as in the wand spec) centred on
/// their mean: the `d_k` of the module doc.
pub(crate) fn centred_markers(markers_m: &[f64]) -> Vec<f64> {
    let n = markers_m.len().max(1) as f64;
    let mean = markers_m.iter().sum::<f64>() / n;
    markers_m.iter().map(|m| m - mean).collect()
}

/// A unit vector's two tangent directions (a fixed construction, so updates are
/// deterministic).
pub(crate) fn tangent_basis(u: DVec3) -> (DVec3, DVec3) {
    let a = if u.x.abs() < 0.6 { DVec3::X } else { DVec3::Y };
    let e1 = u.cross(a).normalize_or_zero();
    let e2 = u.cross(e1);
    (e1, e2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Camera, RigidTransform};

    fn camera_at(center: DVec3) -> Projector {
        let z = (DVec3::new(0.0, 0.0, 1.0) - center).normalize();
        let x = z.cross(DVec3::Z).normalize();
        let y = z.cross(x);
        Camera {
            name: "c".into(),
            image_size_px: [2048, 1088],
            intrinsics: Intrinsics {
                fx: 1600.0,
                fy: 1601.0,
                cx: 1020.0,
                cy: 545.0,
            },
            distortion: Distortion {
                k1: 0.03,
                k2: -0.01,
                p1: 1e-4,
                p2: -1e-4,
                k3: 0.0,
            },
            world_from_camera: RigidTransform {
                rotation_xyzw: DQuat::from_mat3(&DMat3::from_cols(x, y, z)),
                translation_m: center,
            },
        }
        .projector()
    }

    #[test]
    fn wand_jacobian_matches_finite_differences() {
        let cam = camera_at(DVec3::new(4.0, 1.0, 2.5));
        let pose = WandPose {
            center_m: DVec3::new(0.2, -0.1, 1.1),
            direction: DVec3::new(0.3, 0.5, 0.8).normalize(),
        };
        let d = [-0.2, 0.05, 0.15];
        let (e1, e2) = tangent_basis(pose.direction);
        for dk in d {
            let (_, jac) = cam.project_with_jacobians(pose.marker(dk)).unwrap();
            let mut dx = SMatrix::<f64, 3, 5>::zeros();
            for r in 0..3 {
                dx[(r, r)] = 1.0;
                dx[(r, 3)] = dk * e1[r];
                dx[(r, 4)] = dk * e2[r];
            }
            let jw = jac.point * dx;
            for p in 0..5 {
                let h = 1e-7;
                let mut step = WandVec::zeros();
                step[p] = h;
                let a = cam.project(update_wand(&pose, &step).marker(dk)).unwrap();
                step[p] = -h;
                let b = cam.project(update_wand(&pose, &step).marker(dk)).unwrap();
                let fd = (a - b) / (2.0 * h);
                assert!((fd.x - jw[(0, p)]).abs() < 1e-4 * (1.0 + jw[(0, p)].abs()));
                assert!((fd.y - jw[(1, p)]).abs() < 1e-4 * (1.0 + jw[(1, p)].abs()));
            }
            // Camera parameters: the update used by the solver matches the Jacobian.
            let x = pose.marker(dk);
            let jc: Vec<f64> = (0..P)
                .map(|p| {
                    if p < 6 {
                        jac.pose[(0, p)]
                    } else if p < 10 {
                        jac.intrinsics[(0, p - 6)]
                    } else {
                        jac.distortion[(0, p - 10)]
                    }
                })
                .collect();
            for p in 0..P {
                let h = if (6..10).contains(&p) { 1e-3 } else { 1e-7 };
                let mut s = [0.0; P];
                s[p] = h;
                let a = update_camera(&cam, &s).project(x).unwrap();
                s[p] = -h;
                let b = update_camera(&cam, &s).project(x).unwrap();
                let fd = (a.x - b.x) / (2.0 * h);
                assert!(
                    (fd - jc[p]).abs() < 1e-4 * (1.0 + jc[p].abs()),
                    "param {p}: {fd} vs {}",
                    jc[p]
                );
            }
        }
    }

    #[test]
    fn recovers_a_perturbed_rig_from_exact_observations() {
        let centers = [
            DVec3::new(4.0, 0.0, 2.5),
            DVec3::new(0.0, 4.0, 2.2),
            DVec3::new(-4.0, 0.5, 2.6),
            DVec3::new(0.3, -4.0, 2.3),
        ];
        let truth: Vec<Projector> = centers.iter().map(|c| camera_at(*c)).collect();
        let markers_m = [0.0, 0.15, 0.5];
        let d = centred_markers(&markers_m);
        let mut obs = Vec::new();
        let mut pts = Vec::new();
        let mut true_wand = Vec::new();
        for f in 0..60 {
            let t = f as f64 * 0.37;
            let pose = WandPose {
                center_m: DVec3::new(
                    t.sin() * 0.8,
                    (1.3 * t).cos() * 0.8,
                    1.0 + 0.4 * (0.7 * t).sin(),
                ),
                direction: DVec3::new(t.cos(), (2.0 * t).sin(), 0.5 + (0.5 * t).cos()).normalize(),
            };
            true_wand.push(Some(pose));
            for (c, cam) in truth.iter().enumerate() {
                obs.push(WandObservation {
                    frame: f,
                    camera: c as u16,
                    start: pts.len() as u32,
                });
                for dk in &d {
                    pts.push(cam.project(pose.marker(*dk)).unwrap());
                }
            }
        }
        let mut cams = truth.clone();
        for cam in cams.iter_mut().skip(1) {
            *cam = update_camera(
                cam,
                &[
                    0.01, -0.005, 0.008, 0.03, -0.02, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    0.0,
                ],
            );
        }
        let active = vec![true; 4];
        let mut wand = initial_wand_poses(&cams, &markers_m, &obs, &pts);
        let config = BundleConfig {
            huber_px: 1.0,
            refine_intrinsics: false,
            refine_distortion: false,
            max_iterations: 50,
            fixed_camera: Some(0),
        };
        let rep = solve(
            &mut cams, &active, &markers_m, &obs, &pts, &mut wand, &config,
        );
        assert_eq!(rep.termination, Termination::Converged, "{rep:?}");
        assert!(rep.final_cost < 1e-12, "{rep:?}");
        for (a, b) in cams.iter().zip(&truth) {
            assert!((a.center_in_world() - b.center_in_world()).length() < 1e-8);
        }
    }
}
