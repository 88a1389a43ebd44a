//! Labelling trajectories from a marker set's distance statistics.
//!
//! # The model
//! [`LabelModel::train`] learns, for every pair of markers, the mean and standard deviation
//! of their distance over the frames of labelled takes where both are present (a
//! range-of-motion trial, or the labelled start of a take). Markers on one rigid segment
//! keep their distance (small σ); [`LabelModel::partners`] are, per marker, the markers of
//! smallest σ — its rigid cluster and the nearest joints' markers.
//!
//! # Labelling
//! [`label`] names whole trajectories (see [`super::link`]):
//! 1. a trajectory holding seed labels (points that arrived labelled, e.g. the first frame
//!    or the labelled first second) takes the majority seed label;
//! 2. every other trajectory `T` is scored against each label `l` free over all of `T`'s
//!    frames (no other trajectory holds `l` there): over up to `frames_sampled` frames `f`
//!    of `T` and every partner `q` of `l` labelled at `f`,
//!    ```text
//!      z = (|x_T(f) − x_q(f)| − μ_lq) / sqrt(σ_lq² + σ_floor²),   score = sqrt(mean z²)
//!    ```
//!    and takes the label of least score if that score is at most `accept_rms_z`, no
//!    residual exceeds `max_abs_z` and there are at least `min_residuals` residuals. Passes
//!    repeat until no trajectory changes, since a label given in one pass is evidence for
//!    the next (markers that reappear together after an occlusion);
//! 3. swap check: every labelled trajectory is checked frame by frame against its partners;
//!    (with the given model's partners, never the adapted ones, so a swapped stretch that
//!    was labelled cannot teach the check to accept it) at the first frame where the RMS
//!    residual exceeds `max_abs_z` while the frame before
//!    was within `accept_rms_z` (a swap is sudden; a model drifting from the motion is
//!    gradual), the rest of the trajectory is cut off and labelled afresh (step 2), so a
//!    trajectory that switched markers does not carry the wrong name on.
//!
//! With `adapt`, each pass first pools the model with the distance statistics of all that
//! is labelled so far, so motion the training take did not show (a take whose first second
//! is a standing pose) widens the statistics before new trajectories are judged.
//!
//! A trajectory that fits no free label stays unlabelled: ghosts are not forced onto a
//! marker. Several subjects in one take are several marker sets with distinct names in one
//! model; their cross-subject pairs have a large σ and never become partners.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::cloud::PointCloudTake;
use super::link::{Trajectories, Trajectory};
use super::take::MarkerTake;
use super::{positive, TrackError, TwoLeast};
use crate::progress::{NoProgress, Progress};

/// The schema tag of a saved model.
pub const MODEL_SCHEMA: &str = "capture-solver/label-model/v1";

/// Distance statistics of one marker pair.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairStat {
    /// Frames where both were present.
    pub count: u32,
    /// Mean distance, metres.
    pub mean_m: f64,
    /// Standard deviation of the distance, metres.
    pub std_m: f64,
}

/// A labelling model: the marker names and their pairwise distance statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelModel {
    /// Always [`MODEL_SCHEMA`].
    pub schema: String,
    /// Marker names; labels are indices into it.
    pub names: Vec<String>,
    /// Pair `(i, j)`, `i < j`, at index `j * (j − 1) / 2 + i`.
    pub pairs: Vec<PairStat>,
    /// Handedness checks: quadruples of markers whose signed volume kept its sign in
    /// training. Distances alone do not tell a marker set from its mirror image; these do
    /// (used by [`super::autolabel`]). Absent from models saved before they existed.
    #[serde(default)]
    pub chirality: Vec<Chirality>,
}

/// A quadruple of markers `(a, b, c, d)` whose signed volume
/// `det[b − a, c − a, d − a]` kept one sign over the training frames where all four were
/// present.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Chirality {
    /// The markers.
    pub markers: [u32; 4],
    /// The sign kept: +1 or −1.
    pub sign: i8,
    /// Training frames behind it.
    pub frames: u32,
}

impl Chirality {
    /// Whether four positions (in `markers` order) agree with the sign; `None` when the
    /// volume is too small to say (below `(min_edge_m)³`).
    pub fn agrees(&self, x: [DVec3; 4], min_edge_m: f64) -> Option<bool> {
        let v = signed_volume(x);
        (v.abs() >= min_edge_m.powi(3)).then_some(v.signum() as i8 == self.sign)
    }
}

/// `det[b − a, c − a, d − a]` of `[a, b, c, d]`, m³.
pub fn signed_volume([a, b, c, d]: [DVec3; 4]) -> f64 {
    (b - a).cross(c - a).dot(d - a)
}

/// Smallest volume a handedness check is judged on, as an edge length, metres.
pub const CHIRALITY_MIN_EDGE_M: f64 = 0.02;

/// Handedness checks from training takes: for each marker, the quadruple with its three
/// most rigid partners, kept when the signed volume had one sign in at least 99 % of at
/// least 10 frames where it exceeded `(CHIRALITY_MIN_EDGE_M)³`.
fn chirality_checks(model: &LabelModel, takes: &[&MarkerTake]) -> Vec<Chirality> {
    let mut quads: Vec<[usize; 4]> = Vec::new();
    for (a, v) in model.partners(3, 0.02, 10, 0.0).iter().enumerate() {
        let [(b, ..), (c, ..), (d, ..)] = v[..] else {
            continue;
        };
        let q = [a, b, c, d];
        let mut key = q;
        key.sort_unstable();
        if !quads.iter().any(|k| {
            let mut s = *k;
            s.sort_unstable();
            s == key
        }) {
            quads.push(q);
        }
    }
    let min_v = CHIRALITY_MIN_EDGE_M.powi(3);
    quads
        .into_iter()
        .filter_map(|q| {
            let (mut pos, mut neg) = (0_u32, 0_u32);
            for t in takes {
                for f in 0..t.frames {
                    let [Some(a), Some(b), Some(c), Some(d)] = q.map(|m| t.position(m, f)) else {
                        continue;
                    };
                    let v = signed_volume([a, b, c, d]);
                    if v >= min_v {
                        pos += 1;
                    } else if v <= -min_v {
                        neg += 1;
                    }
                }
            }
            let frames = pos + neg;
            let (sign, kept) = if pos >= neg { (1, pos) } else { (-1, neg) };
            (frames >= 10 && f64::from(kept) >= 0.99 * f64::from(frames)).then_some(Chirality {
                markers: q.map(|m| m as u32),
                sign,
                frames,
            })
        })
        .collect()
}

fn pair_index(i: usize, j: usize) -> usize {
    let (a, b) = if i < j { (i, j) } else { (j, i) };
    b * (b - 1) / 2 + a
}

impl LabelModel {
    /// Learns the model from labelled takes with the same marker names (in the same order).
    pub fn train(takes: &[&MarkerTake]) -> Result<Self, TrackError> {
        Self::train_ticking(takes, |_| {})
    }

    /// [`Self::train`], calling `tick(f)` after the pair statistics of frame `f` of a take.
    fn train_ticking(
        takes: &[&MarkerTake],
        mut tick: impl FnMut(usize),
    ) -> Result<Self, TrackError> {
        let Some(first) = takes.first() else {
            return Err(TrackError::Mismatch {
                what: "no take to train the labelling model on".into(),
            });
        };
        let names = first.names.clone();
        let n = names.len();
        // Welford accumulators per pair: count, mean, M2.
        let mut acc = vec![(0_u32, 0.0_f64, 0.0_f64); n * n.saturating_sub(1) / 2];
        for t in takes {
            if t.names != names {
                return Err(TrackError::Mismatch {
                    what: "takes used to train a labelling model must name the same markers".into(),
                });
            }
            let mut present: Vec<(usize, DVec3)> = Vec::with_capacity(n);
            for f in 0..t.frames {
                present.clear();
                present.extend((0..n).filter_map(|m| t.position(m, f).map(|p| (m, p))));
                for (k, &(j, pj)) in present.iter().enumerate() {
                    for &(i, pi) in &present[..k] {
                        let d = pi.distance(pj);
                        let a = &mut acc[pair_index(i, j)];
                        a.0 += 1;
                        let delta = d - a.1;
                        a.1 += delta / f64::from(a.0);
                        a.2 += delta * (d - a.1);
                    }
                }
                tick(f);
            }
        }
        let pairs = acc
            .into_iter()
            .map(|(count, mean_m, m2)| PairStat {
                count,
                mean_m,
                std_m: if count > 1 {
                    (m2 / f64::from(count - 1)).max(0.0).sqrt()
                } else {
                    0.0
                },
            })
            .collect();
        let mut model = Self {
            schema: MODEL_SCHEMA.to_owned(),
            names,
            pairs,
            chirality: Vec::new(),
        };
        model.chirality = chirality_checks(&model, takes);
        Ok(model)
    }

    /// The statistics of both models' samples pooled (same names required; `self`'s names
    /// are kept when they differ and `other` is ignored). The handedness checks are
    /// `self`'s.
    pub fn merge(&self, other: &Self) -> Self {
        if self.names != other.names || self.pairs.len() != other.pairs.len() {
            return self.clone();
        }
        let pairs = self
            .pairs
            .iter()
            .zip(&other.pairs)
            .map(|(a, b)| {
                let n = a.count + b.count;
                if n == 0 {
                    return PairStat::default();
                }
                let (na, nb) = (f64::from(a.count), f64::from(b.count));
                let mean = (na * a.mean_m + nb * b.mean_m) / f64::from(n);
                let m2 = a.std_m.powi(2) * (na - 1.0).max(0.0)
                    + b.std_m.powi(2) * (nb - 1.0).max(0.0)
                    + (a.mean_m - b.mean_m).powi(2) * na * nb / f64::from(n);
                PairStat {
                    count: n,
                    mean_m: mean,
                    std_m: if n > 1 {
                        (m2 / f64::from(n - 1)).max(0.0).sqrt()
                    } else {
                        0.0
                    },
                }
            })
            .collect();
        Self {
            schema: self.schema.clone(),
            names: self.names.clone(),
            pairs,
            chirality: self.chirality.clone(),
        }
    }

    /// Statistics of a pair (`None` for `i == j` or out of range).
    pub fn pair(&self, i: usize, j: usize) -> Option<PairStat> {
        if i == j || i >= self.names.len() || j >= self.names.len() {
            return None;
        }
        self.pairs.get(pair_index(i, j)).copied()
    }

    /// Each marker's partners `(marker, mean_m, sigma_m)` with `sigma_m` the pair's σ and
    /// the floor added in quadrature: up to `max` markers of least σ, seen together in at
    /// least `min_count` frames, with σ at most `max_std_m`, least σ first.
    pub fn partners(
        &self,
        max: usize,
        max_std_m: f64,
        min_count: u32,
        sigma_floor_m: f64,
    ) -> Vec<Vec<(usize, f64, f64)>> {
        let n = self.names.len();
        (0..n)
            .map(|i| {
                let mut v: Vec<(usize, PairStat)> = (0..n)
                    .filter_map(|j| self.pair(i, j).map(|s| (j, s)))
                    .filter(|(_, s)| s.count >= min_count && s.std_m <= max_std_m)
                    .collect();
                v.sort_by(|a, b| a.1.std_m.total_cmp(&b.1.std_m).then(a.0.cmp(&b.0)));
                v.truncate(max);
                v.into_iter()
                    .map(|(j, s)| (j, s.mean_m, s.std_m.hypot(sigma_floor_m)))
                    .collect()
            })
            .collect()
    }

    /// JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// Parses JSON text, checking the schema and the pair count.
    pub fn from_json(text: &str) -> Result<Self, TrackError> {
        let m: Self = serde_json::from_str(text).map_err(|e| TrackError::Mismatch {
            what: format!("not a labelling model: {e}"),
        })?;
        if m.schema != MODEL_SCHEMA {
            return Err(TrackError::Mismatch {
                what: format!(
                    "labelling model schema {:?}, expected {MODEL_SCHEMA:?}",
                    m.schema
                ),
            });
        }
        let n = m.names.len();
        if m.pairs.len() != n * n.saturating_sub(1) / 2 {
            return Err(TrackError::Mismatch {
                what: format!(
                    "labelling model has {} pairs for {n} markers, expected {}",
                    m.pairs.len(),
                    n * n.saturating_sub(1) / 2
                ),
            });
        }
        if let Some(c) = m
            .chirality
            .iter()
            .find(|c| c.markers.iter().any(|&k| k as usize >= n) || c.sign.abs() != 1)
        {
            return Err(TrackError::Mismatch {
                what: format!(
                    "labelling model handedness check {:?} (sign {}) names a marker beyond its {n} or has a sign other than ±1",
                    c.markers, c.sign
                ),
            });
        }
        Ok(m)
    }
}

/// Options of labelling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LabelConfig {
    /// Partners per marker.
    pub max_partners: usize,
    /// Largest σ of a partner pair, metres.
    pub max_partner_std_m: f64,
    /// Fewest frames a partner pair was seen together in training.
    pub min_pair_count: u32,
    /// Added in quadrature to each pair's σ (noise and skin motion not in training), metres.
    pub sigma_floor_m: f64,
    /// Largest RMS normalised residual of an accepted label.
    pub accept_rms_z: f64,
    /// Largest single normalised residual of an accepted label; also the swap threshold.
    pub max_abs_z: f64,
    /// Fewest residuals behind an accepted label.
    pub min_residuals: usize,
    /// Frames of a trajectory scored.
    pub frames_sampled: usize,
    /// Most labelling passes.
    pub max_passes: usize,
    /// Check labelled trajectories for swaps and relabel what follows one.
    pub fix_swaps: bool,
    /// Before each pass, pool the model with the statistics of what is labelled so far
    /// (the take teaches the model the motion its training did not show).
    pub adapt: bool,
    /// Longest occlusion bridged by continuity: a trajectory that starts within this span
    /// after a label's last sample, where that label's motion predicts it, takes the
    /// label (when no other label predicts it nearly as well and the model does not
    /// contradict it), seconds; 0 turns bridging off.
    pub bridge_secs: f64,
    /// Gate of a bridge at no elapsed time, metres; it grows with the gap as an
    /// acceleration of `bridge_accel_m_s2` would.
    pub bridge_gate_m: f64,
    /// Acceleration a bridged prediction may miss, m/s².
    pub bridge_accel_m_s2: f64,
    /// When not 0, a label whose residuals beyond `max_abs_z` all come from one partner is
    /// scored without that partner, provided at least this many other partners were
    /// measured without such a residual; 0 (the default) lets any residual beyond
    /// `max_abs_z` refuse the label.
    pub one_partner_off_min_clean: usize,
}

impl Default for LabelConfig {
    fn default() -> Self {
        Self {
            max_partners: 8,
            max_partner_std_m: 0.02,
            min_pair_count: 10,
            sigma_floor_m: 0.002,
            accept_rms_z: 3.0,
            max_abs_z: 6.0,
            min_residuals: 3,
            frames_sampled: 12,
            max_passes: 4,
            fix_swaps: true,
            adapt: true,
            bridge_secs: 0.1,
            bridge_gate_m: 0.005,
            bridge_accel_m_s2: 100.0,
            one_partner_off_min_clean: 0,
        }
    }
}

impl LabelConfig {
    /// The gate of a bridge over `dt_secs`: `bridge_gate_m` plus what an acceleration of
    /// `bridge_accel_m_s2` moves a marker in that time, metres.
    pub fn bridge_gate(&self, dt_secs: f64) -> f64 {
        self.bridge_gate_m + 0.5 * self.bridge_accel_m_s2 * dt_secs * dt_secs
    }

    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), TrackError> {
        positive("max_partner_std_m", self.max_partner_std_m)?;
        positive("sigma_floor_m", self.sigma_floor_m)?;
        positive("accept_rms_z", self.accept_rms_z)?;
        positive("max_abs_z", self.max_abs_z)?;
        positive("bridge_gate_m", self.bridge_gate_m)?;
        positive("bridge_accel_m_s2", self.bridge_accel_m_s2)?;
        if !(self.bridge_secs.is_finite() && self.bridge_secs >= 0.0) {
            return Err(TrackError::Config {
                field: "bridge_secs",
                what: format!("must be ≥ 0, got {}", self.bridge_secs),
            });
        }
        for (field, v) in [
            ("max_partners", self.max_partners),
            ("min_residuals", self.min_residuals),
            ("frames_sampled", self.frames_sampled),
            ("max_passes", self.max_passes),
        ] {
            if v == 0 {
                return Err(TrackError::Config {
                    field,
                    what: "must be at least 1".into(),
                });
            }
        }
        Ok(())
    }
}

/// Counts of a labelling run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LabelReport {
    /// Trajectories labelled from seeds.
    pub seeded: usize,
    /// Trajectories labelled by the model.
    pub by_model: usize,
    /// Trajectories labelled by continuity across an occlusion (`bridge_secs`).
    pub bridged: usize,
    /// Trajectories left unlabelled (ghosts, or too little evidence).
    pub unlabelled: usize,
    /// Trajectories cut by the swap check.
    pub swaps_fixed: usize,
    /// Trajectories named by the model or by continuity that no partner of the given model
    /// could check in any frame, left unlabelled (counted in `unlabelled` too).
    pub unchecked: usize,
    /// Passes run.
    pub passes: usize,
}

/// A swap the labeller repaired: `marker`'s trajectory was cut at `frame` (the first frame
/// inconsistent with the model) and what follows was labelled afresh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct SwapFix {
    /// Label (model marker index) of the trajectory that was cut.
    pub marker: u32,
    /// Cloud frame index of the cut.
    pub frame: usize,
}

/// How well one labelled trajectory fits the model it was named from: its distances to the
/// model's partners (the given model, not the one adapted to the take) over up to
/// [`FIT_FRAMES`] evenly spaced frames where at least two partners are labelled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrajectoryFit {
    /// Label (model marker index).
    pub label: u32,
    /// Cloud frame index of the first sample.
    pub first_frame: usize,
    /// Samples.
    pub frames: usize,
    /// Frames checked (those with at least two partners labelled).
    pub checked: usize,
    /// Median over the checked frames of the RMS normalised residual against the
    /// partners; `None` when no frame could be checked.
    pub median_z: Option<f64>,
    /// Fraction of the checked frames whose RMS normalised residual is within
    /// `accept_rms_z` (1 when none could be checked: nothing contradicts the label).
    pub confidence: f64,
}

/// Most frames of a trajectory checked for [`TrajectoryFit`].
pub const FIT_FRAMES: usize = 32;

/// The fit of a whole labelling: the median over named samples of their trajectory's
/// [`TrajectoryFit::median_z`] (each trajectory weighted by its samples), and how many
/// named samples lie in trajectories of confidence below one half. `None` for the median
/// when no trajectory could be checked.
pub fn fit_summary(fits: &[TrajectoryFit]) -> (Option<f64>, usize, usize) {
    summarise_fits(fits.iter().map(|f| (f.median_z, f.frames, f.confidence)))
}

/// [`fit_summary`] of `(median_z, frames, confidence)` per trajectory.
pub fn summarise_fits(
    fits: impl Iterator<Item = (Option<f64>, usize, f64)> + Clone,
) -> (Option<f64>, usize, usize) {
    let mut z: Vec<(f64, usize)> = fits
        .clone()
        .filter_map(|(z, n, _)| z.map(|z| (z, n)))
        .collect();
    z.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: usize = z.iter().map(|&(_, n)| n).sum();
    let mut acc = 0;
    let median = z.iter().find_map(|&(v, n)| {
        acc += n;
        (2 * acc >= total).then_some(v)
    });
    let named = fits.clone().map(|(_, n, _)| n).sum();
    let low = fits.filter(|&(_, _, c)| c < 0.5).map(|(_, n, _)| n).sum();
    (median, named, low)
}

/// The result of labelling.
#[derive(Debug, Clone)]
pub struct Labelling {
    /// The fit of every labelled trajectory to the model, in the order of the cloud's
    /// trajectories (pieces cut by the swap check after them); empty for labellers that
    /// do not measure it.
    pub fits: Vec<TrajectoryFit>,
    /// Swaps repaired, in the order they were found (empty for a labeller without a swap
    /// check).
    pub swaps_fixed: Vec<SwapFix>,
    /// Label of each point of the cloud (`None`: unlabelled).
    pub point_labels: Vec<Option<u32>>,
    /// The labelled take (every labelled point as a measured sample).
    pub take: MarkerTake,
    /// Counts.
    pub report: LabelReport,
}

struct State<'a> {
    cloud: &'a PointCloudTake,
    /// Partners used to score labels (adapted to the take when `adapt`).
    partners: Vec<Vec<(usize, f64, f64)>>,
    /// Partners of the given model, for the swap check (never adapted, so a swapped
    /// stretch that was labelled cannot teach the check to accept it).
    prior: Vec<Vec<(usize, f64, f64)>>,
    /// Per label, the frame intervals `[first, end)` held, unsorted.
    held: Vec<Vec<(usize, usize)>>,
    /// Position of each label per frame, marker-major.
    at: Vec<Option<DVec3>>,
    /// Running sums of the distances between labelled positions, per model pair, shifted
    /// by the model's mean (kept only when `adapt`).
    seen: Vec<PairSums>,
    frames: usize,
    config: LabelConfig,
}

/// Count and shifted first and second moments of one pair's distances, with samples
/// added and removed as labels come and go.
#[derive(Debug, Clone, Copy, Default)]
struct PairSums {
    count: f64,
    s1: f64,
    s2: f64,
}

impl PairSums {
    fn add(&mut self, d: f64, sign: f64) {
        self.count += sign;
        self.s1 += sign * d;
        self.s2 += sign * d * d;
    }

    /// The statistics of the samples, `shift` added back to the mean.
    fn stat(&self, shift: f64) -> PairStat {
        let n = self.count.round().max(0.0);
        if n < 1.0 {
            return PairStat::default();
        }
        let mean = self.s1 / n;
        let var = if n > 1.0 {
            ((self.s2 - self.s1 * mean) / (n - 1.0)).max(0.0)
        } else {
            0.0
        };
        PairStat {
            count: n as u32,
            mean_m: mean + shift,
            std_m: var.sqrt(),
        }
    }
}

impl State<'_> {
    /// Re-derives the partners from `model` pooled with the labelled positions so far
    /// (the running pair sums kept by [`Self::assign`] and [`Self::unassign`]).
    fn adapt(&mut self, model: &LabelModel) {
        let pairs = self
            .seen
            .iter()
            .zip(&model.pairs)
            .map(|(a, m)| a.stat(m.mean_m))
            .collect();
        let seen = LabelModel {
            schema: MODEL_SCHEMA.to_owned(),
            names: model.names.clone(),
            pairs,
            chirality: Vec::new(),
        };
        let c = &self.config;
        self.partners = model.merge(&seen).partners(
            c.max_partners,
            c.max_partner_std_m,
            c.min_pair_count,
            c.sigma_floor_m,
        );
    }

    /// Adds (`sign` +1) or removes (−1) the distances of label `l` at `x` in frame `f` to
    /// every other label present there from the running pair sums.
    fn tally(&mut self, model: &LabelModel, l: usize, f: usize, x: DVec3, sign: f64) {
        let n = self.held.len();
        for q in (0..n).filter(|&q| q != l) {
            let Some(y) = self.pos(q, f) else {
                continue;
            };
            let k = pair_index(l, q);
            let shift = model.pairs.get(k).map_or(0.0, |m| m.mean_m);
            if let Some(a) = self.seen.get_mut(k) {
                a.add(x.distance(y) - shift, sign);
            }
        }
    }

    fn free(&self, l: usize, first: usize, end: usize) -> bool {
        self.held
            .get(l)
            .is_some_and(|h| h.iter().all(|&(a, b)| b <= first || a >= end))
    }

    fn pos(&self, l: usize, f: usize) -> Option<DVec3> {
        self.at.get(l * self.frames + f).copied().flatten()
    }

    fn assign(&mut self, model: &LabelModel, l: usize, t: &Trajectory) {
        if let Some(h) = self.held.get_mut(l) {
            h.push((t.first_frame, t.end_frame()));
        }
        for (k, &p) in t.points.iter().enumerate() {
            let f = t.first_frame + k;
            let x = self.cloud.positions_m.get(p as usize).copied();
            if let Some(x) = x {
                if self.config.adapt {
                    self.tally(model, l, f, x, 1.0);
                }
            }
            if let Some(slot) = self.at.get_mut(l * self.frames + f) {
                *slot = x;
            }
        }
    }

    fn unassign(&mut self, model: &LabelModel, l: usize, t: &Trajectory) {
        if let Some(h) = self.held.get_mut(l) {
            h.retain(|&iv| iv != (t.first_frame, t.end_frame()));
        }
        for k in 0..t.len() {
            let f = t.first_frame + k;
            let slot = l * self.frames + f;
            if let Some(x) = self.at.get_mut(slot).and_then(Option::take) {
                if self.config.adapt {
                    self.tally(model, l, f, x, -1.0);
                }
            }
        }
    }

    /// The normalised residuals `(partner, z)` of trajectory `t` against label `l`'s
    /// partners (`partner` indexes them), over up to `frames_sampled` evenly spaced frames
    /// of `t` (first and last included) and the partners labelled there.
    fn sampled_z<'s>(
        &'s self,
        l: usize,
        t: &'s Trajectory,
    ) -> impl Iterator<Item = (usize, f64)> + 's {
        let partners = self.partners.get(l).map_or(&[][..], Vec::as_slice);
        let n = t.len();
        let k = self.config.frames_sampled.min(n).max(1);
        (0..k).flat_map(move |s| {
            let i = if k == 1 { 0 } else { s * (n - 1) / (k - 1) };
            let f = t.first_frame + i;
            let x = t
                .points
                .get(i)
                .and_then(|&p| self.cloud.positions_m.get(p as usize))
                .copied();
            partners
                .iter()
                .enumerate()
                .filter_map(move |(j, &(q, mean, sigma))| {
                    let y = self.pos(q, f)?;
                    Some((j, (x?.distance(y) - mean) / sigma))
                })
        })
    }

    /// Score of label `l` for trajectory `t`: (RMS z, residual count), `None` when the
    /// model contradicts the label. A residual beyond `max_abs_z` contradicts it, unless
    /// `one_partner_off_min_clean` is set, every such residual comes from one partner and at
    /// least that many others were measured without one (a partner whose distance moves
    /// otherwise than in training, not a wrong point); that partner's residuals are then
    /// left out.
    fn score(&self, l: usize, t: &Trajectory) -> Option<(f64, usize)> {
        let max = self.config.max_abs_z;
        let mut per: [(f64, usize, bool); 16] = [(0.0, 0, false); 16];
        for (j, z) in self.sampled_z(l, t) {
            if let Some(e) = per.get_mut(j) {
                e.0 += z * z;
                e.1 += 1;
                e.2 |= z.abs() > max;
            } else if z.abs() > max {
                return None;
            }
        }
        let bad: Vec<usize> = (0..per.len()).filter(|&j| per[j].2).collect();
        let clean = per.iter().filter(|e| e.1 > 0 && !e.2).count();
        let tolerated = self.config.one_partner_off_min_clean;
        if bad.len() > 1 || (bad.len() == 1 && (tolerated == 0 || clean < tolerated)) {
            return None;
        }
        let (sum, count) = per
            .iter()
            .filter(|e| !e.2)
            .fold((0.0, 0usize), |(s, c), e| (s + e.0, c + e.1));
        let rms = (sum / count.max(1) as f64).sqrt();
        (count > 0).then_some((rms, count))
    }

    /// Whether some sampled residual of `t` against label `l`'s partners exceeds
    /// `max_abs_z` (the model contradicts the label); a label without partners is
    /// contradicted.
    fn contradicts(&self, l: usize, t: &Trajectory) -> bool {
        self.partners.get(l).is_none()
            || self
                .sampled_z(l, t)
                .any(|(_, z)| z.abs() > self.config.max_abs_z)
    }

    /// Whether trajectory point `i` of `t` (labelled `l`) agrees with its partners: fewer
    /// than two residuals, or their RMS within `accept_rms_z`.
    fn consistent(&self, l: usize, t: &Trajectory, i: usize) -> bool {
        self.rms_z(l, t, i)
            .is_none_or(|z| z <= self.config.accept_rms_z)
    }

    /// The fit of trajectory `t` labelled `l` (see [`TrajectoryFit`]).
    fn fit(&self, l: usize, t: &Trajectory) -> TrajectoryFit {
        let n = t.len();
        let k = FIT_FRAMES.min(n).max(1);
        let mut z: Vec<f64> = (0..k)
            .map(|s| if k == 1 { 0 } else { s * (n - 1) / (k - 1) })
            .filter_map(|i| self.rms_z(l, t, i))
            .collect();
        z.sort_by(f64::total_cmp);
        let good = z.iter().filter(|&&v| v <= self.config.accept_rms_z).count();
        TrajectoryFit {
            label: l as u32,
            first_frame: t.first_frame,
            frames: n,
            checked: z.len(),
            median_z: z.get(z.len() / 2).copied(),
            confidence: if z.is_empty() {
                1.0
            } else {
                good as f64 / z.len() as f64
            },
        }
    }

    fn rms_z(&self, l: usize, t: &Trajectory, i: usize) -> Option<f64> {
        let partners = self.prior.get(l)?;
        let f = t.first_frame + i;
        let x = t
            .points
            .get(i)
            .and_then(|&p| self.cloud.positions_m.get(p as usize))?;
        let (mut sum, mut count) = (0.0, 0usize);
        for &(q, mean, sigma) in partners {
            if let Some(y) = self.pos(q, f) {
                count += 1;
                sum += ((x.distance(y) - mean) / sigma).powi(2);
            }
        }
        (count >= 2).then(|| (sum / count as f64).sqrt())
    }

    /// Whether trajectory point `i` of `t` (labelled `l`) disagrees with its partners: at
    /// least two residuals, and their RMS beyond `max_abs_z` (one wrong partner among
    /// several does not reach it; a wrong point does).
    fn inconsistent(&self, l: usize, t: &Trajectory, i: usize) -> bool {
        self.rms_z(l, t, i)
            .is_some_and(|z| z > self.config.max_abs_z)
    }
}

/// For each trajectory, the one it continues across a short occlusion, if any: the
/// trajectory `e` whose last sample lies within `bridge_frames` before `t`'s first and
/// whose constant-velocity motion predicts `t`'s first point within the gate
/// (`bridge_gate_m` plus what `bridge_accel_m_s2` covers over the gap), where the next
/// best trajectory's prediction is at least twice as far plus `bridge_gate_m`, and `t` is
/// likewise `e`'s clear best successor (a ratio test both ways).
fn continuations(
    cloud: &PointCloudTake,
    trajs: &[Trajectory],
    config: &LabelConfig,
) -> Vec<Option<usize>> {
    let bridge_frames = (config.bridge_secs * cloud.rate_hz).round() as usize;
    let mut out = vec![None; trajs.len()];
    if bridge_frames == 0 {
        return out;
    }
    let point = |i: u32| cloud.positions_m.get(i as usize).copied();
    // Trajectories by the frame of their last sample, and by their first.
    let frames = cloud.frames();
    let mut ending: Vec<Vec<usize>> = vec![Vec::new(); frames];
    let mut starting: Vec<Vec<usize>> = vec![Vec::new(); frames];
    for (k, t) in trajs.iter().enumerate() {
        if t.is_empty() {
            continue;
        }
        if let Some(v) = ending.get_mut(t.end_frame() - 1) {
            v.push(k);
        }
        if let Some(v) = starting.get_mut(t.first_frame) {
            v.push(k);
        }
    }
    // Where `e` is predicted at frame `f0`, and the gate there.
    let predict = |e: &Trajectory, f0: usize| -> Option<(DVec3, f64)> {
        let n = e.len();
        let last = point(*e.points.last()?)?;
        let v = if n >= 2 {
            last - point(e.points[n - 2])?
        } else {
            DVec3::ZERO
        };
        let gap = (f0 + 1 - e.end_frame()) as f64;
        Some((last + v * gap, config.bridge_gate(gap / cloud.rate_hz)))
    };
    let clear = |d: f64, second: f64| second >= 2.0 * d + config.bridge_gate_m;
    for (k, t) in trajs.iter().enumerate() {
        let Some(x0) = t.points.first().and_then(|&p| point(p)) else {
            continue;
        };
        let f0 = t.first_frame;
        let mut two = TwoLeast::new();
        for enders in &ending[f0.saturating_sub(bridge_frames)..f0] {
            for &e in enders {
                if let Some((pred, gate)) = predict(&trajs[e], f0) {
                    two.offer(pred.distance(x0), (gate, e));
                }
            }
        }
        let Some((d, (gate, e))) = two.best else {
            continue;
        };
        if d > gate || !clear(d, two.second) {
            continue;
        }
        // `t` must be `e`'s clear best successor too.
        let end = (trajs[e].end_frame() + bridge_frames).min(frames);
        let rival = (trajs[e].end_frame()..end)
            .flat_map(|f| starting[f].iter())
            .filter(|&&o| o != k)
            .filter_map(|&o| {
                let x = trajs[o].points.first().and_then(|&p| point(p))?;
                let (pred, _) = predict(&trajs[e], trajs[o].first_frame)?;
                Some(pred.distance(x))
            })
            .fold(f64::INFINITY, f64::min);
        if clear(d, rival) {
            out[k] = Some(e);
        }
    }
    out
}

/// Advances a stage's count up to a target (never back).
struct Reported<'p> {
    progress: &'p dyn Progress,
    at: u64,
}

impl Reported<'_> {
    fn to(&mut self, target: u64) {
        if target > self.at {
            self.progress.advance(target - self.at);
            self.at = target;
        }
    }
}

/// Labels the trajectories of `cloud` with `model` (see the module docs). Seed labels are
/// the cloud's point labels; they index `model.names`.
pub fn label(
    cloud: &PointCloudTake,
    tracks: &Trajectories,
    model: &LabelModel,
    config: &LabelConfig,
) -> Result<Labelling, TrackError> {
    label_with_progress(cloud, tracks, model, config, &NoProgress)
}

/// [`label`], reporting to `progress` one stage per pass, `"label pass {p}/{max_passes}"`,
/// in frames-equivalent: each pass counts the take's frames once over the swap check (in
/// proportion to the trajectories checked); the adaptation (kept up to date as labels are
/// assigned) and scoring complete the count. A take that converges early starts fewer
/// stages than `max_passes`.
pub fn label_with_progress(
    cloud: &PointCloudTake,
    tracks: &Trajectories,
    model: &LabelModel,
    config: &LabelConfig,
    progress: &dyn Progress,
) -> Result<Labelling, TrackError> {
    config.validate()?;
    let frames = cloud.frames();
    let n = model.names.len();
    let prior = model.partners(
        config.max_partners,
        config.max_partner_std_m,
        config.min_pair_count,
        config.sigma_floor_m,
    );
    let mut st = State {
        cloud,
        partners: prior.clone(),
        prior,
        held: vec![Vec::new(); n],
        at: vec![None; n * frames],
        seen: vec![PairSums::default(); model.pairs.len()],
        frames,
        config: *config,
    };
    let mut trajs: Vec<Trajectory> = tracks.trajectories.clone();
    // Pieces cut by the swap check are appended later and continue nothing.
    let continues = continuations(cloud, &trajs, config);
    let mut labels: Vec<Option<usize>> = vec![None; trajs.len()];
    // Whether each trajectory's label came from a seed (pieces cut later did not).
    let mut seeded = vec![false; trajs.len()];
    let mut report = LabelReport::default();
    let mut swaps_fixed: Vec<SwapFix> = Vec::new();
    // 1. Seeds.
    for (k, t) in trajs.iter().enumerate() {
        let mut seeds: Vec<u32> = t
            .points
            .iter()
            .filter_map(|&p| cloud.labels.get(p as usize).copied().flatten())
            .filter(|&l| (l as usize) < n)
            .collect();
        if seeds.is_empty() {
            continue;
        }
        seeds.sort_unstable();
        let best = seeds
            .chunk_by(|a, b| a == b)
            .max_by(|a, b| a.len().cmp(&b.len()).then(b[0].cmp(&a[0])))
            .map(|r| r[0] as usize);
        if let Some(l) = best {
            if st.free(l, t.first_frame, t.end_frame()) {
                st.assign(model, l, t);
                labels[k] = Some(l);
                seeded[k] = true;
                report.seeded += 1;
            }
        }
    }
    // 2 and 3: model passes, then the swap check, until nothing changes.
    // A trajectory that continues an unlabelled one waits for it (its label then comes by
    // continuity) until the passes run out or stop changing anything.
    let mut defer = true;
    // The pass after one that changed nothing sees the same state: its swap check and
    // adaptation would find and learn exactly what the last pass did, so it skips them.
    let mut unchanged = false;
    let mut pass = 0;
    while pass < config.max_passes {
        pass += 1;
        if pass == config.max_passes {
            defer = false;
        }
        report.passes += 1;
        let mut changed = false;
        let mut deferred = false;
        let stage = format!("label pass {}/{}", pass, config.max_passes);
        let total = frames as u64;
        progress.start(&stage, "frames", total);
        let mut reported = Reported { progress, at: 0 };
        let swap_share = if config.fix_swaps { total } else { 0 };
        let at_start = trajs.len().max(1) as u64;
        if config.fix_swaps && !unchanged {
            let mut k = 0;
            while k < trajs.len() {
                if let Some(l) = labels[k] {
                    let t = trajs[k].clone();
                    // A swap is sudden: consistent in one frame, not in the next (a
                    // model that drifts away from the motion is not a swap).
                    if let Some(i) = (1..t.len())
                        .find(|&i| st.inconsistent(l, &t, i) && st.consistent(l, &t, i - 1))
                    {
                        // Keep the consistent head; the rest is labelled afresh.
                        st.unassign(model, l, &t);
                        let head = Trajectory {
                            first_frame: t.first_frame,
                            points: t.points[..i].to_vec(),
                        };
                        let tail = Trajectory {
                            first_frame: t.first_frame + i,
                            points: t.points[i..].to_vec(),
                        };
                        st.assign(model, l, &head);
                        trajs[k] = head;
                        trajs.push(tail);
                        labels.push(None);
                        report.swaps_fixed += 1;
                        swaps_fixed.push(SwapFix {
                            marker: l as u32,
                            frame: t.first_frame + i,
                        });
                        changed = true;
                    }
                }
                k += 1;
                reported.to(swap_share * (k as u64).min(at_start) / at_start);
            }
        }
        if config.adapt && !unchanged {
            st.adapt(model);
        }
        // Continuity first: trajectories that pick up where a labelled one left off (in
        // order of their first frame, so a chain of pieces is followed in one pass).
        let mut order: Vec<usize> = (0..continues.len().min(trajs.len()))
            .filter(|&k| labels[k].is_none() && continues[k].is_some())
            .collect();
        order.sort_by_key(|&k| (trajs[k].first_frame, k));
        for k in order {
            let Some(l) = continues[k].and_then(|e| labels.get(e).copied().flatten()) else {
                continue;
            };
            let t = trajs[k].clone();
            if st.free(l, t.first_frame, t.end_frame()) && !st.contradicts(l, &t) {
                st.assign(model, l, &t);
                labels[k] = Some(l);
                report.bridged += 1;
                changed = true;
            }
        }
        for k in 0..trajs.len() {
            if labels[k].is_some() {
                continue;
            }
            if defer
                && continues
                    .get(k)
                    .copied()
                    .flatten()
                    .is_some_and(|e| labels.get(e).is_some_and(Option::is_none))
            {
                deferred = true;
                continue;
            }
            let t = &trajs[k];
            let mut best: Option<(f64, usize)> = None;
            for l in 0..n {
                if !st.free(l, t.first_frame, t.end_frame()) {
                    continue;
                }
                if let Some((s, c)) = st.score(l, t) {
                    if c >= config.min_residuals
                        && s <= config.accept_rms_z
                        && best.is_none_or(|(b, _)| s < b)
                    {
                        best = Some((s, l));
                    }
                }
            }
            if let Some((_, l)) = best {
                let t = trajs[k].clone();
                st.assign(model, l, &t);
                labels[k] = Some(l);
                report.by_model += 1;
                changed = true;
            }
        }
        reported.to(total);
        progress.finish();
        unchanged = false;
        if !changed {
            if deferred && defer {
                // One more pass in which nothing waits.
                defer = false;
                unchanged = true;
                continue;
            }
            break;
        }
    }
    let mut point_labels = vec![None; cloud.len()];
    let mut names = model.names.clone();
    names.truncate(n);
    let mut take = MarkerTake::new(names, frames, cloud.rate_hz);
    take.first_frame = cloud.first_frame;
    let mut fits = Vec::new();
    for (k, (t, l)) in trajs.iter().zip(&labels).enumerate() {
        let Some(l) = *l else {
            report.unlabelled += 1;
            continue;
        };
        let fit = st.fit(l, t);
        // A name the given model cannot check anywhere rests on the take's own statistics
        // alone: left unnamed rather than guessed.
        let seed = seeded.get(k).copied().unwrap_or(false);
        if fit.checked == 0 && !seed {
            report.unchecked += 1;
            report.unlabelled += 1;
            continue;
        }
        fits.push(fit);
        for (k, &p) in t.points.iter().enumerate() {
            let p = p as usize;
            if let (Some(slot), Some(x), Some(prov)) = (
                point_labels.get_mut(p),
                cloud.positions_m.get(p),
                cloud.provenance.get(p),
            ) {
                *slot = Some(l as u32);
                take.set(l, t.first_frame + k, *x, *prov);
            }
        }
    }
    Ok(Labelling {
        fits,
        swaps_fixed,
        point_labels,
        take,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::link::{link, LinkConfig};
    use crate::track::take::Provenance;

    /// A rigid triangle plus a fourth marker, translating; marker 3 hides in frames 20..30.
    fn take(frames: usize) -> MarkerTake {
        let names = ["A", "B", "C", "D"].map(String::from).to_vec();
        let mut t = MarkerTake::new(names, frames, 100.0);
        let shape = [
            DVec3::ZERO,
            DVec3::new(0.1, 0.0, 0.0),
            DVec3::new(0.0, 0.15, 0.0),
            DVec3::new(0.05, 0.05, 0.12),
        ];
        for f in 0..frames {
            let o = DVec3::new(0.005 * f as f64, 0.0, 1.0);
            for (m, s) in shape.iter().enumerate() {
                if !(m == 3 && (20..30).contains(&f)) {
                    t.set(m, f, o + *s, Provenance::MEASURED_UNKNOWN);
                }
            }
        }
        t
    }

    #[test]
    fn model_learns_rigid_distances() {
        let t = take(50);
        let m = LabelModel::train(&[&t]).expect("trains");
        let ab = m.pair(0, 1).expect("pair");
        assert!((ab.mean_m - 0.1).abs() < 1e-12 && ab.std_m < 1e-9);
        assert_eq!(m.pair(3, 0).expect("pair").count, 40);
        let back = LabelModel::from_json(&m.to_json()).expect("parses");
        assert_eq!(back.names, m.names);
        for (a, b) in back.pairs.iter().zip(&m.pairs) {
            assert_eq!(a.count, b.count);
            assert!((a.mean_m - b.mean_m).abs() < 1e-15 && (a.std_m - b.std_m).abs() < 1e-15);
        }
    }

    #[test]
    fn every_marker_keeps_its_label_across_a_dropped_frame() {
        // Frame 30 holds no point at all (a dropped frame): every trajectory ends there,
        // and no labelled partner is left to score the pieces after it; continuity names
        // them.
        let mut t = take(60);
        for m in 0..4 {
            t.clear(m, 30);
        }
        let model = LabelModel::train(&[&t]).expect("trains");
        let cloud = PointCloudTake::from_marker_take(&t, 1);
        let (tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
        let off = LabelConfig {
            bridge_secs: 0.0,
            ..LabelConfig::default()
        };
        let without = label(&cloud, &tracks, &model, &off).expect("labels");
        assert!(
            without.take.position(0, 40).is_none(),
            "labelled without continuity"
        );
        let out = label(&cloud, &tracks, &model, &LabelConfig::default()).expect("labels");
        assert!(out.report.bridged >= 3, "{:?}", out.report);
        for f in 0..60 {
            for m in 0..4 {
                assert_eq!(
                    out.take.position(m, f),
                    t.position(m, f),
                    "marker {m} frame {f}"
                );
            }
        }
    }

    #[test]
    fn continuity_does_not_guess_between_two_close_markers() {
        // Two markers 3 mm apart, both hidden for two frames: the ratio test refuses to
        // say which piece continues which.
        let names = ["A", "B"].map(String::from).to_vec();
        let mut t = MarkerTake::new(names, 20, 100.0);
        for f in (0..20).filter(|f| !(8..10).contains(f)) {
            let o = DVec3::new(0.01 * f as f64, 0.0, 1.0);
            t.set(0, f, o, Provenance::MEASURED_UNKNOWN);
            t.set(
                1,
                f,
                o + DVec3::new(0.0, 0.003, 0.0),
                Provenance::MEASURED_UNKNOWN,
            );
        }
        let cloud = PointCloudTake::from_marker_take(&t, 1);
        let (tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
        let c = continuations(&cloud, &tracks.trajectories, &LabelConfig::default());
        assert!(c.iter().all(Option::is_none), "{c:?}");
    }

    #[test]
    fn marker_is_relabelled_after_occlusion_and_a_ghost_is_left_alone() {
        let t = take(60);
        let model = LabelModel::train(&[&t]).expect("trains");
        // Labels only in frame 0; a still ghost appears in frames 25..40.
        let mut cloud = PointCloudTake::from_marker_take(&t, 1);
        let ghost = DVec3::new(0.3, 0.3, 1.0);
        let mut with_ghost = PointCloudTake::new(cloud.rate_hz);
        for f in 0..cloud.frames() {
            let r = cloud.frame(f);
            let mut pts: Vec<_> = r
                .map(|i| (cloud.positions_m[i], cloud.provenance[i], cloud.labels[i]))
                .collect();
            if (25..40).contains(&f) {
                pts.push((ghost, Provenance::MEASURED_UNKNOWN, None));
            }
            with_ghost.push_frame(pts);
        }
        cloud = with_ghost;
        let (tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
        let out = label(&cloud, &tracks, &model, &LabelConfig::default()).expect("labels");
        for f in 0..60 {
            for m in 0..4 {
                assert_eq!(
                    out.take.position(m, f),
                    t.position(m, f),
                    "marker {m} frame {f}"
                );
            }
        }
        let ghosts = cloud
            .positions_m
            .iter()
            .zip(&out.point_labels)
            .filter(|(p, l)| **p == ghost && l.is_none())
            .count();
        assert_eq!(ghosts, 15);
    }

    #[test]
    fn progress_reports_each_pass_in_frames_and_changes_nothing() {
        let t = take(60);
        let model = LabelModel::train(&[&t]).expect("trains");
        let cloud = PointCloudTake::from_marker_take(&t, 1);
        let (mut tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
        // A swap, so that a pass cuts a trajectory (pieces beyond the pass's total).
        for f in 30..60 {
            let a = tracks.trajectories[0].points[f];
            tracks.trajectories[0].points[f] = tracks.trajectories[1].points[f];
            tracks.trajectories[1].points[f] = a;
        }
        let plain = label(&cloud, &tracks, &model, &LabelConfig::default()).expect("labels");
        let p = crate::progress::CountingProgress::new();
        let counted = label_with_progress(&cloud, &tracks, &model, &LabelConfig::default(), &p)
            .expect("labels");
        assert_eq!(plain.point_labels, counted.point_labels);
        assert_eq!(plain.take, counted.take);
        assert_eq!(plain.report, counted.report);
        assert!(plain.report.swaps_fixed >= 1 && plain.report.passes >= 2);
        assert_eq!(plain.swaps_fixed.len(), plain.report.swaps_fixed);
        let s = p.stages();
        assert_eq!(s.len(), plain.report.passes);
        for (i, st) in s.iter().enumerate() {
            assert_eq!(st.stage, format!("label pass {}/4", i + 1));
            assert_eq!(st.unit, "frames");
            assert_eq!((st.done, st.total, st.finished), (60, 60, true), "{st:?}");
        }
    }

    #[test]
    fn a_switched_trajectory_is_cut_and_relabelled() {
        // Frame 0 labelled; from frame 30 the points of A and B are exchanged inside one
        // trajectory each (as a tracker that jumped would produce).
        let t = take(60);
        let model = LabelModel::train(&[&t]).expect("trains");
        let cloud = PointCloudTake::from_marker_take(&t, 1);
        let (mut tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
        let (ia, ib) = (0, 1);
        assert!(tracks.trajectories[ia].len() == 60 && tracks.trajectories[ib].len() == 60);
        for f in 30..60 {
            let a = tracks.trajectories[ia].points[f];
            tracks.trajectories[ia].points[f] = tracks.trajectories[ib].points[f];
            tracks.trajectories[ib].points[f] = a;
        }
        let out = label(&cloud, &tracks, &model, &LabelConfig::default()).expect("labels");
        assert!(out.report.swaps_fixed >= 1, "{:?}", out.report);
        for f in 0..60 {
            assert_eq!(
                out.take.position(0, f),
                t.position(0, f),
                "frame {f} {:?}",
                out.report
            );
            assert_eq!(out.take.position(1, f), t.position(1, f), "frame {f}");
        }
    }
}
