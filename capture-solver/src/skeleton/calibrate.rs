//! Subject calibration: scale a skeleton's segments and place its markers to fit one
//! subject, from a static trial, a range-of-motion trial or the first frames of a take.
//!
//! # Method: one least-squares problem over many frames
//!
//! As OpenSim's scale tool with marker placement, and AddBiomechanics, do it, the segment
//! scales, the marker offsets and the poses of `F` frames spread over the trial
//! ([`CalibrationConfig::frames`]) are unknowns of one problem:
//!
//! ```text
//! C(S, s̄, x, q₁…q_F) = Σ_f Σ_m w_m ‖(p_m(q_f; S, x_m) − y_fm) / σ_y‖²        (markers)
//!                     + Σ_s Σ_a ((S_sa − s̄) / (σ_S s̄₀))²                    (scale prior)
//!                     + Σ_(l,r) Σ_a ((S_la − S_ra) / (σ_sym s̄₀))²            (symmetry)
//!                     + Σ_m ‖(x_m − S_seg(m) ∘ x̄_m) / σ_x‖²                  (marker prior)
//! ```
//!
//! `S_s` is segment `s`'s scale (one factor, or one per axis with
//! [`CalibrationConfig::per_axis`]), applied as OpenSim applies a body's scale factors: to
//! the joint centres of its children (their offsets in its frame), to the joint frame a
//! spatial joint has on it, to its joint's coordinate-dependent translations, and to the
//! nominal position `x̄_m` of its markers. `σ_y` is the measurement's spread
//! ([`CalibrationConfig::measurement_sigma_m`]: noise and skin motion), which sets how much
//! the data weigh against the priors (the IK's coordinate tasks are divided by it alike, so
//! they keep their weight relative to the markers). `x_m` is the marker's offset in its segment, `q_f`
//! the coordinates of frame `f`, `s̄` the subject's overall scale (a free unknown started
//! at `s̄₀`, the median ratio of measured to model distances between markers of the same
//! segment; fixed with [`CalibrationConfig::overall_scale`], e.g. from the subject's height).
//! Minimised by Levenberg–Marquardt on the whole vector; the normal equations have one
//! block per frame coupled only through the shared `(S, s̄, x)`, so each frame's block is
//! eliminated (Schur complement) and the shared step solved densely, then the frames' steps
//! recovered: cost linear in the frames. Joint limits are kept by projection.
//!
//! # What the priors resolve
//!
//! A static trial cannot separate a marker's offset along a bone from the bone's length: the
//! whole body is then one rigid cloud of markers and the joint centres are not seen. The
//! priors decide: the misfit is shared between the scale prior and the marker prior in
//! proportion to their variances (a bone 10 % longer than `s̄` costs `(0.1/σ_S)²`; a marker
//! 2 cm off its nominal place costs `(2 cm/σ_x)²`). Frames where the joints move (a range
//! of motion, a walk) make each joint centre observable as the point about which its child's
//! markers turn; the priors then only fix what no motion shows (a segment's spin about its
//! own bone, a leaf segment's orientation when a ball joint carries it), where they keep the
//! markers closest to their nominal places. Prefer such frames when the take has them.
//!
//! # Warnings
//!
//! A segment whose scale departs from `s̄` by more than [`CalibrationConfig::warn_ratio`]
//! (OpenSim users know the case: another lab's marker placement read as a longer bone), or a
//! marker placed more than [`CalibrationConfig::warn_marker_m`] from its nominal place, is
//! named in [`CalibrationReport::warnings`] with the figures.
//!
//! Returns the calibrated skeleton and a report (termination, iterations, residuals);
//! never fails on data. The older centroid-ratio method is kept as
//! [`calibrate_by_centroids`] for comparison.

use glam::DVec3;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::ik::{IkConfig, MarkerTake, Solver, Termination};
use super::model::{Kinematics, Twist};
use super::spatial::Function;
use super::{JointKind, Skeleton};

/// Calibration settings (config section `[calibration]`).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationConfig {
    /// Frames of the trial used, spread evenly over it (frames with too few markers are
    /// skipped).
    pub frames: usize,
    /// One scale per axis of each segment (else one per segment).
    pub per_axis: bool,
    /// σ_y: standard deviation of a measured marker about the model's, metres (noise and
    /// skin motion).
    pub measurement_sigma_m: f64,
    /// σ_S: standard deviation of a segment's scale about the overall scale, as a fraction.
    pub scale_sigma: f64,
    /// σ_sym: standard deviation of the difference of left and right scales, as a fraction.
    pub symmetry_sigma: f64,
    /// σ_x: standard deviation of a marker's offset about its nominal place, metres.
    pub marker_sigma_m: f64,
    /// The subject's overall scale, fixed (e.g. height / model height); `None` estimates it.
    pub overall_scale: Option<f64>,
    /// Warn when a segment's scale departs from the overall scale by more than this fraction.
    pub warn_ratio: f64,
    /// Warn when a marker is placed farther than this from its nominal place, metres.
    pub warn_marker_m: f64,
    /// Most Levenberg–Marquardt iterations of the joint problem.
    pub max_iterations: usize,
    /// Scale-then-place rounds of [`calibrate_by_centroids`].
    pub rounds: usize,
    /// IK settings for the starting poses (and for [`calibrate_by_centroids`]).
    pub ik: IkConfig,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            frames: 40,
            per_axis: false,
            measurement_sigma_m: 0.002,
            scale_sigma: 0.1,
            symmetry_sigma: 0.03,
            marker_sigma_m: 0.02,
            overall_scale: None,
            warn_ratio: 0.15,
            warn_marker_m: 0.05,
            max_iterations: 40,
            rounds: 8,
            ik: IkConfig {
                always_cold: true,
                ..IkConfig::default()
            },
        }
    }
}

impl CalibrationConfig {
    /// Checks the settings; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.frames == 0 {
            return Err("calibration.frames must be at least 1".into());
        }
        for (key, v) in [
            ("calibration.measurement_sigma_m", self.measurement_sigma_m),
            ("calibration.scale_sigma", self.scale_sigma),
            ("calibration.symmetry_sigma", self.symmetry_sigma),
            ("calibration.marker_sigma_m", self.marker_sigma_m),
            ("calibration.warn_ratio", self.warn_ratio),
            ("calibration.warn_marker_m", self.warn_marker_m),
        ] {
            if !positive(v) {
                return Err(format!("{key} must be positive and finite, got {v}"));
            }
        }
        if let Some(s) = self.overall_scale {
            if !positive(s) {
                return Err(format!(
                    "calibration.overall_scale must be positive and finite, got {s}"
                ));
            }
        }
        Ok(())
    }
}

/// What calibration did.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationReport {
    /// Frames used.
    pub frames: usize,
    /// Per segment, its scale (the mean of its axes' scales when per axis; 1 when unchanged).
    pub segment_scale: Vec<f64>,
    /// Per segment, its scale per axis (all three equal when uniform).
    pub segment_scale_xyz: Vec<DVec3>,
    /// The subject's overall scale `s̄`.
    pub overall_scale: f64,
    /// Markers placed from measurements (the others keep their offsets).
    pub markers_placed: usize,
    /// RMS marker residual over the calibration frames after calibration, metres.
    pub rms_m: Option<f64>,
    /// Levenberg–Marquardt iterations.
    pub iterations: usize,
    /// Why the solve stopped.
    pub termination: Termination,
    /// Segments and markers that departed more than the configured limits, in words.
    pub warnings: Vec<String>,
}

/// Where each unknown of the shared vector `θ = (S, s̄, x)` sits.
#[derive(Debug, Clone)]
struct Layout {
    /// Per segment: the index of its first scale unknown, if it has any.
    scale_of: Vec<Option<usize>>,
    /// Scale unknowns per segment (1 or 3).
    axes: usize,
    /// Index of `s̄` when it is estimated.
    overall: Option<usize>,
    /// Index of marker 0's x; marker m's offset is at `markers + 3m`.
    markers: usize,
    /// Length of θ.
    len: usize,
    /// Left/right pairs of segments with scales.
    pairs: Vec<(usize, usize)>,
}

impl Layout {
    fn new(skeleton: &Skeleton, config: &CalibrationConfig) -> Self {
        let axes = if config.per_axis { 3 } else { 1 };
        let n = skeleton.segments.len();
        let mut has_content = vec![false; n];
        for (s, seg) in skeleton.segments.iter().enumerate() {
            if let Some(slot) = seg.parent.and_then(|p| has_content.get_mut(p)) {
                *slot = true;
            }
            if let JointKind::Spatial(j) = &seg.joint.kind {
                if j.child_from_frame.translation_m != DVec3::ZERO {
                    has_content[s] = true;
                }
            }
        }
        for m in &skeleton.markers {
            if let Some(slot) = has_content.get_mut(m.segment) {
                *slot = true;
            }
        }
        let mut next = 0;
        let scale_of = has_content
            .iter()
            .map(|&c| {
                c.then(|| {
                    next += axes;
                    next - axes
                })
            })
            .collect::<Vec<_>>();
        let overall = config.overall_scale.is_none().then(|| {
            next += 1;
            next - 1
        });
        let markers = next;
        let len = markers + 3 * skeleton.markers.len();
        let mut pairs = Vec::new();
        for (l, seg) in skeleton.segments.iter().enumerate() {
            if let Some(other) = mirror_name(&seg.name) {
                if let Some(r) = skeleton.segment(&other) {
                    if scale_of.get(l).copied().flatten().is_some()
                        && scale_of.get(r).copied().flatten().is_some()
                    {
                        pairs.push((l, r));
                    }
                }
            }
        }
        Self {
            scale_of,
            axes,
            overall,
            markers,
            len,
            pairs,
        }
    }

    fn overall(&self, theta: &[f64], fixed: f64) -> f64 {
        self.overall
            .and_then(|i| theta.get(i).copied())
            .unwrap_or(fixed)
    }

    /// Scale of every segment (segments without unknowns take `s̄`).
    fn scales(&self, theta: &[f64], overall: f64) -> Vec<DVec3> {
        self.scale_of
            .iter()
            .map(|p| match *p {
                Some(i) if self.axes == 3 => DVec3::new(
                    theta.get(i).copied().unwrap_or(overall),
                    theta.get(i + 1).copied().unwrap_or(overall),
                    theta.get(i + 2).copied().unwrap_or(overall),
                ),
                Some(i) => DVec3::splat(theta.get(i).copied().unwrap_or(overall)),
                None => DVec3::splat(overall),
            })
            .collect()
    }

    fn marker(&self, theta: &[f64], m: usize) -> DVec3 {
        let i = self.markers + 3 * m;
        DVec3::new(
            theta.get(i).copied().unwrap_or(0.0),
            theta.get(i + 1).copied().unwrap_or(0.0),
            theta.get(i + 2).copied().unwrap_or(0.0),
        )
    }
}

/// The name of a segment's mirror twin, if its name says its side: `Left…`/`Right…`,
/// `left…`/`right…`, `…_l`/`…_r`, `l_…`/`r_…`.
fn mirror_name(name: &str) -> Option<String> {
    for (a, b) in [("Left", "Right"), ("left", "right")] {
        if let Some(rest) = name.strip_prefix(a) {
            return Some(format!("{b}{rest}"));
        }
    }
    if let Some(rest) = name.strip_suffix("_l") {
        return Some(format!("{rest}_r"));
    }
    name.strip_prefix("l_").map(|rest| format!("r_{rest}"))
}

fn scaled_function(f: &Function, factor: f64) -> Function {
    if (factor - 1.0).abs() < f64::EPSILON {
        return f.clone();
    }
    match f {
        Function::Constant { value } => Function::Constant {
            value: value * factor,
        },
        Function::Linear { slope, intercept } => Function::Linear {
            slope: slope * factor,
            intercept: intercept * factor,
        },
        other => Function::Multiplier {
            inner: Box::new(other.clone()),
            scale: factor,
        },
    }
}

/// `nominal` with segment scales applied (see the module doc) and the given marker offsets
/// (or, with `None`, every marker's nominal offset scaled by its segment's scale).
fn apply(nominal: &Skeleton, scales: &[DVec3], markers: Option<&[DVec3]>) -> Skeleton {
    let mut sk = nominal.clone();
    for (s, (seg, nom)) in sk.segments.iter_mut().zip(&nominal.segments).enumerate() {
        let own = scales.get(s).copied().unwrap_or(DVec3::ONE);
        let Some(parent) = seg.parent else {
            continue;
        };
        let ps = scales.get(parent).copied().unwrap_or(DVec3::ONE);
        seg.joint.offset_m = nom.joint.offset_m * ps;
        if let (JointKind::Spatial(j), JointKind::Spatial(nj)) =
            (&mut seg.joint.kind, &nom.joint.kind)
        {
            j.parent_from_frame.translation_m = nj.parent_from_frame.translation_m * ps;
            j.child_from_frame.translation_m = nj.child_from_frame.translation_m * own;
            for (a, na) in j.translations.iter_mut().zip(&nj.translations) {
                // OpenSim scales a translation function by the parent's factor along its axis.
                a.function = scaled_function(&na.function, na.axis.abs().dot(ps));
            }
        }
        if let Some(e) = nom.end_site_m {
            seg.end_site_m = Some(e * own);
        }
    }
    for (m, (mk, nom)) in sk.markers.iter_mut().zip(&nominal.markers).enumerate() {
        mk.segment_from_marker_m = match markers.and_then(|x| x.get(m)) {
            Some(x) => *x,
            None => {
                nom.segment_from_marker_m * scales.get(nom.segment).copied().unwrap_or(DVec3::ONE)
            }
        };
    }
    sk
}

/// The skeleton with every segment scaled by `scales[s]` (per axis, in the segment's frame)
/// as OpenSim's scale tool scales a body: its children's joint centres, its spatial joint
/// frames and translation functions, its end site and its markers.
pub fn scale_skeleton(nominal: &Skeleton, scales: &[DVec3]) -> Skeleton {
    apply(nominal, scales, None)
}

/// The subject's overall scale: the median over pairs of markers on the same segment (at
/// least 3 cm apart on the model) of the median measured distance over `frames` divided by
/// the model distance; 1 when no pair is measured.
pub fn overall_scale_estimate(skeleton: &Skeleton, take: &MarkerTake, frames: &[usize]) -> f64 {
    let mut ratios = Vec::new();
    let n = skeleton.markers.len();
    for a in 0..n {
        for b in a + 1..n {
            let (ma, mb) = (&skeleton.markers[a], &skeleton.markers[b]);
            if ma.segment != mb.segment {
                continue;
            }
            let model = (ma.segment_from_marker_m - mb.segment_from_marker_m).length();
            if model < 0.03 {
                continue;
            }
            let mut d: Vec<f64> = frames
                .iter()
                .filter_map(|&f| {
                    let (p, _) = take.frame(f);
                    Some((p.get(a).copied().flatten()? - p.get(b).copied().flatten()?).length())
                })
                .collect();
            if let Some(med) = median(&mut d) {
                ratios.push(med / model);
            }
        }
    }
    median(&mut ratios).unwrap_or(1.0)
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let k = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[k]
    } else {
        0.5 * (v[k - 1] + v[k])
    })
}

/// Up to `count` frames spread evenly over the take among those with at least
/// `min_markers` measured markers.
pub fn spread_frames(take: &MarkerTake, count: usize, min_markers: usize) -> Vec<usize> {
    let usable: Vec<usize> = (0..take.frame_count())
        .filter(|&f| take.frame(f).0.iter().filter(|p| p.is_some()).count() >= min_markers.max(1))
        .collect();
    if usable.len() <= count {
        return usable;
    }
    (0..count)
        .map(|i| usable[(i * (usable.len() - 1)) / (count - 1).max(1)])
        .collect()
}

/// One frame's share of the normal equations.
struct FrameBlock {
    hqq: DMatrix<f64>,
    hqt: DMatrix<f64>,
    htt: DMatrix<f64>,
    gq: DVector<f64>,
    gt: DVector<f64>,
}

/// The problem's fixed parts.
struct Problem<'a> {
    nominal: &'a Skeleton,
    take: &'a MarkerTake,
    frames: Vec<usize>,
    layout: Layout,
    config: &'a CalibrationConfig,
    /// `s̄₀` (and `s̄` when fixed).
    overall0: f64,
}

impl Problem<'_> {
    fn skeleton(&self, theta: &[f64]) -> Skeleton {
        let overall = self.layout.overall(theta, self.overall0);
        let scales = self.layout.scales(theta, overall);
        let markers: Vec<DVec3> = (0..self.nominal.markers.len())
            .map(|m| self.layout.marker(theta, m))
            .collect();
        apply(self.nominal, &scales, Some(&markers))
    }

    fn observations(&self, f: usize) -> Vec<Option<(DVec3, f64)>> {
        let (p, filled) = self.take.frame(f);
        self.nominal
            .markers
            .iter()
            .enumerate()
            .map(|(m, mk)| {
                let y = p.get(m).copied().flatten()?;
                let w = if filled.get(m).copied().unwrap_or(false) {
                    self.config.ik.filled_weight
                } else {
                    1.0
                };
                Some((y, mk.weight * w * self.data_weight()))
            })
            .collect()
    }

    /// `1 / σ_y²`.
    fn data_weight(&self) -> f64 {
        1.0 / (self.config.measurement_sigma_m * self.config.measurement_sigma_m)
    }

    /// Prior residuals with their sparse Jacobian rows.
    fn priors(&self, theta: &[f64]) -> Vec<(f64, Vec<(usize, f64)>)> {
        let l = &self.layout;
        let c = self.config;
        let overall = l.overall(theta, self.overall0);
        let mut out = Vec::new();
        let ks = 1.0 / (c.scale_sigma * self.overall0);
        for p in l.scale_of.iter().flatten() {
            for a in 0..l.axes {
                let i = p + a;
                let mut row = vec![(i, ks)];
                if let Some(o) = l.overall {
                    row.push((o, -ks));
                }
                out.push((ks * (theta[i] - overall), row));
            }
        }
        let kp = 1.0 / (c.symmetry_sigma * self.overall0);
        for &(a, b) in &l.pairs {
            if let (Some(pa), Some(pb)) = (l.scale_of[a], l.scale_of[b]) {
                for k in 0..l.axes {
                    out.push((
                        kp * (theta[pa + k] - theta[pb + k]),
                        vec![(pa + k, kp), (pb + k, -kp)],
                    ));
                }
            }
        }
        let kx = 1.0 / c.marker_sigma_m;
        let scales = l.scales(theta, overall);
        for (m, mk) in self.nominal.markers.iter().enumerate() {
            let nominal = mk.segment_from_marker_m;
            let s = scales.get(mk.segment).copied().unwrap_or(DVec3::ONE);
            let x = l.marker(theta, m);
            for a in 0..3 {
                let i = l.markers + 3 * m + a;
                let mut row = vec![(i, kx)];
                match l.scale_of.get(mk.segment).copied().flatten() {
                    Some(p) => row.push((if l.axes == 3 { p + a } else { p }, -kx * nominal[a])),
                    None => {
                        if let Some(o) = l.overall {
                            row.push((o, -kx * nominal[a]));
                        }
                    }
                }
                out.push((kx * (x[a] - s[a] * nominal[a]), row));
            }
        }
        out
    }

    fn frame_cost(&self, sk: &Skeleton, f: usize, q: &[f64]) -> (f64, f64, usize) {
        let obs = self.observations(f);
        let mut world = Vec::new();
        sk.forward(q, &mut world);
        let (mut c, mut sq, mut n) = (0.0, 0.0, 0);
        for (mk, o) in sk.markers.iter().zip(&obs) {
            if let (Some((y, w)), Some(ws)) = (o, world.get(mk.segment)) {
                let d = (ws.transform_point3(mk.segment_from_marker_m) - *y).length_squared();
                c += w * d;
                sq += d;
                n += 1;
            }
        }
        for t in &self.config.ik.coordinate_tasks {
            if let Some(v) = q.get(t.coordinate) {
                c += self.data_weight() * t.weight * (v - t.value).powi(2);
            }
        }
        (c, sq, n)
    }

    fn cost(&self, theta: &[f64], poses: &[Vec<f64>]) -> f64 {
        let sk = self.skeleton(theta);
        let data: Vec<f64> = self
            .frames
            .par_iter()
            .zip(poses)
            .map(|(&f, q)| self.frame_cost(&sk, f, q).0)
            .collect();
        data.iter().sum::<f64>() + self.priors(theta).iter().map(|(r, _)| r * r).sum::<f64>()
    }

    /// Central differences of every marker's world position in the scale unknowns (and
    /// `s̄`, which moves nothing): `[param][frame][marker]`. Scales enter the kinematics
    /// through joint offsets, spatial frames and translation functions alike, so one
    /// numerical rule serves every joint kind.
    fn scale_derivatives(&self, theta: &[f64], poses: &[Vec<f64>]) -> Vec<Vec<Vec<DVec3>>> {
        let params: Vec<usize> = self
            .layout
            .scale_of
            .iter()
            .flatten()
            .flat_map(|&p| p..p + self.layout.axes)
            .collect();
        params
            .par_iter()
            .map(|&i| {
                let h = 1e-6;
                let mut plus = theta.to_vec();
                let mut minus = theta.to_vec();
                plus[i] += h;
                minus[i] -= h;
                let (sp, sm) = (self.skeleton(&plus), self.skeleton(&minus));
                let mut wp = Vec::new();
                let mut wm = Vec::new();
                poses
                    .iter()
                    .map(|q| {
                        sp.forward(q, &mut wp);
                        sm.forward(q, &mut wm);
                        let a = sp.markers_in_world(&wp);
                        let b = sm.markers_in_world(&wm);
                        a.iter()
                            .zip(&b)
                            .map(|(x, y)| (*x - *y) / (2.0 * h))
                            .collect()
                    })
                    .collect()
            })
            .collect()
    }

    #[allow(clippy::too_many_lines)]
    fn frame_block(
        &self,
        sk: &Skeleton,
        index: usize,
        q: &[f64],
        dscale: &[Vec<Vec<DVec3>>],
        scale_params: &[usize],
    ) -> FrameBlock {
        let nq = sk.dof_count();
        let np = self.layout.len;
        let f = self.frames[index];
        let obs = self.observations(f);
        let mut kin = Kinematics::default();
        kin.update(sk, q);
        let owners = sk.dof_owners();
        let mut b = FrameBlock {
            hqq: DMatrix::zeros(nq, nq),
            hqt: DMatrix::zeros(nq, np),
            htt: DMatrix::zeros(np, np),
            gq: DVector::zeros(nq),
            gt: DVector::zeros(np),
        };
        let mut jq: Vec<(usize, DVec3)> = Vec::with_capacity(nq);
        let mut jt: Vec<(usize, DVec3)> = Vec::new();
        for (m, mk) in sk.markers.iter().enumerate() {
            let (Some(Some((y, w))), Some(ws)) =
                (obs.get(m), kin.world_from_segment.get(mk.segment))
            else {
                continue;
            };
            let p = ws.transform_point3(mk.segment_from_marker_m);
            let r = p - *y;
            jq.clear();
            for (k, &(s, _)) in owners.iter().enumerate() {
                if sk.is_ancestor_or_self(s, mk.segment) {
                    let t = kin.twists.get(k).copied().unwrap_or(Twist::default());
                    jq.push((k, t.omega.cross(p) + t.v));
                }
            }
            jt.clear();
            for (j, &i) in scale_params.iter().enumerate() {
                let d = dscale[j][index][m];
                if d != DVec3::ZERO {
                    jt.push((i, d));
                }
            }
            let base = self.layout.markers + 3 * m;
            for a in 0..3 {
                jt.push((base + a, ws.matrix3.col(a)));
            }
            for &(ka, ja) in &jq {
                b.gq[ka] += w * ja.dot(r);
                for &(kb, jb) in &jq {
                    b.hqq[(ka, kb)] += w * ja.dot(jb);
                }
                for &(ib, jb) in &jt {
                    b.hqt[(ka, ib)] += w * ja.dot(jb);
                }
            }
            for &(ia, ja) in &jt {
                b.gt[ia] += w * ja.dot(r);
                for &(ib, jb) in &jt {
                    b.htt[(ia, ib)] += w * ja.dot(jb);
                }
            }
        }
        for t in &self.config.ik.coordinate_tasks {
            if let (Some(v), true) = (q.get(t.coordinate), t.coordinate < nq) {
                let w = self.data_weight() * t.weight;
                b.hqq[(t.coordinate, t.coordinate)] += w;
                b.gq[t.coordinate] += w * (v - t.value);
            }
        }
        b
    }
}

/// Damped `A + λ diag(A)` (plus a floor that keeps a gauge direction solvable).
fn damped(a: &DMatrix<f64>, lambda: f64) -> DMatrix<f64> {
    let mut out = a.clone();
    let dmax = (0..a.nrows()).fold(0.0_f64, |m, i| m.max(a[(i, i)]));
    for i in 0..a.nrows() {
        out[(i, i)] += lambda * a[(i, i)] + 1e-9 * dmax + 1e-12;
    }
    out
}

/// Calibrates `nominal` to the subject seen in `take` by the joint least-squares problem of
/// the module doc.
#[allow(clippy::too_many_lines)]
pub fn calibrate(
    nominal: &Skeleton,
    take: &MarkerTake,
    config: &CalibrationConfig,
) -> (Skeleton, CalibrationReport) {
    let frames = spread_frames(take, config.frames.max(1), config.ik.min_markers);
    let layout = Layout::new(nominal, config);
    let overall0 = config
        .overall_scale
        .unwrap_or_else(|| overall_scale_estimate(nominal, take, &frames))
        .clamp(0.2, 5.0);
    let problem = Problem {
        nominal,
        take,
        frames,
        layout,
        config,
        overall0,
    };
    let l = &problem.layout;
    // Start: everything scaled by s̄₀, markers at their scaled nominal places, poses by IK.
    let mut theta = vec![overall0; l.len];
    for (m, mk) in nominal.markers.iter().enumerate() {
        let x = mk.segment_from_marker_m * overall0;
        for a in 0..3 {
            theta[l.markers + 3 * m + a] = x[a];
        }
    }
    let start = problem.skeleton(&theta);
    let mut poses: Vec<Vec<f64>> = problem
        .frames
        .par_iter()
        .map(|&f| {
            let mut solver = Solver::new(&start, &config.ik);
            let (p, filled) = take.frame(f);
            solver.solve_frame(f, p, filled, None).0
        })
        .collect();
    let scale_params: Vec<usize> = l
        .scale_of
        .iter()
        .flatten()
        .flat_map(|&p| p..p + l.axes)
        .collect();
    let mut cost = problem.cost(&theta, &poses);
    let mut lambda = 1e-4;
    let mut iterations = 0;
    let mut termination = Termination::MaxIterations;
    if problem.frames.is_empty() {
        termination = Termination::TooFewMarkers;
    }
    while !problem.frames.is_empty() && iterations < config.max_iterations {
        iterations += 1;
        let sk = problem.skeleton(&theta);
        let dscale = problem.scale_derivatives(&theta, &poses);
        let blocks: Vec<FrameBlock> = (0..problem.frames.len())
            .into_par_iter()
            .map(|i| problem.frame_block(&sk, i, &poses[i], &dscale, &scale_params))
            .collect();
        let mut htt = DMatrix::<f64>::zeros(l.len, l.len);
        let mut gt = DVector::<f64>::zeros(l.len);
        for b in &blocks {
            htt += &b.htt;
            gt += &b.gt;
        }
        for (r, row) in problem.priors(&theta) {
            for &(i, di) in &row {
                gt[i] += di * r;
                for &(j, dj) in &row {
                    htt[(i, j)] += di * dj;
                }
            }
        }
        let mut accepted = false;
        for _ in 0..12 {
            // Schur complement: eliminate every frame's pose block.
            #[allow(clippy::type_complexity)]
            let reduced: Option<
                Vec<(DMatrix<f64>, DVector<f64>, DMatrix<f64>, DVector<f64>)>,
            > = blocks
                .par_iter()
                .map(|b| {
                    let chol = damped(&b.hqq, lambda).cholesky()?;
                    let yb = chol.solve(&b.hqt);
                    let yg = chol.solve(&b.gq);
                    Some((b.hqt.transpose() * &yb, b.hqt.transpose() * &yg, yb, yg))
                })
                .collect();
            let Some(reduced) = reduced else {
                lambda *= 10.0;
                continue;
            };
            let mut s = damped(&htt, lambda);
            let mut rhs = -&gt;
            for (sb, sg, _, _) in &reduced {
                s -= sb;
                rhs += sg;
            }
            let Some(chol) = s.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let dt = chol.solve(&rhs);
            let mut trial_theta = theta.clone();
            for (t, d) in trial_theta.iter_mut().zip(dt.iter()) {
                *t += d;
            }
            for p in &scale_params {
                trial_theta[*p] = trial_theta[*p].clamp(0.05 * overall0, 20.0 * overall0);
            }
            let trial_poses: Vec<Vec<f64>> = reduced
                .par_iter()
                .zip(&poses)
                .map(|((_, _, yb, yg), q)| {
                    // δq = −A⁻¹ (g_q + H_qθ δθ).
                    let dq = -(yg + yb * &dt);
                    let mut out: Vec<f64> = q.iter().zip(dq.iter()).map(|(a, d)| a + d).collect();
                    nominal.clamp_to_limits(&mut out);
                    out
                })
                .collect();
            let new_cost = problem.cost(&trial_theta, &trial_poses);
            if new_cost.is_finite() && new_cost < cost {
                let small = new_cost > cost * (1.0 - 1e-10);
                let step = dt.iter().fold(0.0_f64, |a, b| a.max(b.abs()));
                theta = trial_theta;
                poses = trial_poses;
                cost = new_cost;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                if small {
                    termination = Termination::CostTolerance;
                } else if step < 1e-10 {
                    termination = Termination::StepTolerance;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            termination = Termination::NoImprovement;
        }
        if termination != Termination::MaxIterations {
            break;
        }
    }
    let skeleton = problem.skeleton(&theta);
    let overall = l.overall(&theta, overall0);
    let scales = l.scales(&theta, overall);
    let (mut sq, mut n) = (0.0, 0usize);
    let mut measured = vec![false; nominal.markers.len()];
    for (&f, q) in problem.frames.iter().zip(&poses) {
        let (_, s, k) = problem.frame_cost(&skeleton, f, q);
        sq += s;
        n += k;
        for (m, p) in take.frame(f).0.iter().enumerate() {
            if p.is_some() {
                if let Some(x) = measured.get_mut(m) {
                    *x = true;
                }
            }
        }
    }
    let mut warnings = Vec::new();
    for (s, seg) in nominal.segments.iter().enumerate() {
        if l.scale_of.get(s).copied().flatten().is_none() {
            continue;
        }
        let sc = scales[s];
        let axes: &[(usize, &str)] = if l.axes == 3 {
            &[(0, " x"), (1, " y"), (2, " z")]
        } else {
            &[(0, "")]
        };
        for &(a, label) in axes {
            let ratio = sc[a] / overall - 1.0;
            if ratio.abs() > config.warn_ratio {
                warnings.push(format!(
                    "calibration: segment {}{label} scale {:.3} is {:+.0} % from the subject's overall scale {:.3} (limit ±{:.0} %): check its markers' placement",
                    seg.name,
                    sc[a],
                    ratio * 100.0,
                    overall,
                    config.warn_ratio * 100.0
                ));
            }
        }
    }
    for (m, (mk, nom)) in skeleton.markers.iter().zip(&nominal.markers).enumerate() {
        let centre =
            nom.segment_from_marker_m * scales.get(nom.segment).copied().unwrap_or(DVec3::ONE);
        let moved = (mk.segment_from_marker_m - centre).length();
        if measured.get(m).copied().unwrap_or(false) && moved > config.warn_marker_m {
            warnings.push(format!(
                "calibration: marker {} placed {:.1} mm from its nominal place on segment {} (limit {:.0} mm)",
                mk.name,
                moved * 1e3,
                nominal.segments.get(mk.segment).map_or("?", |s| s.name.as_str()),
                config.warn_marker_m * 1e3
            ));
        }
    }
    let report = CalibrationReport {
        frames: problem.frames.len(),
        segment_scale: scales
            .iter()
            .zip(&l.scale_of)
            .map(|(s, p)| {
                if p.is_some() {
                    (s.x + s.y + s.z) / 3.0
                } else {
                    1.0
                }
            })
            .collect(),
        segment_scale_xyz: scales,
        overall_scale: overall,
        markers_placed: measured.iter().filter(|&&x| x).count(),
        rms_m: (n > 0).then(|| (sq / n as f64).sqrt()),
        iterations,
        termination,
        warnings,
    };
    (skeleton, report)
}

fn solve_all(skeleton: &Skeleton, take: &MarkerTake, config: &IkConfig) -> Vec<Vec<f64>> {
    let mut solver = Solver::new(skeleton, config);
    (0..take.frame_count())
        .map(|f| {
            let (p, filled) = take.frame(f);
            solver.solve_frame(f, p, filled, None).0
        })
        .collect()
}

/// The earlier method, kept for comparison: (1) IK with the nominal skeleton on every
/// frame; (2) each joint offset scaled by the ratio of measured to model distance between
/// the centroids of its segment's and its parent's markers; (3) every marker placed at the
/// mean of its measurements in its segment's frame; steps 2–3 repeated
/// [`CalibrationConfig::rounds`] times. Biased when the markers sit differently from the
/// model's (a centroid moves with them).
pub fn calibrate_by_centroids(
    nominal: &Skeleton,
    take: &MarkerTake,
    config: &CalibrationConfig,
) -> (Skeleton, CalibrationReport) {
    let mut skeleton = nominal.clone();
    let frames = take.frame_count();
    let mut scale = vec![1.0; skeleton.segments.len()];
    let mut placed = 0;
    let mut world = Vec::new();
    for _ in 0..config.rounds.max(1) {
        // Step 2: segment scales from centroid distances.
        let poses = solve_all(&skeleton, take, &config.ik);
        let mut ratio_sum = vec![0.0; skeleton.segments.len()];
        let mut ratio_count = vec![0usize; skeleton.segments.len()];
        for (f, q) in poses.iter().enumerate() {
            skeleton.forward(q, &mut world);
            let model = skeleton.markers_in_world(&world);
            let (measured, _) = take.frame(f);
            let centroid = |seg: usize, pick: &dyn Fn(usize) -> Option<DVec3>| {
                let (mut s, mut n) = (DVec3::ZERO, 0.0);
                for (m, mk) in skeleton.markers.iter().enumerate() {
                    // Only markers measured in this frame, for both centroids alike.
                    if mk.segment == seg && measured.get(m).copied().flatten().is_some() {
                        if let Some(p) = pick(m) {
                            s += p;
                            n += 1.0;
                        }
                    }
                }
                (n > 0.0).then(|| s / n)
            };
            let meas = |m: usize| measured.get(m).copied().flatten();
            let modl = |m: usize| model.get(m).copied();
            for (s, seg) in skeleton.segments.iter().enumerate() {
                let Some(p) = seg.parent else {
                    continue;
                };
                if let (Some(a), Some(b), Some(c), Some(d)) = (
                    centroid(s, &meas),
                    centroid(p, &meas),
                    centroid(s, &modl),
                    centroid(p, &modl),
                ) {
                    let model_d = (c - d).length();
                    if model_d > 1e-3 {
                        ratio_sum[s] += (a - b).length() / model_d;
                        ratio_count[s] += 1;
                    }
                }
            }
        }
        for (s, seg) in skeleton.segments.iter_mut().enumerate() {
            if ratio_count[s] > 0 {
                let r = ratio_sum[s] / ratio_count[s] as f64;
                seg.joint.offset_m *= r;
                scale[s] *= r;
            }
        }
        // Step 3: markers placed in their segments.
        let poses = solve_all(&skeleton, take, &config.ik);
        let mut sum = vec![DVec3::ZERO; skeleton.markers.len()];
        let mut count = vec![0usize; skeleton.markers.len()];
        for (f, q) in poses.iter().enumerate() {
            skeleton.forward(q, &mut world);
            let (measured, _) = take.frame(f);
            for (m, mk) in skeleton.markers.iter().enumerate() {
                if let (Some(y), Some(w)) =
                    (measured.get(m).copied().flatten(), world.get(mk.segment))
                {
                    sum[m] += w.inverse().transform_point3(y);
                    count[m] += 1;
                }
            }
        }
        placed = 0;
        for (m, mk) in skeleton.markers.iter_mut().enumerate() {
            if count[m] > 0 {
                mk.segment_from_marker_m = sum[m] / count[m] as f64;
                placed += 1;
            }
        }
    }
    let poses = solve_all(&skeleton, take, &config.ik);
    let (mut sum2, mut n) = (0.0, 0usize);
    for (f, q) in poses.iter().enumerate() {
        skeleton.forward(q, &mut world);
        let model = skeleton.markers_in_world(&world);
        for (m, y) in take.frame(f).0.iter().enumerate() {
            if let (Some(y), Some(p)) = (y, model.get(m)) {
                sum2 += (*p - *y).length_squared();
                n += 1;
            }
        }
    }
    let report = CalibrationReport {
        frames,
        segment_scale_xyz: scale.iter().map(|&s| DVec3::splat(s)).collect(),
        segment_scale: scale,
        overall_scale: 1.0,
        markers_placed: placed,
        rms_m: (n > 0).then(|| (sum2 / n as f64).sqrt()),
        iterations: config.rounds.max(1),
        termination: Termination::MaxIterations,
        warnings: Vec::new(),
    };
    (skeleton, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::default::{from_motion, truth_coordinates};
    use crate::skeleton::ik::{joint_angle_errors, solve_take};
    use crate::synthetic::body::procedural_walk;
    use crate::synthetic::markers::plug_in_gait;

    #[test]
    fn calibration_recovers_a_larger_subject() {
        // The subject is 8 % larger than the nominal model; skin offsets stay as they are.
        let nominal_motion = procedural_walk(0.1, 120.0);
        let nominal_markers = plug_in_gait(&nominal_motion).expect("places");
        let nominal = from_motion(&nominal_motion, &nominal_markers).expect("builds");
        let mut subject = procedural_walk(2.0, 120.0);
        for j in &mut subject.joints {
            j.offset_m *= 1.08;
        }
        for p in &mut subject.root_translation_m {
            p.z *= 1.08;
        }
        let markers = plug_in_gait(&subject).expect("places");
        let truth_body = from_motion(&subject, &markers).expect("builds");
        let mut positions = Vec::new();
        for f in 0..subject.frame_count() {
            let w = subject.world_from_joints(f);
            positions.extend(
                markers
                    .iter()
                    .map(|m| Some(w[m.joint].transform_point3(m.joint_from_marker_m))),
            );
        }
        let take = MarkerTake::measured(markers.len(), 120.0, positions);
        let first = MarkerTake::measured(
            markers.len(),
            120.0,
            take.positions_m[..30 * markers.len()].to_vec(),
        );
        let (calibrated, report) =
            calibrate(&nominal.skeleton, &first, &CalibrationConfig::default());
        let mut worst_length = 0.0_f64;
        for (s, seg) in calibrated.segments.iter().enumerate().skip(1) {
            let truth = truth_body.skeleton.segments[s].joint.offset_m.length();
            worst_length = worst_length.max((seg.joint.offset_m.length() - truth).abs());
        }
        let truth: Vec<f64> = (0..subject.frame_count())
            .flat_map(|f| truth_coordinates(&truth_body, &subject, f))
            .collect();
        let before = solve_take(&nominal.skeleton, &take, &IkConfig::default());
        let after = solve_take(&calibrated, &take, &IkConfig::default());
        let (rmse_before, _) = joint_angle_errors(&nominal.skeleton, &before, &truth);
        let (rmse_after, _) = joint_angle_errors(&calibrated, &after, &truth);
        let (rms_before, _) = before.marker_rms_max_m();
        let (rms_after, _) = after.marker_rms_max_m();
        eprintln!(
            "calibration: worst segment length error {:.2} mm, calibration RMS {:.3} mm; \
             walk IK marker RMS {:.2} -> {:.2} mm, joint-angle RMSE {:.2} -> {:.2} deg",
            worst_length * 1e3,
            report.rms_m.expect("rms") * 1e3,
            rms_before.expect("rms") * 1e3,
            rms_after.expect("rms") * 1e3,
            rmse_before.to_degrees(),
            rmse_after.to_degrees()
        );
        assert_eq!(report.markers_placed, markers.len());
        assert!(rms_after.expect("rms") < 0.5 * rms_before.expect("rms"));
        assert!(rmse_after < rmse_before);
        assert!(
            worst_length < 0.02,
            "worst segment length error {worst_length} m"
        );
    }
}
