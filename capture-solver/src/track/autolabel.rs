//! Labelling from scratch: seed labels for a take whose points carry none, found from the
//! labelling model alone (auto-identification).
//!
//! [`label`](super::label::label) names trajectories from seed labels outward. When a take
//! arrives with no labels at all, [`find_seeds`] names the points of one frame by matching
//! the model's rigid pair distances:
//! 1. the candidate frames are the first `search_frames`, most points first (the frame
//!    where the most markers are visible);
//! 2. hypotheses start from the `anchor_pairs` most rigid label pairs (least σ, at least
//!    `min_anchor_m` apart): every ordered pair of points whose distance is within
//!    `max_abs_z` σ of the pair's mean (best `candidates_per_anchor` kept);
//! 3. each hypothesis grows greedily: the free label and free point with the most rigid
//!    partners already placed, then the least RMS normalised residual
//!    `z = (|x_i − x_q| − μ_lq) / σ_lq` over those partners, are joined while the RMS is
//!    within `accept_rms_z` and no `|z|` exceeds `max_abs_z` (a label needs two placed
//!    partners, so a placement is fixed by distances to two points at least);
//!    A placement that completes one of the model's handedness checks
//!    ([`LabelModel::chirality`]) with the wrong sign is refused: distances alone do not
//!    tell a marker set from its mirror image (left from right on a symmetric body);
//! 4. the hypothesis naming the most points wins, less three per handedness check it
//!    fails (anchors can start a mirrored hypothesis), then the least mean `z²`;
//! 5. its labels and points are set aside and steps 2–4 run again on the rest, so several
//!    subjects (marker sets with distinct names in one model, whose cross-subject pairs are
//!    never rigid) are each named, until no hypothesis reaches `min_labels`.
//!
//! [`AutoSeed::runner_up`] reports how close the best different hypothesis came, so a user
//! can see when a take's start is ambiguous.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::cloud::PointCloudTake;
use super::label::{
    label_with_progress, Chirality, LabelConfig, LabelModel, Labelling, CHIRALITY_MIN_EDGE_M,
};
use super::link::Trajectories;
use super::{positive, TrackError, TwoLeast};
use crate::progress::Progress;

/// Options of [`find_seeds`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutoSeedConfig {
    /// Frames searched for a seed frame, from the first.
    pub search_frames: usize,
    /// Frames tried (those with the most points among the searched).
    pub frames_tried: usize,
    /// Most rigid label pairs used to start hypotheses.
    pub anchor_pairs: usize,
    /// Anchor pairs are at least this far apart, metres (short distances match too many
    /// point pairs).
    pub min_anchor_m: f64,
    /// Point pairs kept per anchor (least residual first).
    pub candidates_per_anchor: usize,
    /// Fewest labels a seed frame must name.
    pub min_labels: usize,
}

impl Default for AutoSeedConfig {
    fn default() -> Self {
        Self {
            search_frames: 120,
            frames_tried: 3,
            anchor_pairs: 6,
            min_anchor_m: 0.08,
            candidates_per_anchor: 24,
            min_labels: 4,
        }
    }
}

impl AutoSeedConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), TrackError> {
        positive("min_anchor_m", self.min_anchor_m)?;
        for (field, v) in [
            ("search_frames", self.search_frames),
            ("frames_tried", self.frames_tried),
            ("anchor_pairs", self.anchor_pairs),
            ("candidates_per_anchor", self.candidates_per_anchor),
            ("min_labels", self.min_labels),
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

/// Seed labels found for one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AutoSeed {
    /// Frame (index into the cloud's frames).
    pub frame: usize,
    /// `(point index in the cloud, label)` of every named point.
    pub labels: Vec<(usize, u32)>,
    /// Mean `z²` over the residuals behind the labels.
    pub mean_z2: f64,
    /// Hypotheses grown.
    pub hypotheses: usize,
    /// Labels named by the best hypothesis that differs from the chosen one in some label.
    pub runner_up: usize,
}

/// How much better (in RMS normalised residual) a label's best point must be than its next
/// best for the label to be placed before labels that cannot yet tell.
const CLEAR_MARGIN_Z: f64 = 1.0;

/// Rigid pair statistics `(mean_m, sigma_m)` for every label pair, dense.
struct Rigid {
    n: usize,
    pairs: Vec<Option<(f64, f64)>>,
    partners: Vec<Vec<usize>>,
    /// The model's handedness checks, and for each label the checks it is part of.
    chirality: Vec<Chirality>,
    checks_of: Vec<Vec<usize>>,
}

impl Rigid {
    fn new(model: &LabelModel, config: &LabelConfig) -> Self {
        let n = model.names.len();
        let mut pairs = vec![None; n * n];
        // Every rigid partner of each label, not only the closest few.
        let rigid = model.partners(
            usize::MAX,
            config.max_partner_std_m,
            config.min_pair_count,
            config.sigma_floor_m,
        );
        let mut partners = vec![Vec::new(); n];
        for (i, list) in rigid.iter().enumerate() {
            for &(j, mean_m, sigma_m) in list {
                pairs[i * n + j] = Some((mean_m, sigma_m));
                partners[i].push(j);
            }
        }
        let mut checks_of = vec![Vec::new(); n];
        for (k, c) in model.chirality.iter().enumerate() {
            for &m in &c.markers {
                if let Some(v) = checks_of.get_mut(m as usize) {
                    v.push(k);
                }
            }
        }
        Self {
            n,
            pairs,
            partners,
            chirality: model.chirality.clone(),
            checks_of,
        }
    }

    /// Whether placing label `l` at `x` completes a handedness check with the wrong sign.
    fn mirrored(&self, point_of: &[Option<usize>], points: &[DVec3], l: usize, x: DVec3) -> bool {
        self.checks_of.get(l).is_some_and(|ks| {
            ks.iter().any(|&k| {
                self.chirality
                    .get(k)
                    .is_some_and(|c| fails(c, point_of, points, Some((l, x))))
            })
        })
    }

    /// Handedness checks a full hypothesis fails.
    fn failed_checks(&self, point_of: &[Option<usize>], points: &[DVec3]) -> usize {
        self.chirality
            .iter()
            .filter(|c| fails(c, point_of, points, None))
            .count()
    }

    fn get(&self, i: usize, j: usize) -> Option<(f64, f64)> {
        self.pairs.get(i * self.n + j).copied().flatten()
    }
}

/// Whether the markers of `c`, at the points `point_of` gives them (and label `extra.0` at
/// `extra.1`), are all placed and show the wrong handedness.
fn fails(
    c: &Chirality,
    point_of: &[Option<usize>],
    points: &[DVec3],
    extra: Option<(usize, DVec3)>,
) -> bool {
    let pos = c.markers.map(|m| match extra {
        Some((l, x)) if l == m as usize => Some(x),
        _ => point_of
            .get(m as usize)
            .copied()
            .flatten()
            .and_then(|p| points.get(p).copied()),
    });
    let [Some(a), Some(b), Some(cc), Some(d)] = pos else {
        return false;
    };
    c.agrees([a, b, cc, d], CHIRALITY_MIN_EDGE_M) == Some(false)
}

/// A grown hypothesis: point of each label, and the residual sum.
#[derive(Clone)]
struct Hypothesis {
    point_of: Vec<Option<usize>>,
    named: usize,
    z2: f64,
    residuals: usize,
    /// Handedness checks failed (counted once grown).
    failed: usize,
}

/// Names the points of one frame of `cloud` from `model` alone (see the module docs);
/// `None` when no frame reaches `min_labels` labels.
pub fn find_seeds(
    cloud: &PointCloudTake,
    model: &LabelModel,
    label_config: &LabelConfig,
    config: &AutoSeedConfig,
) -> Result<Option<AutoSeed>, TrackError> {
    // With nothing named, the frames with the most unnamed points are those with the most
    // points.
    let none = vec![None; cloud.len()];
    find_seeds_from(cloud, model, label_config, config, 0, &none)
}

/// Like [`find_seeds`], over the frames `from..from + search_frames` (those with the most
/// points `labelled` leaves unnamed first), naming only points `labelled` leaves unnamed
/// with labels it does not already place in that frame; a label whose rigid partners are
/// already placed in that frame must agree with them (no `|z|` beyond `max_abs_z`).
/// `labelled` holds one label per point of `cloud`.
pub fn find_seeds_from(
    cloud: &PointCloudTake,
    model: &LabelModel,
    label_config: &LabelConfig,
    config: &AutoSeedConfig,
    from: usize,
    labelled: &[Option<u32>],
) -> Result<Option<AutoSeed>, TrackError> {
    config.validate()?;
    label_config.validate()?;
    let rigid = Rigid::new(model, label_config);
    let end = cloud
        .frames()
        .min(from.saturating_add(config.search_frames));
    let unnamed = |f: usize| {
        cloud
            .frame(f)
            .filter(|&i| labelled.get(i).copied().flatten().is_none())
            .count()
    };
    let mut frames: Vec<usize> = (from.min(end)..end).collect();
    frames.sort_by_key(|&f| (std::cmp::Reverse(unnamed(f)), f));
    frames.truncate(config.frames_tried);
    Ok(seeds_among(
        cloud,
        &rigid,
        label_config,
        config,
        &frames,
        labelled,
    ))
}

/// The best seed over `frames`, with the labels and points `labelled` already names in
/// each frame set aside.
fn seeds_among(
    cloud: &PointCloudTake,
    rigid: &Rigid,
    label_config: &LabelConfig,
    config: &AutoSeedConfig,
    frames: &[usize],
    labelled: &[Option<u32>],
) -> Option<AutoSeed> {
    let mut best: Option<AutoSeed> = None;
    for &f in frames {
        let range = cloud.frame(f);
        let points: Vec<DVec3> = cloud.positions_m[range.clone()].to_vec();
        // Rounds: each names one connected set of rigid clusters (one subject, or a prop);
        // the next round searches what is left.
        let mut taken_labels = vec![false; rigid.n];
        let mut taken_points = vec![false; points.len()];
        let mut placed: Vec<(usize, DVec3)> = Vec::new();
        for (k, i) in range.clone().enumerate() {
            if let Some(l) = labelled.get(i).copied().flatten() {
                if let Some(t) = taken_labels.get_mut(l as usize) {
                    *t = true;
                    taken_points[k] = true;
                    placed.push((l as usize, points[k]));
                }
            }
        }
        let mut seed = AutoSeed {
            frame: f,
            labels: Vec::new(),
            mean_z2: 0.0,
            hypotheses: 0,
            runner_up: 0,
        };
        let (mut z2, mut residuals) = (0.0, 0usize);
        while let Some((h, count, runner_up)) = best_hypothesis(
            &points,
            rigid,
            label_config,
            config,
            &taken_labels,
            &taken_points,
        ) {
            if h.named < config.min_labels {
                break;
            }
            if seed.labels.is_empty() {
                seed.runner_up = runner_up;
            }
            seed.hypotheses += count;
            z2 += h.z2;
            residuals += h.residuals;
            for (l, p) in h.point_of.iter().enumerate() {
                if let Some(p) = *p {
                    taken_labels[l] = true;
                    taken_points[p] = true;
                    // A label that contradicts a marker already named in this frame is
                    // not a seed.
                    let agrees = placed.iter().all(|&(q, y)| {
                        rigid.get(l, q).is_none_or(|(mean, sigma)| {
                            ((points[p].distance(y) - mean) / sigma).abs() <= label_config.max_abs_z
                        })
                    });
                    if agrees {
                        seed.labels.push((range.start + p, l as u32));
                    }
                }
            }
        }
        if seed.labels.len() < config.min_labels {
            continue;
        }
        seed.labels.sort_unstable();
        seed.mean_z2 = z2 / residuals.max(1) as f64;
        if best
            .as_ref()
            .is_none_or(|b| seed.labels.len() > b.labels.len())
        {
            best = Some(seed);
        }
    }
    best
}

/// Options of [`label_reseeding`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReseedConfig {
    /// Span searched for a seed frame after a stretch where the labelling lost track, s.
    pub window_secs: f64,
    /// Trajectories shorter than this are not counted as lost markers (ghosts are short),
    /// frames.
    pub min_trajectory_frames: usize,
    /// Most rounds of re-seeding and labelling.
    pub max_rounds: usize,
}

impl Default for ReseedConfig {
    fn default() -> Self {
        Self {
            window_secs: 1.0,
            min_trajectory_frames: 5,
            max_rounds: 6,
        }
    }
}

/// Labels `tracks` with `model` from the seeds `cloud.labels` holds, then finds seeds
/// again wherever the labelling lost the subject: every frame where at least
/// `config.min_labels` points of trajectories of at least `min_trajectory_frames` frames
/// stayed unlabelled starts a search over the next `window_secs`
/// ([`find_seeds_from`], which never renames a point already labelled and refuses a label
/// that contradicts one); the new seeds join the old and the take is labelled again,
/// until a round finds nothing. Returns the labelling and the seeds it added.
pub fn label_reseeding(
    cloud: &PointCloudTake,
    tracks: &Trajectories,
    model: &LabelModel,
    label_config: &LabelConfig,
    config: &AutoSeedConfig,
    reseed: &ReseedConfig,
    progress: &dyn Progress,
) -> Result<(Labelling, Vec<AutoSeed>), TrackError> {
    positive("window_secs", reseed.window_secs)?;
    let mut seeded = cloud.clone();
    let mut out = label_with_progress(&seeded, tracks, model, label_config, progress)?;
    let window = ((reseed.window_secs * cloud.rate_hz).round() as usize).max(1);
    let search = AutoSeedConfig {
        search_frames: window,
        ..*config
    };
    let mut added = Vec::new();
    for _ in 0..reseed.max_rounds {
        let lost = |f: usize, labels: &[Option<u32>]| {
            cloud
                .frame(f)
                .filter(|&i| {
                    labels.get(i).copied().flatten().is_none()
                        && tracks
                            .of_point
                            .get(i)
                            .and_then(|&t| tracks.trajectories.get(t as usize))
                            .is_some_and(|t| t.len() >= reseed.min_trajectory_frames)
                })
                .count()
        };
        let mut found = Vec::new();
        let mut f = 0;
        while f < cloud.frames() {
            if lost(f, &out.point_labels) < config.min_labels {
                f += 1;
                continue;
            }
            match find_seeds_from(cloud, model, label_config, &search, f, &out.point_labels)? {
                Some(mut seed) => {
                    f = seed.frame + window;
                    if continuity_agrees(&mut seed, cloud, &out, label_config) {
                        found.push(seed);
                    }
                }
                None => f += window,
            }
        }
        if found.is_empty() {
            break;
        }
        for seed in &found {
            apply_seeds(&mut seeded, seed);
        }
        added.extend(found);
        out = label_with_progress(&seeded, tracks, model, label_config, progress)?;
    }
    Ok((out, added))
}

/// Checks a seed found after the labelling lost the subject against where the labelled
/// markers were just before (within `bridge_secs`): a label whose last position is
/// farther from its seed point than a bridge's gate allows is dropped, and when more
/// than a quarter of the labels that can be checked are dropped the whole seed is refused
/// (a mirror image, or another subject). Returns whether the seed is kept.
fn continuity_agrees(
    seed: &mut AutoSeed,
    cloud: &PointCloudTake,
    out: &Labelling,
    config: &LabelConfig,
) -> bool {
    let bridge = (config.bridge_secs * cloud.rate_hz).round() as usize;
    let (mut checked, mut bad) = (0usize, 0usize);
    let mut keep = Vec::with_capacity(seed.labels.len());
    for &(p, l) in &seed.labels {
        let Some(x) = cloud.positions_m.get(p).copied() else {
            continue;
        };
        let last = (seed.frame.saturating_sub(bridge)..seed.frame)
            .rev()
            .find_map(|f| out.take.position(l as usize, f).map(|y| (f, y)));
        match last {
            Some((f, y)) => {
                checked += 1;
                let dt = (seed.frame - f) as f64 / cloud.rate_hz;
                if x.distance(y) > config.bridge_gate(dt) {
                    bad += 1;
                } else {
                    keep.push((p, l));
                }
            }
            None => keep.push((p, l)),
        }
    }
    if bad * 4 > checked {
        return false;
    }
    seed.labels = keep;
    true
}

/// Writes `seed`'s labels into `cloud` (the points of its frame; other labels untouched).
pub fn apply_seeds(cloud: &mut PointCloudTake, seed: &AutoSeed) {
    for &(p, l) in &seed.labels {
        if let Some(slot) = cloud.labels.get_mut(p) {
            *slot = Some(l);
        }
    }
}

/// The best hypothesis for one frame's points, the number grown, and the runner-up's count.
fn best_hypothesis(
    points: &[DVec3],
    rigid: &Rigid,
    label_config: &LabelConfig,
    config: &AutoSeedConfig,
    taken_labels: &[bool],
    taken_points: &[bool],
) -> Option<(Hypothesis, usize, usize)> {
    let n = rigid.n;
    // Anchors: the most rigid pairs, long enough, each label in one anchor at most.
    let mut pairs: Vec<(f64, usize, usize, f64)> = (0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .filter_map(|(i, j)| {
            rigid
                .get(i, j)
                .filter(|(m, _)| *m >= config.min_anchor_m)
                .map(|(m, s)| (s, i, j, m))
        })
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut used = taken_labels.to_vec();
    let mut anchors = Vec::new();
    for (s, i, j, m) in pairs {
        if anchors.len() >= config.anchor_pairs {
            break;
        }
        if used[i] || used[j] {
            continue;
        }
        used[i] = true;
        used[j] = true;
        anchors.push((i, j, m, s));
    }
    let mut grown: Vec<Hypothesis> = Vec::new();
    for &(a, b, mean, sigma) in &anchors {
        let mut cand: Vec<(f64, usize, usize)> = Vec::new();
        for (p, x) in points.iter().enumerate() {
            for (q, y) in points.iter().enumerate() {
                if p == q || taken_points[p] || taken_points[q] {
                    continue;
                }
                let z = (x.distance(*y) - mean) / sigma;
                if z.abs() <= label_config.max_abs_z {
                    cand.push((z.abs(), p, q));
                }
            }
        }
        cand.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        cand.truncate(config.candidates_per_anchor);
        for (z, p, q) in cand {
            let mut h = Hypothesis {
                point_of: vec![None; n],
                named: 2,
                z2: z * z,
                residuals: 1,
                failed: 0,
            };
            h.point_of[a] = Some(p);
            h.point_of[b] = Some(q);
            grow(
                &mut h,
                points,
                rigid,
                label_config,
                taken_labels,
                taken_points,
            );
            grown.push(h);
        }
    }
    let count = grown.len();
    for h in &mut grown {
        h.failed = rigid.failed_checks(&h.point_of, points);
    }
    let key = |h: &Hypothesis| {
        (
            h.named as i64 - 3 * h.failed as i64,
            -(h.z2 / h.residuals.max(1) as f64),
        )
    };
    let best_index = (0..grown.len()).max_by(|&x, &y| {
        let (kx, ky) = (key(&grown[x]), key(&grown[y]));
        kx.0.cmp(&ky.0).then(kx.1.total_cmp(&ky.1)).then(y.cmp(&x))
    })?;
    let best = grown[best_index].clone();
    let runner_up = grown
        .iter()
        .filter(|h| {
            h.point_of
                .iter()
                .zip(&best.point_of)
                .any(|(a, b)| a.is_some() && b.is_some() && a != b)
        })
        .map(|h| h.named)
        .max()
        .unwrap_or(0);
    Some((best, count, runner_up))
}

/// Greedy growth of a hypothesis (step 3 of the module docs), keeping for every free label
/// and free point the running residual sums over the placed partners.
fn grow(
    h: &mut Hypothesis,
    points: &[DVec3],
    rigid: &Rigid,
    config: &LabelConfig,
    taken_labels: &[bool],
    taken_points: &[bool],
) {
    let n = rigid.n;
    let m = points.len();
    // Per (label, point): residual count, Σz², max |z|.
    let mut acc = vec![(0_usize, 0.0_f64, 0.0_f64); n * m];
    let mut point_used = taken_points.to_vec();
    let mut refused = vec![false; n * m];
    let add = |acc: &mut Vec<(usize, f64, f64)>, q: usize, x: DVec3| {
        for &l in &rigid.partners[q] {
            let Some((mean, sigma)) = rigid.get(l, q) else {
                continue;
            };
            for (i, y) in points.iter().enumerate() {
                let z = (y.distance(x) - mean) / sigma;
                let e = &mut acc[l * m + i];
                e.0 += 1;
                e.1 += z * z;
                e.2 = e.2.max(z.abs());
            }
        }
    };
    for (q, p) in h.point_of.clone().iter().enumerate() {
        if let Some(p) = *p {
            point_used[p] = true;
            add(&mut acc, q, points[p]);
        }
    }
    loop {
        // (clear, partners placed, rms, label, point): a label is clear when its best
        // point beats the next best by `CLEAR_MARGIN_Z`; clear labels go first, so a label
        // whose partners so far cannot tell two points apart waits for more partners.
        let mut pick: Option<(bool, usize, f64, usize, usize)> = None;
        for l in (0..n).filter(|&l| h.point_of[l].is_none() && !taken_labels[l]) {
            let mut two = TwoLeast::new();
            for i in (0..m).filter(|&i| !point_used[i] && !refused[l * m + i]) {
                let (c, z2, zmax) = acc[l * m + i];
                if c < 2 {
                    continue;
                }
                let rms = if zmax > config.max_abs_z {
                    f64::INFINITY
                } else {
                    (z2 / c as f64).sqrt()
                };
                two.offer(rms, i);
            }
            let second = two.second;
            let Some((rms, i)) = two.best else {
                continue;
            };
            if rms > config.accept_rms_z {
                continue;
            }
            let c = acc[l * m + i].0;
            let clear = second - rms >= CLEAR_MARGIN_Z;
            let better = pick.is_none_or(|(pk, pc, pr, _, _)| {
                (clear, c) > (pk, pc) || ((clear, c) == (pk, pc) && rms < pr)
            });
            if better {
                pick = Some((clear, c, rms, l, i));
            }
        }
        let pick = pick.map(|(_, c, rms, l, i)| (c, rms, l, i));
        let Some((c, rms, l, i)) = pick else {
            break;
        };
        if rigid.mirrored(&h.point_of, points, l, points[i]) {
            refused[l * m + i] = true;
            continue;
        }
        h.point_of[l] = Some(i);
        point_used[i] = true;
        h.named += 1;
        h.z2 += rms * rms * c as f64;
        h.residuals += c;
        add(&mut acc, l, points[i]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::take::{MarkerTake, Provenance};
    use rand::SeedableRng;
    use rand_distr::Distribution;

    const MEASURED: Provenance = Provenance::Measured {
        cameras: 0,
        camera_mask: 0,
        residual_px: None,
        residual_m: None,
    };

    /// The walk's true markers with 0.5 mm noise as a labelled take.
    fn noisy_take(seed: u64, secs: f64) -> (MarkerTake, crate::synthetic::Scene) {
        let cfg = crate::synthetic::SceneConfig {
            seed,
            duration_secs: secs,
            ..crate::synthetic::SceneConfig::default()
        };
        let scene = crate::synthetic::generate(&cfg, None).expect("scene");
        let names: Vec<String> = scene.markers.iter().map(|m| m.name.clone()).collect();
        let frames = scene.frames.len();
        let mut take = MarkerTake::new(names, frames, cfg.rate_hz);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = rand_distr::Normal::new(0.0, 0.5e-3).expect("normal");
        for f in 0..frames {
            for (m, x) in scene.truth_at(f).iter().enumerate() {
                let e = DVec3::new(
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                );
                take.set(m, f, *x + e, MEASURED);
            }
        }
        (take, scene)
    }

    #[test]
    fn names_a_frame_of_anonymous_points_with_ghosts_and_a_hidden_marker() {
        let (train, _) = noisy_take(2, 2.0);
        let model = LabelModel::train(&[&train]).expect("model");
        let (take, _) = noisy_take(1, 0.5);
        let mut cloud = PointCloudTake::from_marker_take(&take, 0);
        // Rebuild frame 0 with two markers hidden, shuffled order and three ghosts.
        let r = cloud.frame(0);
        let mut pts: Vec<(DVec3, Option<u32>)> = cloud.positions_m[r]
            .iter()
            .enumerate()
            .filter(|(m, _)| *m != 5 && *m != 20)
            .map(|(m, x)| (*x, Some(m as u32)))
            .collect();
        let c = pts.iter().map(|p| p.0).sum::<DVec3>() / pts.len() as f64;
        for g in [
            DVec3::new(0.21, -0.13, 0.4),
            DVec3::new(-0.3, 0.05, -0.2),
            DVec3::new(0.02, 0.33, 0.1),
        ] {
            pts.push((c + g, None));
        }
        pts.reverse();
        let mut only = PointCloudTake::new(cloud.rate_hz);
        only.push_frame(
            pts.iter()
                .map(|(x, _)| (*x, MEASURED, None))
                .collect::<Vec<_>>(),
        );
        cloud = only;
        let seed = find_seeds(
            &cloud,
            &model,
            &LabelConfig::default(),
            &AutoSeedConfig::default(),
        )
        .expect("valid")
        .expect("a seed frame");
        let wrong: Vec<_> = seed
            .labels
            .iter()
            .filter(|(p, l)| pts[*p].1 != Some(*l))
            .collect();
        assert!(wrong.is_empty(), "wrong labels {wrong:?}");
        // Every visible marker is named, and no ghost.
        assert_eq!(seed.labels.len(), take.markers() - 2, "{seed:?}");
    }

    #[test]
    fn seeds_are_found_again_after_the_subject_was_lost() {
        // The subject leaves the volume for half a second (longer than continuity
        // bridges): without new seeds nothing after it is named.
        let (train, _) = noisy_take(2, 2.0);
        let model = LabelModel::train(&[&train]).expect("model");
        let (mut take, _) = noisy_take(1, 2.0);
        let (lost, back) = (100, 160);
        for f in lost..back {
            for m in 0..take.markers() {
                take.clear(m, f);
            }
        }
        let truth = PointCloudTake::from_marker_take(&take, take.frames).labels;
        let mut cloud = PointCloudTake::from_marker_take(&take, 0);
        let lc = LabelConfig::default();
        let seed = find_seeds(&cloud, &model, &lc, &AutoSeedConfig::default())
            .expect("valid")
            .expect("seeds");
        apply_seeds(&mut cloud, &seed);
        let (tracks, _) =
            crate::track::link::link(&cloud, &crate::track::link::LinkConfig::default())
                .expect("links");
        let plain = crate::track::label::label(&cloud, &tracks, &model, &lc).expect("labels");
        let after = cloud.frame(back).start;
        let named = |labels: &[Option<u32>]| labels[after..].iter().flatten().count();
        assert_eq!(named(&plain.point_labels), 0);
        let (out, added) = label_reseeding(
            &cloud,
            &tracks,
            &model,
            &lc,
            &AutoSeedConfig::default(),
            &ReseedConfig::default(),
            &crate::progress::NoProgress,
        )
        .expect("labels");
        assert!(added.iter().any(|s| s.frame >= back), "{added:?}");
        let right = out.point_labels[after..]
            .iter()
            .zip(&truth[after..])
            .filter(|(l, t)| l.is_some() && l == t)
            .count();
        let wrong = out.point_labels[after..]
            .iter()
            .zip(&truth[after..])
            .filter(|(l, t)| l.is_some() && l != t)
            .count();
        let all = cloud.len() - after;
        assert_eq!(wrong, 0);
        assert!(right * 100 >= all * 99, "{right} of {all}");
    }

    #[test]
    fn a_seed_search_from_a_frame_names_only_what_is_not_named() {
        let (train, _) = noisy_take(2, 1.0);
        let model = LabelModel::train(&[&train]).expect("model");
        let (take, _) = noisy_take(1, 0.2);
        let cloud = PointCloudTake::from_marker_take(&take, 0);
        let truth = PointCloudTake::from_marker_take(&take, take.frames).labels;
        // Half the markers of every frame are already named.
        let labelled: Vec<Option<u32>> = truth.iter().map(|l| l.filter(|&m| m % 2 == 0)).collect();
        let seed = find_seeds_from(
            &cloud,
            &model,
            &LabelConfig::default(),
            &AutoSeedConfig::default(),
            10,
            &labelled,
        )
        .expect("valid")
        .expect("seeds");
        assert!(seed.frame >= 10);
        for &(p, l) in &seed.labels {
            assert!(labelled[p].is_none(), "renamed a named point");
            assert_eq!(truth[p], Some(l));
            assert_eq!(l % 2, 1);
        }
        assert!(!seed.labels.is_empty());
    }

    #[test]
    fn nothing_to_name_in_noise() {
        let (train, _) = noisy_take(2, 1.0);
        let model = LabelModel::train(&[&train]).expect("model");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let u = rand_distr::Uniform::new(-3.0, 3.0);
        let mut cloud = PointCloudTake::new(120.0);
        cloud.push_frame(
            (0..12)
                .map(|_| {
                    let x = DVec3::new(u.sample(&mut rng), u.sample(&mut rng), u.sample(&mut rng));
                    (x, MEASURED, None)
                })
                .collect::<Vec<_>>(),
        );
        let seed = find_seeds(
            &cloud,
            &model,
            &LabelConfig::default(),
            &AutoSeedConfig {
                min_labels: 6,
                ..AutoSeedConfig::default()
            },
        )
        .expect("valid");
        assert!(seed.is_none(), "{seed:?}");
    }
}
