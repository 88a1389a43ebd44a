//! Gap filling that picks, for each gap, the method expected to be most accurate on it.
//!
//! Each gap (a run of missing frames of one marker `A`) is offered to every method of
//! `config.methods` whose maximum gap it does not exceed. A method that can fill it is then
//! *tried on the same take*: stretches of `A` of the gap's length, measured, near the gap
//! (up to `estimate_trials`, alternately before and after it, within
//! `estimate_window_secs`) are held back one at a time, filled by the method, and compared
//! with what was measured there. The method's estimated error on the gap is the RMS of its
//! errors on those stretches, each weighted by how like the gap's the motion of the
//! marker's partners is over it (`estimate_speed_width`: a stretch where the partners move
//! twice as fast or as slow as over the gap weighs 0.38 of one in the same motion); the
//! gap takes the method of least estimate, and is filled only
//! when that estimate is at most `max_error_m` (otherwise it stays missing and the report
//! says why). Every sample made is flagged [`Provenance::Filled`] with its method and
//! carries the estimate ([`MarkerTake::fill_error_m`]).
//!
//! Every method reads only *measured* samples, so a fill never builds on another fill and
//! the outcome of a gap does not depend on the order gaps are filled in; gaps are decided
//! in parallel and the result is the same for any thread count. Memory and time are per
//! gap: a method reads the frames within its own window of the gap (the PCA training
//! window, the rigid context, the estimation window).
//!
//! * **Rigid body** ([`FillMethod::RigidBody`], `rigid`): partners of `A` are the markers
//!   whose distance to `A` varied least (σ ≤ `rigid_max_std_m`, and ≤ `rigid_max_std_ratio`
//!   times the least such σ, floored at `rigid_std_floor_m`) over up to
//!   `rigid_context_secs` of measured frames on each side of the gap, and that are as
//!   rigid with each other. At each gap frame the first `rigid_donors` partners measured
//!   there (at least 3, spread off their line by `rigid_min_spread_m`) carry `A` from each
//!   side's reference frames by their least-squares rigid motion (Kabsch); the two sides'
//!   estimates are blended linearly in time, so the fill meets both ends. The partners may
//!   differ from frame to frame.
//! * **PCA** ([`FillMethod::Pca`], `pca`): a low-rank linear model of the whole marker set
//!   (Federolf 2013; Gløersen & Federolf 2016), trained on the frames of the take near the
//!   gap where `A` and its donors (the markers measured over the gap of least distance σ
//!   to `A`, as many as each count of `pca_donors`, the count of least estimate winning)
//!   are all measured. Each frame is first brought to the donors'
//!   configuration at the gap edge by their rigid motion (so the model describes posture,
//!   not place and heading); `A` is regressed on the principal components of the donors
//!   that hold `pca_variance` of their variance (principal-component regression:
//!   minimises `Σ_f |a_f − ā − Bᵀ Pᵀ(x_f − x̄)|²` over `B`). The fill is the model's `A`,
//!   carried back to the world, plus its residual at the gap edges (averaged over
//!   `pca_reference_frames` frames per side) blended across the gap.
//! * **Skeleton** ([`FillMethod::Skeleton`], `skeleton`; only with a solved skeleton,
//!   [`SkeletonSolution`]): the model marker `M(g)` of `A` plus the measured-minus-model
//!   offset `A(f) − M(f)` at each edge, averaged over `skeleton_reference_frames` frames
//!   (solved again without `A`), blended across the gap. It runs only where the marker
//!   fits its model around the gap: the offsets on each side scatter about their mean by
//!   at most `skeleton_max_fit_m` RMS (the marker's own fit, not the solve's overall
//!   residual).
//! * **Pattern** ([`FillMethod::Pattern`], `classic`; bounded on both sides): the donor `D`
//!   of least σ measured from the frame before to the frame after the gap;
//!   `A(g) = D(g) + lerp(A(f₀) − D(f₀), A(f₁) − D(f₁), w)`.
//! * **Spline** ([`FillMethod::Spline`], `classic`; bounded on both sides): the natural
//!   cubic spline through up to `spline_context_frames` measured samples on each side.
//!
//! The estimate is an honest figure only as far as the held-back stretches are like the
//! gap: a gap in a fast movement next to slow ones is estimated low. A skeleton solved
//! with `A` visible in a held-back stretch leans towards it there, so its estimate is
//! optimistic.

mod classic;
mod pca;
mod rigid;
mod skeleton;

use std::ops::Range;

use glam::{DQuat, DVec3};
use nalgebra::Matrix3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::label::LabelModel;
use super::take::{FillMethod, Gap, MarkerTake};
use super::{positive, TrackError};
use crate::progress::{NoProgress, Progress};

pub use skeleton::{ik_take, SkeletonSolution};

/// Options of gap filling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FillConfig {
    /// Methods offered each gap; the one of least estimated error fills it (ties: the
    /// first listed).
    pub methods: Vec<FillMethod>,
    /// Longest gap filled at all, seconds.
    pub max_gap_secs: f64,
    /// Largest estimated RMS error of a fill, metres; a gap whose best estimate is above
    /// it stays missing.
    pub max_error_m: f64,
    /// Longest gap filled by a rigid body, seconds.
    pub rigid_max_gap_secs: f64,
    /// Longest gap filled by the PCA model, seconds.
    pub pca_max_gap_secs: f64,
    /// Longest gap filled from a pattern donor, seconds.
    pub pattern_max_gap_secs: f64,
    /// Longest gap filled by a spline, seconds.
    pub spline_max_gap_secs: f64,
    /// Longest gap filled from a solved skeleton, seconds.
    pub skeleton_max_gap_secs: f64,
    /// Held-back stretches a method is tried on to estimate its error on a gap.
    pub estimate_trials: usize,
    /// Measured frames kept between a held-back stretch and anything missing of its
    /// marker (the methods' context at the stretch's edges).
    pub estimate_context_frames: usize,
    /// Held-back stretches are taken within this many seconds of the gap.
    pub estimate_window_secs: f64,
    /// Width `s` of the weight `exp(−d² / 2s²)` a held-back stretch has in the estimate,
    /// `d` the natural log of the ratio of the gap's partners' mean speed over the gap to
    /// theirs over the stretch (0: every stretch weighs the same).
    pub estimate_speed_width: f64,
    /// Frames on each side of a gap over which the measured-minus-model offset of a
    /// skeleton fill is averaged.
    pub skeleton_reference_frames: usize,
    /// Largest RMS scatter of a marker's measured-minus-model offsets about their mean,
    /// on either side of a gap, for a skeleton fill, metres.
    pub skeleton_max_fit_m: f64,
    /// Largest distance σ between a marker and a rigid-body partner (and between
    /// partners), metres, over the frames around the gap.
    pub rigid_max_std_m: f64,
    /// Largest distance σ of a rigid-body partner as a multiple of the least σ of the
    /// marker to any marker around the gap. That least σ is the noise and skin motion of
    /// the marker's own segment; markers across a joint whose distance happens to vary
    /// little are still well above it, and a fill from them drifts with the joint angle.
    pub rigid_max_std_ratio: f64,
    /// Floor of the ratio bound above, metres (markers on a solid body have σ of
    /// hundredths of a millimetre, below which the ratio would exclude their peers).
    pub rigid_std_floor_m: f64,
    /// Measured frames on each side of a gap over which partners' rigidity is measured,
    /// seconds.
    pub rigid_context_secs: f64,
    /// Most partners of a rigid-body fill considered.
    pub rigid_partners: usize,
    /// Most partners used at one frame (at least 3 are needed).
    pub rigid_donors: usize,
    /// Smallest RMS distance of the donors from their principal line, metres.
    pub rigid_min_spread_m: f64,
    /// Frames on each side of a gap from which the marker is carried by its partners.
    pub rigid_reference_frames: usize,
    /// Donor counts a PCA fill is built with (the donors of least distance σ to the
    /// marker); each is tried on the held-back stretches and the count of least estimate
    /// fills (fewer donors: a model of the marker's own neighbourhood; more: of the
    /// whole set).
    pub pca_donors: Vec<usize>,
    /// Training frames of a PCA fill are taken within this many seconds of the gap.
    pub pca_window_secs: f64,
    /// Most training frames of a PCA fill (evenly thinned beyond).
    pub pca_max_training_frames: usize,
    /// Fewest training frames of a PCA fill.
    pub pca_min_training_frames: usize,
    /// Share of the donors' variance held by the principal components kept.
    pub pca_variance: f64,
    /// Frames on each side of a gap over which the PCA model's residual is averaged.
    pub pca_reference_frames: usize,
    /// Measured samples used on each side of a spline fill.
    pub spline_context_frames: usize,
}

impl Default for FillConfig {
    fn default() -> Self {
        Self {
            methods: vec![
                FillMethod::RigidBody,
                FillMethod::Pca,
                FillMethod::Skeleton,
                FillMethod::Pattern,
                FillMethod::Spline,
            ],
            max_gap_secs: 1.0,
            max_error_m: 0.010,
            rigid_max_gap_secs: 1.0,
            pca_max_gap_secs: 1.0,
            pattern_max_gap_secs: 1.0,
            spline_max_gap_secs: 0.5,
            skeleton_max_gap_secs: 1.0,
            estimate_trials: 4,
            estimate_context_frames: 5,
            estimate_window_secs: 10.0,
            estimate_speed_width: 0.5,
            skeleton_reference_frames: 5,
            skeleton_max_fit_m: 0.005,
            rigid_max_std_m: 0.005,
            rigid_max_std_ratio: 2.0,
            rigid_std_floor_m: 0.001,
            rigid_context_secs: 1.0,
            rigid_partners: 6,
            rigid_donors: 4,
            rigid_min_spread_m: 0.02,
            rigid_reference_frames: 10,
            pca_donors: vec![6, 12, 24],
            pca_window_secs: 10.0,
            pca_max_training_frames: 400,
            pca_min_training_frames: 20,
            pca_variance: 0.9999,
            pca_reference_frames: 5,
            spline_context_frames: 4,
        }
    }
}

impl FillConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), TrackError> {
        for (field, v) in [
            ("max_gap_secs", self.max_gap_secs),
            ("rigid_max_gap_secs", self.rigid_max_gap_secs),
            ("pca_max_gap_secs", self.pca_max_gap_secs),
            ("pattern_max_gap_secs", self.pattern_max_gap_secs),
            ("spline_max_gap_secs", self.spline_max_gap_secs),
            ("skeleton_max_gap_secs", self.skeleton_max_gap_secs),
            ("estimate_window_secs", self.estimate_window_secs),
            ("estimate_speed_width", self.estimate_speed_width),
            ("pca_window_secs", self.pca_window_secs),
            ("rigid_context_secs", self.rigid_context_secs),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TrackError::Config {
                    field,
                    what: format!("must be ≥ 0, got {v}"),
                });
            }
        }
        positive("max_error_m", self.max_error_m)?;
        positive("rigid_max_std_m", self.rigid_max_std_m)?;
        positive("rigid_max_std_ratio", self.rigid_max_std_ratio)?;
        positive("rigid_std_floor_m", self.rigid_std_floor_m)?;
        positive("rigid_min_spread_m", self.rigid_min_spread_m)?;
        positive("skeleton_max_fit_m", self.skeleton_max_fit_m)?;
        if !(self.pca_variance > 0.0 && self.pca_variance <= 1.0) {
            return Err(TrackError::Config {
                field: "pca_variance",
                what: format!("must be in (0, 1], got {}", self.pca_variance),
            });
        }
        for (field, v, least) in [
            ("rigid_donors", self.rigid_donors, 3),
            ("rigid_partners", self.rigid_partners, 3),
            (
                "pca_donors",
                self.pca_donors.iter().copied().min().unwrap_or(0),
                3,
            ),
            ("pca_min_training_frames", self.pca_min_training_frames, 2),
            ("spline_context_frames", self.spline_context_frames, 1),
            ("estimate_trials", self.estimate_trials, 1),
            ("estimate_context_frames", self.estimate_context_frames, 1),
        ] {
            if v < least {
                return Err(TrackError::Config {
                    field,
                    what: format!("must be at least {least}, got {v}"),
                });
            }
        }
        if self.pca_max_training_frames < self.pca_min_training_frames {
            return Err(TrackError::Config {
                field: "pca_max_training_frames",
                what: format!(
                    "must be at least pca_min_training_frames ({}), got {}",
                    self.pca_min_training_frames, self.pca_max_training_frames
                ),
            });
        }
        Ok(())
    }

    fn max_frames(&self, method: FillMethod, rate_hz: f64) -> usize {
        let secs = match method {
            FillMethod::RigidBody => self.rigid_max_gap_secs,
            FillMethod::Pca => self.pca_max_gap_secs,
            FillMethod::Pattern => self.pattern_max_gap_secs,
            FillMethod::Spline => self.spline_max_gap_secs,
            FillMethod::Skeleton => self.skeleton_max_gap_secs,
            FillMethod::Imported => 0.0,
        };
        secs_to_frames(secs.min(self.max_gap_secs), rate_hz)
    }
}

fn secs_to_frames(secs: f64, rate_hz: f64) -> usize {
    (secs * rate_hz + 1e-9).floor() as usize
}

/// Why a gap was left missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LeftOpen {
    /// Longer than every method's maximum gap.
    TooLong,
    /// No method could fill it (too few donors, no measured sample on a side it needs).
    NoMethod,
    /// Methods could fill it, but none could be tried on a held-back stretch of the
    /// marker, so no error could be estimated.
    NoEstimate,
    /// The least estimated error is above `max_error_m`.
    EstimateTooHigh,
}

/// One method's estimate for one gap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MethodEstimate {
    /// The method.
    pub method: FillMethod,
    /// RMS error over its held-back trials, metres (`None` when no trial could be filled).
    pub estimated_error_m: Option<f64>,
    /// Held-back stretches it filled.
    pub trials: usize,
}

/// What became of one gap.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GapOutcome {
    /// The gap.
    pub gap: Gap,
    /// The method that filled it.
    pub method: Option<FillMethod>,
    /// The filling method's estimated RMS error, metres (the least estimate when it was
    /// left open for being too high).
    pub estimated_error_m: Option<f64>,
    /// Why it was left missing.
    pub left_open: Option<LeftOpen>,
    /// Every method that could fill it, with its estimate.
    pub estimates: Vec<MethodEstimate>,
}

/// Counts of a fill run, and every gap's outcome.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FillReport {
    /// Gaps found (interior and at the ends).
    pub gaps: usize,
    /// Gaps filled, per method, in [`FillMethod::ALL`] order.
    pub gaps_filled: [usize; 5],
    /// Samples filled, per method, in [`FillMethod::ALL`] order.
    pub samples_filled: [usize; 5],
    /// Gaps left missing.
    pub gaps_unfilled: usize,
    /// Every gap, in marker then frame order.
    pub outcomes: Vec<GapOutcome>,
}

impl FillReport {
    /// Samples filled by every method.
    pub fn filled_samples(&self) -> usize {
        self.samples_filled.iter().sum()
    }

    /// The RMS of the estimated errors over the filled samples, metres.
    pub fn estimated_rmse_m(&self) -> Option<f64> {
        let (mut s2, mut n) = (0.0, 0usize);
        for o in &self.outcomes {
            if let (Some(_), Some(e)) = (o.method, o.estimated_error_m) {
                s2 += e * e * o.gap.len as f64;
                n += o.gap.len;
            }
        }
        (n > 0).then(|| (s2 / n as f64).sqrt())
    }

    /// Gaps left open for `why`.
    pub fn left_open(&self, why: LeftOpen) -> usize {
        self.outcomes
            .iter()
            .filter(|o| o.left_open == Some(why))
            .count()
    }
}

/// Slot of `m` in [`FillReport`] counts ([`FillMethod::ALL`] order).
pub fn method_slot(m: FillMethod) -> usize {
    FillMethod::ALL.iter().position(|x| *x == m).unwrap_or(0)
}

/// Fills the gaps of `take` in place (see the module docs), without a skeleton.
pub fn fill_gaps(take: &mut MarkerTake, config: &FillConfig) -> Result<FillReport, TrackError> {
    fill_gaps_with(take, config, None)
}

/// Fills the gaps of `take` in place (see the module docs); `skeleton`, when given, enables
/// [`FillMethod::Skeleton`] (its markers are the take's, by name).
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
    let stats = LabelModel::train(&[&*take])?;
    // Gaps are found before any fill, so a fill never changes which gaps exist.
    let gaps: Vec<Gap> = (0..take.markers()).flat_map(|m| take.gaps(m)).collect();
    progress.start("fill", "gaps", gaps.len() as u64);
    let decided: Vec<(GapOutcome, Option<Vec<DVec3>>)> = {
        let ctx = Ctx {
            view: View::of(take),
            stats: &stats,
            skeleton,
            config,
        };
        gaps.par_iter()
            .map(|&gap| {
                let d = decide(&ctx, gap);
                progress.advance(1);
                d
            })
            .collect()
    };
    let mut report = FillReport {
        gaps: gaps.len(),
        ..FillReport::default()
    };
    for (outcome, points) in decided {
        if let (Some(m), Some(points)) = (outcome.method, points) {
            for (k, p) in points.into_iter().enumerate() {
                take.set_filled(
                    outcome.gap.marker,
                    outcome.gap.first + k,
                    p,
                    m,
                    outcome.estimated_error_m,
                );
            }
            report.gaps_filled[method_slot(m)] += 1;
            report.samples_filled[method_slot(m)] += outcome.gap.len;
        } else {
            report.gaps_unfilled += 1;
        }
        report.outcomes.push(outcome);
    }
    progress.finish();
    Ok(report)
}

/// The decision for one gap of `take` (see the module docs) and the samples that fill it,
/// without changing the take. `stats` are the take's distance statistics
/// ([`LabelModel::train`] on the take).
pub fn decide_gap(
    take: &MarkerTake,
    stats: &LabelModel,
    skeleton: Option<&SkeletonSolution>,
    gap: Gap,
    config: &FillConfig,
) -> (GapOutcome, Option<Vec<DVec3>>) {
    let ctx = Ctx {
        view: View::of(take),
        stats,
        skeleton,
        config,
    };
    decide(&ctx, gap)
}

/// The samples one method would put into `gap` (`None` when it cannot: too few donors,
/// an unbounded side it needs, or [`FillMethod::Skeleton`] without a skeleton), ignoring
/// the method's maximum gap and error estimate. `stats` are the take's distance
/// statistics ([`LabelModel::train`] on the take).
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
    let ctx = Ctx {
        view: View::of(take),
        stats,
        skeleton,
        config,
    };
    run(&ctx, gap, method)
}

/// The measured samples of a take as a fill sees them, with one stretch of one marker
/// held back (a trial).
#[derive(Debug, Clone, Copy)]
pub(crate) struct View<'a> {
    take: &'a MarkerTake,
    /// `(marker, first, end)` held back.
    hidden: Option<(usize, usize, usize)>,
}

impl<'a> View<'a> {
    fn of(take: &'a MarkerTake) -> Self {
        Self { take, hidden: None }
    }

    fn hiding(self, marker: usize, frames: Range<usize>) -> Self {
        Self {
            take: self.take,
            hidden: Some((marker, frames.start, frames.end)),
        }
    }

    /// A measured sample (not filled, not held back).
    fn measured(&self, m: usize, f: usize) -> Option<DVec3> {
        if let Some((hm, a, b)) = self.hidden {
            if hm == m && (a..b).contains(&f) {
                return None;
            }
        }
        self.take
            .provenance(m, f)
            .is_measured()
            .then(|| self.take.position(m, f))
            .flatten()
    }

    fn frames(&self) -> usize {
        self.take.frames
    }

    fn markers(&self) -> usize {
        self.take.markers()
    }

    fn rate_hz(&self) -> f64 {
        self.take.rate_hz
    }
}

/// What every method reads.
#[derive(Clone, Copy)]
pub(crate) struct Ctx<'a> {
    view: View<'a>,
    stats: &'a LabelModel,
    skeleton: Option<&'a SkeletonSolution>,
    config: &'a FillConfig,
}

fn run(ctx: &Ctx, gap: Gap, method: FillMethod) -> Option<Vec<DVec3>> {
    match method {
        FillMethod::RigidBody => rigid::fill(ctx, gap),
        FillMethod::Pca => pca::fill(ctx, gap),
        FillMethod::Pattern => classic::pattern_fill(ctx, gap),
        FillMethod::Spline => classic::spline_fill(ctx, gap),
        FillMethod::Skeleton => skeleton::fill(ctx, gap),
        FillMethod::Imported => None,
    }
}

fn decide(ctx: &Ctx, gap: Gap) -> (GapOutcome, Option<Vec<DVec3>>) {
    let config = ctx.config;
    let mut outcome = GapOutcome {
        gap,
        method: None,
        estimated_error_m: None,
        left_open: None,
        estimates: Vec::new(),
    };
    let rate = ctx.view.rate_hz();
    let mut methods: Vec<FillMethod> = Vec::new();
    for &m in &config.methods {
        if !methods.contains(&m) && gap.len <= config.max_frames(m, rate) {
            methods.push(m);
        }
    }
    if methods.is_empty() {
        outcome.left_open = Some(LeftOpen::TooLong);
        return (outcome, None);
    }
    let trials = Trials::for_gap(&ctx.view, ctx.stats, gap, config);
    let mut best: Option<(f64, FillMethod, Vec<DVec3>)> = None;
    // The PCA fill's donor counts are variants of one method: each is estimated, the
    // least estimate stands for the method.
    let variants: Vec<FillConfig> = config
        .pca_donors
        .iter()
        .map(|&k| FillConfig {
            pca_donors: vec![k],
            ..config.clone()
        })
        .collect();
    for m in methods {
        let mut method_best: Option<(Option<f64>, usize, Vec<DVec3>)> = None;
        let configs: Vec<&FillConfig> = if m == FillMethod::Pca {
            variants.iter().collect()
        } else {
            vec![config]
        };
        for c in configs {
            let v = Ctx { config: c, ..*ctx };
            let Some(points) = run(&v, gap, m) else {
                continue;
            };
            let (estimate, n) = trials.estimate(&v, m);
            let better = match (&method_best, estimate) {
                (None, _) | (Some((None, _, _)), Some(_)) => true,
                (Some((Some(b), _, _)), Some(e)) => e < *b,
                _ => false,
            };
            if better {
                method_best = Some((estimate, n, points));
            }
        }
        let Some((estimate, n, points)) = method_best else {
            continue;
        };
        outcome.estimates.push(MethodEstimate {
            method: m,
            estimated_error_m: estimate,
            trials: n,
        });
        if let Some(e) = estimate {
            if best.as_ref().is_none_or(|b| e < b.0) {
                best = Some((e, m, points));
            }
        }
    }
    match best {
        None if outcome.estimates.is_empty() => {
            outcome.left_open = Some(LeftOpen::NoMethod);
            (outcome, None)
        }
        None => {
            outcome.left_open = Some(LeftOpen::NoEstimate);
            (outcome, None)
        }
        Some((e, _, _)) if e > config.max_error_m => {
            outcome.estimated_error_m = Some(e);
            outcome.left_open = Some(LeftOpen::EstimateTooHigh);
            (outcome, None)
        }
        Some((e, m, points)) => {
            outcome.estimated_error_m = Some(e);
            outcome.method = Some(m);
            (outcome, Some(points))
        }
    }
}

/// The held-back stretches that estimate a method's error on a gap: of the gap's length
/// where the marker has room for them; else (a long gap in a short take) of the longest of
/// `L/2`, `L/4`, … that has room (`l`) and of half that (`l/2`), whose errors are
/// extrapolated to the gap's length by the growth they show,
/// `e(L) = e(l) · (L / l)^p` with `p = log(e(l) / e(l/2)) / log 2` clamped to
/// `[GROWTH_MIN, GROWTH_MAX]` (`GROWTH_MAX` when only `l` could be filled).
enum Trials {
    Full(Vec<Trial>),
    Shorter {
        /// The gap's length.
        len: usize,
        /// The longer stretches' length and the stretches.
        longer: (usize, Vec<Trial>),
        /// The shorter stretches' length and the stretches.
        shorter: (usize, Vec<Trial>),
    },
}

/// A held-back stretch and its weight in the estimate.
#[derive(Debug, Clone, Copy)]
struct Trial {
    stretch: Gap,
    weight: f64,
}

/// Least growth exponent of an extrapolated estimate: errors at least proportional to
/// the gap's length (drift of a model from its edges).
const GROWTH_MIN: f64 = 1.0;
/// Largest growth exponent (a spline's error grows as the cube of the gap at worst).
const GROWTH_MAX: f64 = 3.0;
/// Shortest stretch an estimate may be extrapolated from, frames.
const SHORTER_TRIALS_MIN_FRAMES: usize = 4;

impl Trials {
    fn for_gap(view: &View, stats: &LabelModel, gap: Gap, config: &FillConfig) -> Self {
        let weigh = |len: usize| weighted_trials(view, stats, gap, len, config);
        let full = weigh(gap.len);
        if !full.is_empty() {
            return Self::Full(full);
        }
        let mut l = gap.len / 2;
        while l / 2 >= SHORTER_TRIALS_MIN_FRAMES {
            let longer = weigh(l);
            if !longer.is_empty() {
                return Self::Shorter {
                    len: gap.len,
                    longer: (l, longer),
                    shorter: (l / 2, weigh(l / 2)),
                };
            }
            l /= 2;
        }
        Self::Full(Vec::new())
    }

    /// A method's estimated RMS error on the gap and the trials it filled.
    fn estimate(&self, ctx: &Ctx, method: FillMethod) -> (Option<f64>, usize) {
        match self {
            Self::Full(t) => estimate(ctx, t, method),
            Self::Shorter {
                len,
                longer,
                shorter,
            } => {
                let (Some(h), n) = estimate(ctx, &longer.1, method) else {
                    return (None, 0);
                };
                let (q, m) = estimate(ctx, &shorter.1, method);
                let (l, lh, lq) = (*len as f64, longer.0 as f64, shorter.0 as f64);
                let p = q
                    .filter(|q| *q > 0.0 && h > 0.0)
                    .map_or(GROWTH_MAX, |q| (h / q).ln() / (lh / lq).ln())
                    .clamp(GROWTH_MIN, GROWTH_MAX);
                (Some(h * (l / lh).powf(p)), n + m)
            }
        }
    }
}

/// Stretches of the gap's marker, `len` frames long, measured with
/// `estimate_context_frames` measured frames on each side, alternately the nearest before
/// and after the gap, not overlapping one another, within `estimate_window_secs`; each as a
/// gap bounded like the real one.
fn trial_stretches(view: &View, gap: Gap, len: usize, config: &FillConfig) -> Vec<Gap> {
    let (a, c) = (gap.marker, config.estimate_context_frames);
    if len == 0 {
        return Vec::new();
    }
    let frames = view.frames();
    let w = (config.estimate_window_secs * view.rate_hz()).round() as usize;
    let lo = gap.first.saturating_sub(w);
    let hi = (gap.first + gap.len + w).min(frames);
    // Measured-sample prefix counts over the window: a stretch test is O(1).
    let mut prefix = Vec::with_capacity(hi - lo + 1);
    prefix.push(0usize);
    for f in lo..hi {
        let last = prefix.last().copied().unwrap_or(0);
        prefix.push(last + usize::from(view.measured(a, f).is_some()));
    }
    let all_measured = |s: usize, e: usize| -> bool {
        // frames s..e, within lo..hi
        s >= lo && e <= hi && s <= e && {
            let (i, j) = (s - lo, e - lo);
            matches!((prefix.get(j), prefix.get(i)), (Some(x), Some(y)) if x - y == e - s)
        }
    };
    // A trial at `s` (frames s..s+len) needs context on the sides the real gap has.
    let ok = |s: usize| -> bool {
        let before = if gap.bounded_before { c } else { 0 };
        let after = if gap.bounded_after { c } else { 0 };
        s >= before && all_measured(s - before, s + len + after)
    };
    let end = gap.first + gap.len;
    let mut out = Vec::new();
    // Cursors: the next start to try before (moving down) and after (moving up).
    let mut down = gap.first.checked_sub(c + len);
    let mut up = Some(end + c).filter(|&s| s + len <= hi);
    while out.len() < config.estimate_trials && (down.is_some() || up.is_some()) {
        for side in [0, 1] {
            if out.len() >= config.estimate_trials {
                break;
            }
            let cursor = if side == 0 { &mut down } else { &mut up };
            while let Some(s) = *cursor {
                if s < lo || s + len > hi {
                    *cursor = None;
                    break;
                }
                if ok(s) {
                    out.push(Gap {
                        marker: a,
                        first: s,
                        len,
                        bounded_before: gap.bounded_before,
                        bounded_after: gap.bounded_after,
                    });
                    // The next trial leaves this one and its context alone.
                    *cursor = if side == 0 {
                        s.checked_sub(len + c)
                    } else {
                        Some(s + len + c)
                    };
                    break;
                }
                *cursor = if side == 0 {
                    s.checked_sub(1)
                } else {
                    Some(s + 1)
                };
            }
        }
    }
    out
}

/// A method's RMS error on one held-back stretch (`None` when it cannot fill it).
fn trial_error(ctx: &Ctx, t: Gap, method: FillMethod) -> Option<f64> {
    let range = t.first..t.first + t.len;
    let trial = Ctx {
        view: ctx.view.hiding(t.marker, range.clone()),
        ..*ctx
    };
    let points = run(&trial, t, method)?;
    let (mut s2, mut n) = (0.0, 0usize);
    for (p, f) in points.iter().zip(range) {
        if let Some(truth) = ctx.view.measured(t.marker, f) {
            s2 += p.distance_squared(truth);
            n += 1;
        }
    }
    (n > 0).then(|| (s2 / n as f64).sqrt())
}

/// A method's weighted RMS error over the held-back `trials` it can fill,
/// `sqrt(Σ w_t e_t² / Σ w_t)` with `e_t` its RMS error on stretch `t`, and their number.
fn estimate(ctx: &Ctx, trials: &[Trial], method: FillMethod) -> (Option<f64>, usize) {
    let (mut s2, mut w, mut filled) = (0.0, 0.0, 0usize);
    for t in trials {
        let Some(e) = trial_error(ctx, t.stretch, method) else {
            continue;
        };
        filled += 1;
        s2 += t.weight * e * e;
        w += t.weight;
    }
    ((w > 0.0).then(|| (s2 / w).sqrt()), filled)
}

/// Partners whose speed stands for the motion around a gap.
const SPEED_PARTNERS: usize = 3;

/// Mean speed over `frames` of the first [`SPEED_PARTNERS`] markers of least distance σ
/// to `a` measured at every one of them, metres per second (`None` without any).
fn partner_speed(view: &View, stats: &LabelModel, a: usize, frames: Range<usize>) -> Option<f64> {
    if frames.len() < 2 {
        return None;
    }
    let (mut sum, mut n) = (0.0, 0usize);
    let mut partners = 0;
    for (j, _) in donors_by_std(stats, a) {
        if partners == SPEED_PARTNERS {
            break;
        }
        let Some(pts) = frames
            .clone()
            .map(|f| view.measured(j, f))
            .collect::<Option<Vec<DVec3>>>()
        else {
            continue;
        };
        partners += 1;
        for w in pts.windows(2) {
            sum += w[0].distance(w[1]);
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64 * view.rate_hz())
}

/// The held-back stretches of `len` frames for `gap` ([`trial_stretches`]), each weighted
/// by how like the gap's the motion of the marker's partners is over it: `exp(−d² / 2s²)`
/// with `d = ln(v_gap / v_stretch)` the log ratio of the partners' mean speeds and `s` =
/// `estimate_speed_width` (weight 1 where a speed is not known or is zero, or `s` is 0).
/// A fill's error grows with the motion it has to follow, so a stretch in motion like the
/// gap's says more about the gap than one in faster or slower motion.
fn weighted_trials(
    view: &View,
    stats: &LabelModel,
    gap: Gap,
    len: usize,
    config: &FillConfig,
) -> Vec<Trial> {
    let stretches = trial_stretches(view, gap, len, config);
    let s = config.estimate_speed_width;
    let at_gap = (s > 0.0 && !stretches.is_empty())
        .then(|| partner_speed(view, stats, gap.marker, gap.first..gap.first + gap.len))
        .flatten()
        .filter(|v| *v > 0.0);
    stretches
        .into_iter()
        .map(|t| {
            let weight = at_gap
                .zip(
                    partner_speed(view, stats, t.marker, t.first..t.first + t.len)
                        .filter(|v| *v > 0.0),
                )
                .map_or(1.0, |(g, v)| {
                    let d = (g / v).ln();
                    (-d * d / (2.0 * s * s)).exp()
                });
            Trial { stretch: t, weight }
        })
        .collect()
}

/// One held-back stretch of a gap's marker and a method's RMS error on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrialError {
    /// The stretch, as a gap bounded like the real one.
    pub stretch: Gap,
    /// Its weight in the estimate (see [`FillConfig::estimate_speed_width`]).
    pub weight: f64,
    /// The method's RMS error over the stretch, metres (`None` when it could not fill it).
    pub error_m: Option<f64>,
}

/// The held-back stretches of the gap's own length that estimate a method's error on
/// `gap` (up to `config.estimate_trials`, nearest first, see the module docs), each with
/// the method's RMS error on it. Empty when the marker has no room for a stretch of the
/// gap's length (the estimate is then extrapolated from shorter ones).
pub fn trial_errors(
    take: &MarkerTake,
    stats: &LabelModel,
    skeleton: Option<&SkeletonSolution>,
    gap: Gap,
    method: FillMethod,
    config: &FillConfig,
) -> Vec<TrialError> {
    let ctx = Ctx {
        view: View::of(take),
        stats,
        skeleton,
        config,
    };
    weighted_trials(&ctx.view, stats, gap, gap.len, config)
        .into_iter()
        .map(|t| TrialError {
            stretch: t.stretch,
            weight: t.weight,
            error_m: trial_error(&ctx, t.stretch, method),
        })
        .collect()
}

/// Markers other than `a` in order of increasing distance σ to `a`, with their σ.
fn donors_by_std(stats: &LabelModel, a: usize) -> Vec<(usize, f64)> {
    let mut v: Vec<(usize, f64)> = (0..stats.names.len())
        .filter(|&j| j != a)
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

/// The edge frames of a gap that a measured sample of its marker bounds: the frame before
/// and the frame after.
fn edges(view: &View, gap: Gap) -> (Option<usize>, Option<usize>) {
    let a = gap.marker;
    let end = gap.first + gap.len;
    let before = gap
        .first
        .checked_sub(1)
        .filter(|_| gap.bounded_before)
        .filter(|&f| view.measured(a, f).is_some());
    let after = Some(end)
        .filter(|_| gap.bounded_after && end < view.frames())
        .filter(|&f| view.measured(a, f).is_some());
    (before, after)
}

/// Up to `n` frames stepping away from the gap from edge frame `r` while `keep` holds.
fn side_frames(
    view: &View,
    gap: Gap,
    r: usize,
    n: usize,
    mut keep: impl FnMut(usize) -> bool,
) -> Vec<usize> {
    let mut out = Vec::new();
    for k in 0..n {
        let f = if r < gap.first {
            r.checked_sub(k)
        } else {
            Some(r + k).filter(|&f| f < view.frames())
        };
        match f {
            Some(f) if keep(f) => out.push(f),
            _ => break,
        }
    }
    out
}

/// `per_side` estimates blended linearly in time between the edge frames `r0 < r1` (one
/// side alone is taken as it is).
fn blend(
    gap: Gap,
    before: Option<(usize, Vec<DVec3>)>,
    after: Option<(usize, Vec<DVec3>)>,
) -> Option<Vec<DVec3>> {
    match (before, after) {
        (Some((r0, e0)), Some((r1, e1))) => Some(
            e0.iter()
                .zip(&e1)
                .enumerate()
                .map(|(k, (p0, p1))| {
                    let w = (gap.first + k - r0) as f64 / (r1 - r0) as f64;
                    p0.lerp(*p1, w)
                })
                .collect(),
        ),
        (Some((_, e)), None) | (None, Some((_, e))) => Some(e),
        (None, None) => None,
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::ik::IkConfig;
    use crate::skeleton::Skeleton;
    use crate::track::take::Provenance;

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
        assert_eq!(
            r.gaps_filled[method_slot(FillMethod::RigidBody)],
            1,
            "{r:?}"
        );
        for f in 50..100 {
            assert_eq!(
                t.provenance(3, f),
                Provenance::Filled(FillMethod::RigidBody)
            );
            let e = t.position(3, f).expect("filled").distance(truth[f * 4 + 3]);
            assert!(e < 1e-9, "frame {f}: {e}");
            // The estimate travels with every sample it made.
            assert!(t.fill_error_m(3, f).is_some_and(|e| e < 1e-6));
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
        // Long enough for held-back stretches of the gap's length after it.
        let (mut t, skeleton) = walk(3.0);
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
            max_gap_secs: 70.0 / 60.0,
            ..config
        };
        let r = fill_gaps_with(&mut t, &longer, Some(&sk)).expect("fills");
        assert_eq!(r.samples_filled[method_slot(FillMethod::Skeleton)], 70);
    }

    /// Markers `B`, `C`, `D`, `E` on two bodies moving independently, and `A` halfway
    /// between `B` and `D`: no rigid body carries `A`, a linear model of the set does.
    fn two_bodies(frames: usize) -> (MarkerTake, Vec<DVec3>) {
        let names = ["A", "B", "C", "D", "E", "F"].map(String::from).to_vec();
        let mut t = MarkerTake::new(names, frames, 100.0);
        let mut truth = Vec::new();
        for f in 0..frames {
            let s = f as f64 / 100.0;
            let q1 =
                DQuat::from_rotation_z(0.4 * s) * DQuat::from_rotation_x(0.2 * (3.0 * s).sin());
            let q2 = q1 * DQuat::from_rotation_y(0.8 * (1.3 * s).sin());
            let o = DVec3::new(0.5 * s, 0.1 * s.cos(), 1.0);
            let b = o + q1 * DVec3::new(0.1, 0.0, 0.0);
            let c = o + q1 * DVec3::new(0.0, 0.1, 0.02);
            let e = o + q1 * DVec3::new(-0.05, -0.04, 0.1);
            let d = o + q2 * DVec3::new(0.3, 0.05, -0.1);
            let g = o + q2 * DVec3::new(0.35, -0.06, -0.2);
            let a = (b + d) / 2.0;
            for (m, p) in [a, b, c, d, e, g].into_iter().enumerate() {
                truth.push(p);
                t.set(m, f, p, Provenance::MEASURED_UNKNOWN);
            }
        }
        (t, truth)
    }

    #[test]
    fn pca_fill_follows_a_marker_the_set_determines_linearly() {
        let (mut t, truth) = two_bodies(400);
        for f in 150..230 {
            t.clear(0, f);
        }
        let only_pca = FillConfig {
            methods: vec![FillMethod::Pca],
            ..FillConfig::default()
        };
        let r = fill_gaps(&mut t, &only_pca).expect("fills");
        assert_eq!(r.gaps_filled[method_slot(FillMethod::Pca)], 1, "{r:?}");
        let mut worst: f64 = 0.0;
        for f in 150..230 {
            assert_eq!(t.provenance(0, f), Provenance::Filled(FillMethod::Pca));
            worst = worst.max(t.position(0, f).expect("filled").distance(truth[f * 6]));
        }
        // Rotations are not linear in the coordinates: close, not exact.
        assert!(worst < 0.003, "worst {worst}");
    }

    #[test]
    fn rigid_fill_changes_donors_when_one_is_lost_in_the_gap() {
        // Five markers on one body: A's gap overlaps gaps of two others in turn.
        let (four, truth4) = moving_body(300);
        let mut t = four.clone();
        let e = t.push_marker("E".into());
        let shape_e = DVec3::new(-0.06, 0.09, -0.07);
        for f in 0..t.frames {
            // E rides with the body: place it by the body's motion from frame 0.
            let d0: Vec<DVec3> = (0..4).map(|m| truth4[m]).collect();
            let df: Vec<DVec3> = (0..4).map(|m| truth4[f * 4 + m]).collect();
            let (rot, tr) = kabsch(&d0, &df);
            t.set(
                e,
                f,
                rot * (d0[0] + shape_e) + tr,
                Provenance::MEASURED_UNKNOWN,
            );
        }
        for f in 100..160 {
            t.clear(3, f);
        }
        for f in 110..125 {
            t.clear(1, f);
        }
        for f in 135..150 {
            t.clear(2, f);
        }
        let stats = LabelModel::train(&[&t]).expect("trains");
        let gap = t.gaps(3)[0];
        let p = fill_gap(
            &t,
            &stats,
            gap,
            FillMethod::RigidBody,
            &FillConfig::default(),
        )
        .expect("three donors at every frame");
        for (k, x) in p.iter().enumerate() {
            let f = gap.first + k;
            assert!(x.distance(truth4[f * 4 + 3]) < 1e-9, "frame {f}");
        }
    }

    #[test]
    fn held_back_stretches_weigh_by_how_like_the_gaps_their_partners_motion_is() {
        // Four markers translating together at 1 m/s until frame 70, at 2 m/s after.
        let names = ["A", "B", "C", "D"].map(String::from).to_vec();
        let mut t = MarkerTake::new(names, 200, 100.0);
        let shape = [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.1, 0.0, 0.0),
            DVec3::new(0.0, 0.1, 0.0),
            DVec3::new(0.0, 0.0, 0.1),
        ];
        for f in 0..t.frames {
            let x = if f < 70 {
                f as f64 * 0.01
            } else {
                0.7 + (f - 70) as f64 * 0.02
            };
            for (m, p) in shape.iter().enumerate() {
                let q = *p + DVec3::new(x, 0.0, 1.0);
                t.set(m, f, q, Provenance::MEASURED_UNKNOWN);
            }
        }
        for f in 50..60 {
            t.clear(0, f);
        }
        let stats = LabelModel::train(&[&t]).expect("trains");
        let gap = t.gaps(0)[0];
        let config = FillConfig {
            estimate_trials: 8,
            ..FillConfig::default()
        };
        let trials = trial_errors(&t, &stats, None, gap, FillMethod::RigidBody, &config);
        let s = config.estimate_speed_width;
        let twice = (-(2f64.ln().powi(2)) / (2.0 * s * s)).exp();
        let mut seen = (0, 0);
        for tr in &trials {
            let (a, b) = (tr.stretch.first, tr.stretch.first + tr.stretch.len);
            if b <= 71 {
                assert!((tr.weight - 1.0).abs() < 1e-9, "{tr:?}");
                seen.0 += 1;
            } else if a >= 70 {
                assert!((tr.weight - twice).abs() < 1e-9, "{tr:?}");
                seen.1 += 1;
            }
            // A rigid body is exact wherever it is held back.
            assert!(tr.error_m.is_some_and(|e| e < 1e-9), "{tr:?}");
        }
        assert!(seen.0 >= 2 && seen.1 >= 2, "{trials:?}");
        let unweighted = FillConfig {
            estimate_speed_width: 0.0,
            ..config
        };
        let flat = trial_errors(&t, &stats, None, gap, FillMethod::RigidBody, &unweighted);
        assert!(flat.iter().all(|tr| tr.weight == 1.0), "{flat:?}");
    }

    #[test]
    fn a_gap_whose_estimate_is_too_high_stays_missing_and_says_why() {
        let (mut t, _) = two_bodies(400);
        for f in 150..230 {
            t.clear(0, f);
        }
        let strict = FillConfig {
            max_error_m: 1e-9,
            ..FillConfig::default()
        };
        let r = fill_gaps(&mut t, &strict).expect("fills");
        assert_eq!(r.gaps_unfilled, 1);
        assert_eq!(r.left_open(LeftOpen::EstimateTooHigh), 1);
        assert!(!r.outcomes[0].estimates.is_empty());
        assert!((150..230).all(|f| t.position(0, f).is_none()));
    }
}
