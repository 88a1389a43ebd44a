//! Gap filling: rigid-body, skeleton, pattern and spline fills, each up to its own maximum
//! gap.
//!
//! Each gap (a run of missing frames of one marker `A`) is offered to the methods in
//! `config.methods` order; the first that can fill it does, and every sample it makes is
//! flagged [`Provenance::Filled`] with its method. A gap longer than a method's
//! `max_gap_secs` is never filled by that method, and a gap no method may fill stays
//! missing. Donors are chosen from the take's own statistics (pairwise distance σ over
//! measured samples, [`LabelModel::train`]) and must be *measured* over the whole gap and
//! its reference frames, so a fill never builds on another fill.
//!
//! * **Rigid body** (gap ≤ `rigid_max_gap_secs`; bounded on at least one side): 3 to
//!   `rigid_donors` markers, in order of least distance σ to `A`, each rigid with `A` and
//!   with every donor before it (σ ≤ `rigid_max_std_m` and ≤ `rigid_max_std_ratio` times
//!   `A`'s least σ to any marker, for every pair of the set), measured
//!   at the reference frame `r` (the frame next to the gap) and over the gap, and spread
//!   off their principal line by at least `rigid_min_spread_m` (RMS). `A`'s place in the
//!   donors' configuration at `r` is averaged over up to `rigid_reference_frames` frames
//!   on that side; for each gap frame `g` the least-squares rigid motion `g_from_r` of the
//!   donors (Kabsch: minimises `Σ |g_from_r · d_r − d_g|²`) carries it to `A(g)`. With
//!   references on both sides
//!   the two estimates are blended linearly in time, so the fill meets both ends.
//! * **Skeleton** (gap ≤ `skeleton_max_gap_secs`; bounded on at least one side; only with a
//!   solved skeleton, [`SkeletonSolution`]): for each gap frame `g` the model marker `M(g)`
//!   of `A` (forward kinematics of the frame's IK solution, which did not see `A` in the
//!   gap) plus the measured-minus-model offset `A(f) − M(f)` at each edge, averaged over up
//!   to `skeleton_reference_frames` frames on that side, with `M(f)` from the frame solved
//!   again without `A` (warm-started from its solution: a solve that sees `A` leans towards
//!   it and would hide part of the offset); with both edges the offsets are
//!   blended linearly across the gap, `A(g) = M(g) + lerp(o₀, o₁, w)`, so the fill meets
//!   both ends. Every frame used must have a solve with at least
//!   [`IkConfig::min_markers`](crate::skeleton::ik::IkConfig::min_markers) markers and an
//!   RMS residual at most `skeleton_max_ik_rms_m`. By default it is tried right after the
//!   rigid body: it fills where fewer than three rigid partners are present.
//! * **Pattern** (gap ≤ `pattern_max_gap_secs`; bounded on both sides): the donor `D` of
//!   least σ measured from the frame before to the frame after the gap;
//!   `A(g) = D(g) + lerp(A(f₀) − D(f₀), A(f₁) − D(f₁), w)`.
//! * **Spline** (gap ≤ `spline_max_gap_secs`; bounded on both sides): the natural cubic
//!   spline through up to `spline_context_frames` present samples on each side of the gap,
//!   evaluated at the gap frames (linear when one sample bounds each side).

use std::ops::Range;

use glam::{DQuat, DVec3};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

use super::label::LabelModel;
use super::take::{FillMethod, Gap, MarkerTake, Provenance};
use super::{positive, TrackError};
use crate::progress::{NoProgress, Progress};
use crate::skeleton::ik::{self, IkConfig, SkeletonTake, Termination};
use crate::skeleton::Skeleton;

/// Options of gap filling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FillConfig {
    /// Methods tried for each gap, in order.
    pub methods: Vec<FillMethod>,
    /// Longest gap filled by a rigid body, seconds.
    pub rigid_max_gap_secs: f64,
    /// Longest gap filled from a pattern donor, seconds.
    pub pattern_max_gap_secs: f64,
    /// Longest gap filled by a spline, seconds.
    pub spline_max_gap_secs: f64,
    /// Longest gap filled from a solved skeleton, seconds.
    pub skeleton_max_gap_secs: f64,
    /// Frames on each side of a gap over which the measured-minus-model offset of a
    /// skeleton fill is averaged.
    pub skeleton_reference_frames: usize,
    /// Largest RMS marker residual of a frame's IK solve used by a skeleton fill, metres.
    pub skeleton_max_ik_rms_m: f64,
    /// Largest distance σ between a marker and a rigid-body donor (and between donors),
    /// metres.
    pub rigid_max_std_m: f64,
    /// Largest distance σ of a rigid-body donor as a multiple of the least σ of the marker
    /// to any marker. That least σ is the noise and skin motion of the marker's own
    /// segment; markers across a joint whose distance happens to vary little are still
    /// well above it, and a fill from them drifts with the joint angle.
    pub rigid_max_std_ratio: f64,
    /// Most donors of a rigid-body fill (at least 3 are needed).
    pub rigid_donors: usize,
    /// Smallest RMS distance of the donors from their principal line, metres.
    pub rigid_min_spread_m: f64,
    /// Frames on each side of a gap over which the marker's place among its donors is
    /// averaged.
    pub rigid_reference_frames: usize,
    /// Present samples used on each side of a spline fill.
    pub spline_context_frames: usize,
}

impl Default for FillConfig {
    fn default() -> Self {
        Self {
            methods: vec![
                FillMethod::RigidBody,
                FillMethod::Skeleton,
                FillMethod::Pattern,
                FillMethod::Spline,
            ],
            rigid_max_gap_secs: 1.0,
            pattern_max_gap_secs: 0.5,
            spline_max_gap_secs: 0.2,
            skeleton_max_gap_secs: 1.0,
            skeleton_reference_frames: 5,
            skeleton_max_ik_rms_m: 0.01,
            rigid_max_std_m: 0.005,
            rigid_max_std_ratio: 2.0,
            rigid_donors: 4,
            rigid_min_spread_m: 0.02,
            rigid_reference_frames: 10,
            spline_context_frames: 4,
        }
    }
}

impl FillConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), TrackError> {
        for (field, v) in [
            ("rigid_max_gap_secs", self.rigid_max_gap_secs),
            ("pattern_max_gap_secs", self.pattern_max_gap_secs),
            ("spline_max_gap_secs", self.spline_max_gap_secs),
            ("skeleton_max_gap_secs", self.skeleton_max_gap_secs),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TrackError::Config {
                    field,
                    what: format!("must be ≥ 0, got {v}"),
                });
            }
        }
        positive("rigid_max_std_m", self.rigid_max_std_m)?;
        positive("rigid_max_std_ratio", self.rigid_max_std_ratio)?;
        positive("rigid_min_spread_m", self.rigid_min_spread_m)?;
        positive("skeleton_max_ik_rms_m", self.skeleton_max_ik_rms_m)?;
        if self.rigid_donors < 3 {
            return Err(TrackError::Config {
                field: "rigid_donors",
                what: format!("must be at least 3, got {}", self.rigid_donors),
            });
        }
        if self.spline_context_frames == 0 {
            return Err(TrackError::Config {
                field: "spline_context_frames",
                what: "must be at least 1".into(),
            });
        }
        Ok(())
    }

    fn max_frames(&self, method: FillMethod, rate_hz: f64) -> usize {
        let secs = match method {
            FillMethod::RigidBody => self.rigid_max_gap_secs,
            FillMethod::Pattern => self.pattern_max_gap_secs,
            FillMethod::Spline => self.spline_max_gap_secs,
            FillMethod::Skeleton => self.skeleton_max_gap_secs,
            FillMethod::Imported => 0.0,
        };
        (secs * rate_hz + 1e-9).floor() as usize
    }
}

/// Counts of a fill run.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct FillReport {
    /// Gaps found (interior and at the ends).
    pub gaps: usize,
    /// Gaps filled, per method, in [`FillMethod::ALL`] order.
    pub gaps_filled: [usize; 4],
    /// Samples filled, per method, in [`FillMethod::ALL`] order.
    pub samples_filled: [usize; 4],
    /// Gaps left missing.
    pub gaps_unfilled: usize,
}

impl FillReport {
    /// Samples filled by every method.
    pub fn filled_samples(&self) -> usize {
        self.samples_filled.iter().sum()
    }
}

fn method_slot(m: FillMethod) -> usize {
    FillMethod::ALL.iter().position(|x| *x == m).unwrap_or(0)
}

/// Fills the gaps of `take` in place (see the module docs), without a skeleton.
pub fn fill_gaps(take: &mut MarkerTake, config: &FillConfig) -> Result<FillReport, TrackError> {
    fill_gaps_with(take, config, None)
}

/// Fills the gaps of `take` in place (see the module docs); `skeleton`, when given, enables
/// [`FillMethod::Skeleton`] (its markers are the take's, by index).
pub fn fill_gaps_with(
    take: &mut MarkerTake,
    config: &FillConfig,
    skeleton: Option<&SkeletonSolution>,
) -> Result<FillReport, TrackError> {
    fill_gaps_with_progress(take, config, skeleton, &NoProgress)
}

/// [`fill_gaps_with`], reporting to `progress` as stage `"fill"` in gaps (one advance per
/// gap, filled or not).
pub fn fill_gaps_with_progress(
    take: &mut MarkerTake,
    config: &FillConfig,
    skeleton: Option<&SkeletonSolution>,
    progress: &dyn Progress,
) -> Result<FillReport, TrackError> {
    config.validate()?;
    positive("rate_hz", take.rate_hz)?;
    let stats = LabelModel::train(&[take])?;
    let mut report = FillReport::default();
    // Gaps are found before any fill, so a fill never changes which gaps exist.
    let gaps: Vec<Gap> = (0..take.markers()).flat_map(|m| take.gaps(m)).collect();
    report.gaps = gaps.len();
    progress.start("fill", "gaps", gaps.len() as u64);
    for gap in gaps {
        // Counted as it begins: the loop body may `continue`/`break` out of the methods.
        progress.advance(1);
        let mut done = None;
        for &method in &config.methods {
            if gap.len > config.max_frames(method, take.rate_hz) {
                continue;
            }
            if let Some(points) = fill_gap_with(take, &stats, skeleton, gap, method, config) {
                for (k, p) in points.into_iter().enumerate() {
                    take.set(gap.marker, gap.first + k, p, Provenance::Filled(method));
                }
                done = Some(method);
                break;
            }
        }
        match done {
            Some(m) => {
                report.gaps_filled[method_slot(m)] += 1;
                report.samples_filled[method_slot(m)] += gap.len;
            }
            None => report.gaps_unfilled += 1,
        }
    }
    progress.finish();
    Ok(report)
}

/// The samples one method would put into `gap` (`None` when it cannot: too few donors,
/// an unbounded side it needs, or [`FillMethod::Skeleton`] without a skeleton), ignoring
/// the method's maximum gap. `stats` are the take's distance statistics
/// ([`LabelModel::train`] on the take).
pub fn fill_gap(
    take: &MarkerTake,
    stats: &LabelModel,
    gap: Gap,
    method: FillMethod,
    config: &FillConfig,
) -> Option<Vec<DVec3>> {
    fill_gap_with(take, stats, None, gap, method, config)
}

/// [`fill_gap`] with an optional solved skeleton for [`FillMethod::Skeleton`].
pub fn fill_gap_with(
    take: &MarkerTake,
    stats: &LabelModel,
    skeleton: Option<&SkeletonSolution>,
    gap: Gap,
    method: FillMethod,
    config: &FillConfig,
) -> Option<Vec<DVec3>> {
    match method {
        FillMethod::RigidBody => rigid_fill(take, stats, gap, config),
        FillMethod::Pattern => pattern_fill(take, stats, gap),
        FillMethod::Spline => spline_fill(take, gap, config.spline_context_frames),
        FillMethod::Skeleton => skeleton_fill(take, skeleton?, gap, config),
        FillMethod::Imported => None,
    }
}

/// A skeleton solved over a run of frames of a take: what a skeleton fill follows.
#[derive(Debug, Clone, PartialEq)]
pub struct SkeletonSolution {
    /// The skeleton (its markers are matched to the take's by name).
    pub skeleton: Skeleton,
    /// Its solution; frame `k` is take frame `first_frame + k`.
    pub solution: SkeletonTake,
    /// Take frame of the solution's first frame.
    pub first_frame: usize,
    /// The settings of the solve (used again to re-solve gap edges).
    pub ik: IkConfig,
}

impl SkeletonSolution {
    /// Solves `skeleton` on `frames` of `take` (markers matched by name; filled samples
    /// weighted by [`IkConfig::filled_weight`]).
    pub fn solve(
        skeleton: &Skeleton,
        take: &MarkerTake,
        frames: Range<usize>,
        ik: &IkConfig,
    ) -> Self {
        Self::solve_with_progress(skeleton, take, frames, ik, &NoProgress)
    }

    /// [`Self::solve`], reporting to `progress` as stage `"ik"` in frames (the frames of
    /// the range within the take; see [`ik::solve_take_with_progress`]).
    pub fn solve_with_progress(
        skeleton: &Skeleton,
        take: &MarkerTake,
        frames: Range<usize>,
        ik: &IkConfig,
        progress: &dyn Progress,
    ) -> Self {
        let frames = frames.start.min(take.frames)..frames.end.min(take.frames);
        let solution = ik::solve_take_with_progress(
            skeleton,
            &ik_take(skeleton, take, frames.clone()),
            ik,
            progress,
        );
        Self {
            skeleton: skeleton.clone(),
            solution,
            first_frame: frames.start,
            ik: ik.clone(),
        }
    }

    /// The solution's coordinates and report at take frame `frame`, when that frame was
    /// solved from enough markers.
    fn solved(&self, frame: usize) -> Option<(&[f64], &ik::FrameReport)> {
        let k = frame.checked_sub(self.first_frame)?;
        let r = self.solution.reports.get(k)?;
        let q = self.solution.frame(k);
        (r.termination != Termination::TooFewMarkers && !q.is_empty()).then_some((q, r))
    }

    /// World position of skeleton marker `marker` at coordinates `q`.
    fn model_marker(
        &self,
        q: &[f64],
        marker: usize,
        world: &mut Vec<glam::DAffine3>,
    ) -> Option<DVec3> {
        let mk = self.skeleton.markers.get(marker)?;
        self.skeleton.forward(q, world);
        world
            .get(mk.segment)
            .map(|w| w.transform_point3(mk.segment_from_marker_m))
    }
}

/// The present samples of `frames` of `take` in the skeleton's marker order, for
/// [`ik::solve_take`]; take markers the skeleton lacks are left out.
pub fn ik_take(skeleton: &Skeleton, take: &MarkerTake, frames: Range<usize>) -> ik::MarkerTake {
    let count = skeleton.markers.len();
    let n = frames.len();
    let mut positions = vec![None; n * count];
    let mut filled = vec![false; n * count];
    for (m, name) in take.names.iter().enumerate() {
        let Some(s) = skeleton.marker(name) else {
            continue;
        };
        for (k, f) in frames.clone().enumerate() {
            if let (Some(p), Some(slot), Some(fl)) = (
                take.position(m, f),
                positions.get_mut(k * count + s),
                filled.get_mut(k * count + s),
            ) {
                *slot = Some(p);
                *fl = take.provenance(m, f).fill_method().is_some();
            }
        }
    }
    ik::MarkerTake {
        marker_count: count,
        rate_hz: take.rate_hz,
        positions_m: positions,
        filled,
    }
}

fn skeleton_fill(
    take: &MarkerTake,
    sk: &SkeletonSolution,
    gap: Gap,
    config: &FillConfig,
) -> Option<Vec<DVec3>> {
    let a = gap.marker;
    let s = sk.skeleton.marker(take.names.get(a)?)?;
    let good = |r: &ik::FrameReport| r.rms_m.is_some_and(|x| x <= config.skeleton_max_ik_rms_m);
    let mut world = Vec::new();
    let end = gap.first + gap.len;
    // In the gap the solve did not see A: its model marker is the fill's shape.
    let mut gap_model = Vec::with_capacity(gap.len);
    for g in gap.first..end {
        let (q, _) = sk.solved(g).filter(|(_, r)| good(r))?;
        gap_model.push(sk.model_marker(q, s, &mut world)?);
    }
    // At the edges the solve saw A and leaned towards it; the offset is taken against the
    // frame solved again without A (warm from its solution), as in the gap.
    let mut solver = ik::Solver::new(&sk.skeleton, &sk.ik);
    let mut offset = |r: usize| -> Option<DVec3> {
        let (mut sum, mut n) = (DVec3::ZERO, 0.0_f64);
        for k in 0..config.skeleton_reference_frames.max(1) {
            let f = if r < gap.first {
                r.checked_sub(k)
            } else {
                Some(r + k).filter(|&f| f < take.frames)
            };
            let Some((f, x)) = f.and_then(|f| measured(take, a, f).map(|x| (f, x))) else {
                break;
            };
            let Some((q, _)) = sk.solved(f) else { break };
            let frame = ik_take(&sk.skeleton, take, f..f + 1);
            let mut positions = frame.positions_m;
            if let Some(slot) = positions.get_mut(s) {
                *slot = None;
            }
            let filled = frame.filled;
            let (q2, report) = solver.solve_frame(f, &positions, &filled, Some(q));
            if !good(&report) {
                break;
            }
            let Some(m) = sk.model_marker(&q2, s, &mut world) else {
                break;
            };
            sum += x - m;
            n += 1.0;
        }
        (n > 0.0).then(|| sum / n)
    };
    let before = gap
        .first
        .checked_sub(1)
        .filter(|_| gap.bounded_before)
        .and_then(|r| offset(r).map(|o| (r, o)));
    let after = gap
        .bounded_after
        .then_some(end)
        .and_then(|r| offset(r).map(|o| (r, o)));
    let offsets: Vec<DVec3> = match (before, after) {
        (Some((r0, o0)), Some((r1, o1))) => (gap.first..end)
            .map(|g| o0.lerp(o1, (g - r0) as f64 / (r1 - r0) as f64))
            .collect(),
        (Some((_, o)), None) | (None, Some((_, o))) => vec![o; gap.len],
        (None, None) => return None,
    };
    Some(gap_model.iter().zip(offsets).map(|(m, o)| *m + o).collect())
}

fn measured(take: &MarkerTake, m: usize, f: usize) -> Option<DVec3> {
    take.provenance(m, f)
        .is_measured()
        .then(|| take.position(m, f))
        .flatten()
}

/// Markers other than `a` in order of increasing distance σ to `a`, with their σ.
fn donors_by_std(stats: &LabelModel, a: usize) -> Vec<(usize, f64)> {
    let mut v: Vec<(usize, f64)> = (0..stats.names.len())
        .filter_map(|j| {
            stats
                .pair(a, j)
                .filter(|s| s.count >= 3)
                .map(|s| (j, s.std_m))
        })
        .collect();
    v.sort_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)));
    v
}

fn rigid_fill(
    take: &MarkerTake,
    stats: &LabelModel,
    gap: Gap,
    config: &FillConfig,
) -> Option<Vec<DVec3>> {
    let a = gap.marker;
    let before = gap.first.checked_sub(1).filter(|_| gap.bounded_before);
    let after = gap.bounded_after.then_some(gap.first + gap.len);
    let refs: Vec<usize> = before.into_iter().chain(after).collect();
    if refs.is_empty() || refs.iter().any(|&r| measured(take, a, r).is_none()) {
        return None;
    }
    let frames_needed = || refs.iter().copied().chain(gap.first..gap.first + gap.len);
    // Donors must be rigid with `a` and with each other: small pairwise σ alone does not
    // make a segment (a joint-centre marker keeps its distance to two segments).
    let by_std = donors_by_std(stats, a);
    let bound = by_std.first().map_or(0.0, |d| {
        (d.1 * config.rigid_max_std_ratio).min(config.rigid_max_std_m)
    });
    let mut donors: Vec<usize> = Vec::new();
    let mut members = vec![a];
    for (j, s) in by_std {
        if s > bound || donors.len() >= config.rigid_donors {
            break;
        }
        let rigid = members.iter().all(|&k| {
            stats
                .pair(j, k)
                .is_some_and(|p| p.count >= 3 && p.std_m <= bound)
        });
        if rigid && frames_needed().all(|f| measured(take, j, f).is_some()) {
            donors.push(j);
            members.push(j);
        }
    }
    if donors.len() < 3 {
        return None;
    }
    let at = |f: usize| -> Vec<DVec3> {
        donors
            .iter()
            .map(|&j| measured(take, j, f).unwrap_or_default())
            .collect()
    };
    // Nearly collinear donors leave the rotation about their line undetermined.
    if refs
        .iter()
        .any(|&r| off_line_rms_m(&at(r)) < config.rigid_min_spread_m)
    {
        return None;
    }
    // A's position in the donor configuration of the reference frame `r`, averaged over up
    // to `rigid_reference_frames` frames on that side of the gap where A and every donor
    // are measured (a rigid body keeps it constant; averaging cuts the reference noise).
    let step_away = |r: usize, k: usize| -> Option<usize> {
        if r < gap.first {
            r.checked_sub(k)
        } else {
            Some(r + k).filter(|&f| f < take.frames)
        }
    };
    let estimates: Vec<(Vec<DVec3>, usize)> = refs
        .iter()
        .map(|&r| {
            let dr = at(r);
            let mut sum = DVec3::ZERO;
            let mut count = 0.0_f64;
            for k in 0..config.rigid_reference_frames.max(1) {
                let Some(f) = step_away(r, k) else { break };
                let Some(af) = measured(take, a, f) else {
                    break;
                };
                if donors.iter().any(|&j| measured(take, j, f).is_none()) {
                    break;
                }
                let (rot, t) = kabsch(&at(f), &dr);
                sum += rot * af + t;
                count += 1.0;
            }
            let ar = sum / count.max(1.0);
            let est = (gap.first..gap.first + gap.len)
                .map(|g| {
                    let (rot, t) = kabsch(&dr, &at(g));
                    rot * ar + t
                })
                .collect();
            (est, r)
        })
        .collect();
    Some(match estimates.as_slice() {
        [(e, _)] => e.clone(),
        [(e0, r0), (e1, r1)] => e0
            .iter()
            .zip(e1)
            .enumerate()
            .map(|(k, (p0, p1))| {
                let w = (gap.first + k - r0) as f64 / (r1 - r0) as f64;
                p0.lerp(*p1, w)
            })
            .collect(),
        _ => return None,
    })
}

/// RMS distance of points from their principal line (the second singular value of the
/// centred points over `sqrt(n)`), metres.
fn off_line_rms_m(p: &[DVec3]) -> f64 {
    let n = p.len().max(1) as f64;
    let c = p.iter().copied().sum::<DVec3>() / n;
    let mut s = Matrix3::<f64>::zeros();
    for q in p {
        let d = nalgebra::Vector3::new(q.x - c.x, q.y - c.y, q.z - c.z);
        s += d * d.transpose();
    }
    let mut ev: Vec<f64> = s.symmetric_eigenvalues().iter().copied().collect();
    ev.sort_by(|a, b| b.total_cmp(a));
    (ev.get(1).copied().unwrap_or(0.0).max(0.0) / n).sqrt()
}

/// The rigid motion `(R, t)` minimising `Σ |R a_i + t − b_i|²` (Kabsch, reflection-safe).
pub fn kabsch(a: &[DVec3], b: &[DVec3]) -> (DQuat, DVec3) {
    let n = a.len().min(b.len()).max(1) as f64;
    let ca = a.iter().copied().sum::<DVec3>() / n;
    let cb = b.iter().copied().sum::<DVec3>() / n;
    let mut h = Matrix3::<f64>::zeros();
    for (p, q) in a.iter().zip(b) {
        let (p, q) = (*p - ca, *q - cb);
        h += nalgebra::Vector3::new(q.x, q.y, q.z)
            * nalgebra::Vector3::new(p.x, p.y, p.z).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return (DQuat::IDENTITY, cb - ca);
    };
    let d = (u * vt).determinant().signum();
    let r = u * Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, d)) * vt;
    let m = glam::DMat3::from_cols_array(&[
        r[(0, 0)],
        r[(1, 0)],
        r[(2, 0)],
        r[(0, 1)],
        r[(1, 1)],
        r[(2, 1)],
        r[(0, 2)],
        r[(1, 2)],
        r[(2, 2)],
    ]);
    let q = DQuat::from_mat3(&m).normalize();
    (q, cb - q * ca)
}

fn pattern_fill(take: &MarkerTake, stats: &LabelModel, gap: Gap) -> Option<Vec<DVec3>> {
    if !(gap.bounded_before && gap.bounded_after) {
        return None;
    }
    let a = gap.marker;
    let (f0, f1) = (gap.first - 1, gap.first + gap.len);
    let (a0, a1) = (measured(take, a, f0)?, measured(take, a, f1)?);
    let d = donors_by_std(stats, a)
        .into_iter()
        .map(|(j, _)| j)
        .find(|&j| (f0..=f1).all(|f| measured(take, j, f).is_some()))?;
    let (o0, o1) = (a0 - measured(take, d, f0)?, a1 - measured(take, d, f1)?);
    (gap.first..f1)
        .map(|g| {
            let w = (g - f0) as f64 / (f1 - f0) as f64;
            measured(take, d, g).map(|x| x + o0.lerp(o1, w))
        })
        .collect()
}

fn spline_fill(take: &MarkerTake, gap: Gap, context: usize) -> Option<Vec<DVec3>> {
    if !(gap.bounded_before && gap.bounded_after) {
        return None;
    }
    let a = gap.marker;
    let t = take.trajectory(a);
    let mut knots: Vec<(f64, DVec3)> = Vec::new();
    for f in (gap.first.saturating_sub(context)..gap.first).rev() {
        match t.get(f).copied().flatten() {
            Some(p) => knots.push((f as f64, p)),
            None => break,
        }
    }
    knots.reverse();
    let end = gap.first + gap.len;
    for f in end..(end + context).min(t.len()) {
        match t.get(f).copied().flatten() {
            Some(p) => knots.push((f as f64, p)),
            None => break,
        }
    }
    if knots.len() < 2 {
        return None;
    }
    let spline = NaturalCubic::new(&knots)?;
    Some((gap.first..end).map(|g| spline.at(g as f64)).collect())
}

/// A natural cubic spline through knots `(t_i, y_i)` (increasing `t`): second derivative
/// zero at both ends.
struct NaturalCubic {
    t: Vec<f64>,
    y: Vec<DVec3>,
    /// Second derivatives at the knots.
    m: Vec<DVec3>,
}

impl NaturalCubic {
    fn new(knots: &[(f64, DVec3)]) -> Option<Self> {
        let n = knots.len();
        let t: Vec<f64> = knots.iter().map(|k| k.0).collect();
        let y: Vec<DVec3> = knots.iter().map(|k| k.1).collect();
        if n < 2 || t.windows(2).any(|w| w[1] <= w[0]) {
            return None;
        }
        let mut m = vec![DVec3::ZERO; n];
        if n > 2 {
            // Thomas algorithm on the interior equations
            // h_{i-1} m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_i m_{i+1} = 6 (s_i − s_{i-1}).
            let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
            let s: Vec<DVec3> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
            let k = n - 2;
            let mut c = vec![0.0; k];
            let mut d = vec![DVec3::ZERO; k];
            for j in 0..k {
                let i = j + 1;
                let (lo, diag, up) = (h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]);
                let rhs = 6.0 * (s[i] - s[i - 1]);
                let (cp, dp) = if j == 0 {
                    (0.0, DVec3::ZERO)
                } else {
                    (c[j - 1], d[j - 1])
                };
                let denom = diag - lo * cp;
                c[j] = up / denom;
                d[j] = (rhs - lo * dp) / denom;
            }
            for j in (0..k).rev() {
                let next = if j + 1 < k { m[j + 2] } else { DVec3::ZERO };
                m[j + 1] = d[j] - c[j] * next;
            }
        }
        Some(Self { t, y, m })
    }

    fn at(&self, x: f64) -> DVec3 {
        let n = self.t.len();
        let i = self.t.partition_point(|&t| t <= x).clamp(1, n - 1) - 1;
        let h = self.t[i + 1] - self.t[i];
        let (a, b) = ((self.t[i + 1] - x) / h, (x - self.t[i]) / h);
        a * self.y[i]
            + b * self.y[i + 1]
            + ((a * a * a - a) * self.m[i] + (b * b * b - b) * self.m[i + 1]) * (h * h / 6.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving_body(frames: usize) -> (MarkerTake, Vec<DVec3>) {
        // Four markers on one rigid body that rotates and translates, plus one far marker.
        let shape = [
            DVec3::new(0.1, 0.0, 0.0),
            DVec3::new(0.0, 0.12, 0.0),
            DVec3::new(-0.08, -0.05, 0.03),
            DVec3::new(0.02, 0.03, 0.15),
        ];
        let names = ["A", "B", "C", "D"].map(String::from).to_vec();
        let mut t = MarkerTake::new(names, frames, 100.0);
        let mut truth = Vec::new();
        for f in 0..frames {
            let s = f as f64 / 100.0;
            let q = DQuat::from_rotation_z(1.5 * s) * DQuat::from_rotation_x(0.7 * s.sin());
            let o = DVec3::new(s, 0.3 * (2.0 * s).sin(), 1.0);
            for (m, p) in shape.iter().enumerate() {
                let x = o + q * *p;
                truth.push(x);
                t.set(m, f, x, Provenance::MEASURED_UNKNOWN);
            }
        }
        (t, truth)
    }

    #[test]
    fn rigid_fill_is_exact_for_a_rigid_body() {
        let (mut t, truth) = moving_body(200);
        for f in 50..100 {
            t.clear(3, f);
        }
        let r = fill_gaps(&mut t, &FillConfig::default()).expect("fills");
        assert_eq!(r.gaps_filled[method_slot(FillMethod::RigidBody)], 1);
        for f in 50..100 {
            assert_eq!(
                t.provenance(3, f),
                Provenance::Filled(FillMethod::RigidBody)
            );
            let e = t.position(3, f).expect("filled").distance(truth[f * 4 + 3]);
            assert!(e < 1e-9, "frame {f}: {e}");
        }
    }

    #[test]
    fn a_gap_longer_than_every_limit_stays_missing() {
        let (mut t, _) = moving_body(300);
        for f in 50..200 {
            t.clear(0, f);
        }
        let r = fill_gaps(&mut t, &FillConfig::default()).expect("fills");
        assert_eq!(r.gaps_unfilled, 1);
        assert!((50..200).all(|f| t.position(0, f).is_none()));
    }

    #[test]
    fn spline_reproduces_a_cubic_and_pattern_follows_its_donor() {
        let names = vec!["A".into(), "B".into()];
        let mut t = MarkerTake::new(names, 40, 100.0);
        for f in 0..40 {
            let x = f as f64 * 0.01;
            t.set(
                0,
                f,
                DVec3::new(x, x * x, 0.0),
                Provenance::MEASURED_UNKNOWN,
            );
            t.set(
                1,
                f,
                DVec3::new(x, x * x, 0.1),
                Provenance::MEASURED_UNKNOWN,
            );
        }
        for f in 10..15 {
            t.clear(0, f);
        }
        let spline_only = FillConfig {
            methods: vec![FillMethod::Spline],
            ..FillConfig::default()
        };
        let mut s = t.clone();
        fill_gaps(&mut s, &spline_only).expect("fills");
        for f in 10..15 {
            let x = f as f64 * 0.01;
            let e = s
                .position(0, f)
                .expect("filled")
                .distance(DVec3::new(x, x * x, 0.0));
            assert!(e < 2e-5, "frame {f}: {e}");
        }
        let pattern_only = FillConfig {
            methods: vec![FillMethod::Pattern],
            ..FillConfig::default()
        };
        fill_gaps(&mut t, &pattern_only).expect("fills");
        for f in 10..15 {
            let x = f as f64 * 0.01;
            let e = t
                .position(0, f)
                .expect("filled")
                .distance(DVec3::new(x, x * x, 0.0));
            assert!(e < 1e-12, "frame {f}: {e}");
            assert_eq!(t.provenance(0, f), Provenance::Filled(FillMethod::Pattern));
        }
    }

    /// The procedural walk's true markers as a take, with the default skeleton.
    fn walk(secs: f64) -> (MarkerTake, Skeleton) {
        let motion = crate::synthetic::body::procedural_walk(secs, 60.0);
        let markers = crate::synthetic::markers::plug_in_gait(&motion).expect("places");
        let body = crate::skeleton::default::from_motion(&motion, &markers).expect("builds");
        let names = markers.iter().map(|m| m.name.clone()).collect();
        let mut t = MarkerTake::new(names, motion.frame_count(), 60.0);
        for f in 0..t.frames {
            let w = motion.world_from_joints(f);
            for (k, m) in markers.iter().enumerate() {
                let p = w[m.joint].transform_point3(m.joint_from_marker_m);
                t.set(k, f, p, Provenance::MEASURED_UNKNOWN);
            }
        }
        (t, body.skeleton)
    }

    #[test]
    fn skeleton_fill_follows_the_model_with_the_edge_offsets_blended() {
        let (truth, skeleton) = walk(1.5);
        let a = truth.marker("LTIB").expect("LTIB");
        let (first, len) = (30, 40);
        // The measured marker sits off its model place by an offset that drifts from o0
        // to o1 across the gap (skin motion); the fill must meet both ends.
        let (o0, o1) = (
            DVec3::new(0.004, 0.0, -0.002),
            DVec3::new(-0.003, 0.005, 0.0),
        );
        let offset = |f: usize| {
            let w = ((f as f64 - (first - 1) as f64) / (len + 1) as f64).clamp(0.0, 1.0);
            o0.lerp(o1, w)
        };
        let mut t = truth.clone();
        for f in 0..t.frames {
            let p = truth.position(a, f).expect("present") + offset(f);
            t.set(a, f, p, Provenance::MEASURED_UNKNOWN);
        }
        for f in first..first + len {
            t.clear(a, f);
        }
        let config = FillConfig {
            methods: vec![FillMethod::Skeleton],
            ..FillConfig::default()
        };
        // Without a skeleton the method cannot fill.
        let mut plain = t.clone();
        let r = fill_gaps(&mut plain, &config).expect("fills");
        assert_eq!(r.gaps_unfilled, 1);
        let sk = SkeletonSolution::solve(&skeleton, &t, 0..t.frames, &IkConfig::default());
        let r = fill_gaps_with(&mut t, &config, Some(&sk)).expect("fills");
        assert_eq!(r.gaps_filled[method_slot(FillMethod::Skeleton)], 1, "{r:?}");
        for f in first..first + len {
            assert_eq!(t.provenance(a, f), Provenance::Filled(FillMethod::Skeleton));
            let want = truth.position(a, f).expect("present") + offset(f);
            let e = t.position(a, f).expect("filled").distance(want);
            assert!(e < 1e-6, "frame {f}: {e}");
        }
    }

    #[test]
    fn progress_counts_frames_and_gaps_and_changes_nothing() {
        let (mut t, skeleton) = walk(1.0);
        for (name, range) in [("LTIB", 10..25), ("RFIN", 30..34), ("LKNE", 0..6)] {
            let a = t.marker(name).expect("marker");
            for f in range {
                t.clear(a, f);
            }
        }
        let ik = IkConfig {
            chunk_frames: 7,
            ..IkConfig::default()
        };
        let plain_sk = SkeletonSolution::solve(&skeleton, &t, 0..t.frames, &ik);
        let mut plain = t.clone();
        let plain_r =
            fill_gaps_with(&mut plain, &FillConfig::default(), Some(&plain_sk)).expect("fills");
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let p = crate::progress::CountingProgress::new();
            let sk = pool.install(|| {
                SkeletonSolution::solve_with_progress(&skeleton, &t, 0..t.frames, &ik, &p)
            });
            assert_eq!(sk, plain_sk);
            let mut counted = t.clone();
            let r = fill_gaps_with_progress(&mut counted, &FillConfig::default(), Some(&sk), &p)
                .expect("fills");
            assert_eq!((&r, &counted), (&plain_r, &plain));
            let s = p.stages();
            let frames = t.frames as u64;
            assert_eq!(s.len(), 2);
            assert_eq!((s[0].stage.as_str(), s[0].unit.as_str()), ("ik", "frames"));
            assert_eq!(
                (s[0].done, s[0].total, s[0].finished),
                (frames, frames, true)
            );
            assert_eq!((s[1].stage.as_str(), s[1].unit.as_str()), ("fill", "gaps"));
            assert_eq!((s[1].done, s[1].total, s[1].finished), (3, 3, true));
        }
    }

    #[test]
    fn skeleton_fill_keeps_to_its_maximum_gap() {
        let (mut t, skeleton) = walk(1.5);
        let a = t.marker("RFIN").expect("RFIN");
        for f in 10..80 {
            t.clear(a, f);
        }
        let sk = SkeletonSolution::solve(&skeleton, &t, 0..t.frames, &IkConfig::default());
        let config = FillConfig {
            methods: vec![FillMethod::Skeleton],
            skeleton_max_gap_secs: 1.0,
            ..FillConfig::default()
        };
        let r = fill_gaps_with(&mut t, &config, Some(&sk)).expect("fills");
        assert_eq!(r.gaps_unfilled, 1);
        assert!((10..80).all(|f| t.position(a, f).is_none()));
        let longer = FillConfig {
            skeleton_max_gap_secs: 70.0 / 60.0,
            ..config
        };
        let r = fill_gaps_with(&mut t, &longer, Some(&sk)).expect("fills");
        assert_eq!(r.samples_filled[method_slot(FillMethod::Skeleton)], 70);
    }

    #[test]
    fn natural_spline_interpolates_its_knots() {
        let knots: Vec<(f64, DVec3)> = [0.0, 1.0, 2.5, 4.0]
            .iter()
            .map(|&t: &f64| (t, DVec3::new(t.sin(), t * t, 1.0)))
            .collect();
        let s = NaturalCubic::new(&knots).expect("increasing");
        for (t, y) in &knots {
            assert!(s.at(*t).distance(*y) < 1e-12);
        }
    }
}
