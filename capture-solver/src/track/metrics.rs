//! Labelling against ground truth: accuracy, macro F1 with the ghost class, unresolved
//! swaps.
//!
//! Every point of a take is one sample; its true class is a marker or *ghost* (`None`), and
//! the labelling's prediction is a label or unlabelled (`None`). `accuracy` is the fraction
//! of samples predicted as their true class; `macro_f1` is the mean over every class that
//! occurs (in the truth or the prediction, ghost included) of `2 TP / (2 TP + FP + FN)`;
//! an *unresolved swap* is a maximal run of consecutive frames in which one label sits on
//! another real marker (a ghost carrying a label counts against accuracy and F1, not here).

use glam::DVec3;
use serde::Serialize;

use super::cloud::PointCloudTake;

/// Labelling figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LabelScore {
    /// Samples scored.
    pub samples: usize,
    /// Samples labelled as their true class.
    pub correct: usize,
    /// `correct / samples`.
    pub accuracy: Option<f64>,
    /// Macro F1 over markers and the ghost class.
    pub macro_f1: Option<f64>,
    /// Runs of frames in which a label sits on another real marker.
    pub unresolved_swaps: usize,
    /// Real-marker samples left unlabelled.
    pub missed: usize,
    /// Ghost samples given a label.
    pub ghosts_labelled: usize,
}

/// True class of each point: the true marker within `match_distance_m` (nearest first,
/// each marker taken once per frame), else ghost. `truth(f)` gives frame `f`'s true
/// positions, indexed by label.
pub fn truth_by_distance<'a>(
    cloud: &PointCloudTake,
    truth: impl Fn(usize) -> &'a [DVec3],
    match_distance_m: f64,
) -> Vec<Option<u32>> {
    let mut out = vec![None; cloud.len()];
    for f in 0..cloud.frames() {
        let t = truth(f);
        let r = cloud.frame(f);
        let mut cand: Vec<(f64, usize, usize)> = Vec::new();
        for i in r {
            for (m, x) in t.iter().enumerate() {
                let d = cloud.positions_m[i].distance(*x);
                if d < match_distance_m {
                    cand.push((d, i, m));
                }
            }
        }
        cand.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut used = vec![false; t.len()];
        for (_, i, m) in cand {
            if out[i].is_none() && !used[m] {
                out[i] = Some(m as u32);
                used[m] = true;
            }
        }
    }
    out
}

/// Scores `predicted` against `truth` (both one entry per point of `cloud`).
pub fn score(
    cloud: &PointCloudTake,
    truth: &[Option<u32>],
    predicted: &[Option<u32>],
) -> LabelScore {
    let mut s = LabelScore::default();
    // Per class (index 0 = ghost, m + 1 = marker m): TP, FP, FN.
    let classes = truth
        .iter()
        .chain(predicted)
        .flatten()
        .map(|&m| m as usize + 2)
        .max()
        .unwrap_or(1);
    let mut tp = vec![0usize; classes];
    let mut fp = vec![0usize; classes];
    let mut fn_ = vec![0usize; classes];
    let class = |c: Option<u32>| c.map_or(0, |m| m as usize + 1);
    for (t, p) in truth.iter().zip(predicted) {
        s.samples += 1;
        let (ct, cp) = (class(*t), class(*p));
        if ct == cp {
            s.correct += 1;
            tp[ct] += 1;
        } else {
            fp[cp] += 1;
            fn_[ct] += 1;
            if t.is_some() && p.is_none() {
                s.missed += 1;
            }
            if t.is_none() && p.is_some() {
                s.ghosts_labelled += 1;
            }
        }
    }
    let f1: Vec<f64> = (0..classes)
        .filter(|&c| tp[c] + fp[c] + fn_[c] > 0)
        .map(|c| 2.0 * tp[c] as f64 / (2 * tp[c] + fp[c] + fn_[c]) as f64)
        .collect();
    s.macro_f1 = (!f1.is_empty()).then(|| f1.iter().sum::<f64>() / f1.len() as f64);
    s.accuracy = (s.samples > 0).then(|| s.correct as f64 / s.samples as f64);
    // Swaps: per label, the frames where it sits on another real marker, in runs.
    let mut wrong: Vec<(u32, usize)> = Vec::new();
    for f in 0..cloud.frames() {
        for i in cloud.frame(f) {
            if let (Some(Some(p)), Some(Some(t))) = (predicted.get(i), truth.get(i)) {
                if p != t {
                    wrong.push((*p, f));
                }
            }
        }
    }
    wrong.sort_unstable();
    s.unresolved_swaps = wrong
        .iter()
        .enumerate()
        .filter(|(k, (l, f))| {
            k.checked_sub(1).and_then(|j| wrong.get(j)) != Some(&(*l, f.wrapping_sub(1)))
        })
        .count();
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::take::Provenance;

    #[test]
    fn scores_count_errors_by_kind_and_swaps_in_runs() {
        let mut c = PointCloudTake::new(100.0);
        for _ in 0..4 {
            c.push_frame([
                (DVec3::ZERO, Provenance::MEASURED_UNKNOWN, None),
                (DVec3::X, Provenance::MEASURED_UNKNOWN, None),
                (DVec3::Y, Provenance::MEASURED_UNKNOWN, None),
            ]);
        }
        // Points: marker 0, marker 1, ghost in every frame.
        let truth: Vec<Option<u32>> = (0..12).map(|i| [Some(0), Some(1), None][i % 3]).collect();
        let mut pred = truth.clone();
        // Frames 1 and 2: markers 0 and 1 swapped (one run per label); frame 3: ghost
        // labelled 0 and marker 0 left unlabelled.
        for f in [1, 2] {
            pred[3 * f] = Some(1);
            pred[3 * f + 1] = Some(0);
        }
        pred[9] = None;
        pred[11] = Some(0);
        let s = score(&c, &truth, &pred);
        assert_eq!(s.samples, 12);
        assert_eq!(s.correct, 6);
        assert_eq!(s.unresolved_swaps, 2);
        assert_eq!((s.missed, s.ghosts_labelled), (1, 1));
        assert!(s.macro_f1.expect("classes") < 1.0);
        let perfect = score(&c, &truth, &truth);
        assert_eq!(perfect.macro_f1, Some(1.0));
        assert_eq!(perfect.unresolved_swaps, 0);
    }

    #[test]
    fn truth_by_distance_matches_each_marker_once() {
        let mut c = PointCloudTake::new(100.0);
        c.push_frame([
            (
                DVec3::new(0.001, 0.0, 0.0),
                Provenance::MEASURED_UNKNOWN,
                None,
            ),
            (
                DVec3::new(0.002, 0.0, 0.0),
                Provenance::MEASURED_UNKNOWN,
                None,
            ),
            (
                DVec3::new(1.0, 0.0, 0.0),
                Provenance::MEASURED_UNKNOWN,
                None,
            ),
        ]);
        let truth = [DVec3::ZERO, DVec3::new(0.5, 0.0, 0.0)];
        let t = truth_by_distance(&c, |_| &truth[..], 0.01);
        assert_eq!(t, vec![Some(0), None, None]);
    }
}
