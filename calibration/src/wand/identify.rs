//! Finding the wand's markers among a camera's blobs.
//!
//! Blobs are undistorted into normalized coordinates with the given (approximate)
//! intrinsics, so that the wand's image is a straight line. A candidate is an ordered pair
//! of end blobs `(a, b)` and, for each interior marker `k`, the blob closest to the line
//! `a + t (b − a)` whose parameter `t` is within `ratio_tolerance` of the spec's affine
//! ratio `r_k = (m_k − m_0) / (m_K − m_0)` (perspective shifts it by at most a few percent for
//! a wand that is short against its distance) and whose distance from the line is below
//! `line_tolerance_px`. With ≥ 4 markers the cross-ratios of consecutive quadruples —
//! projective invariants — must match the spec within `cross_ratio_tolerance` (relative).
//! A camera-frame with two different matching blob sets is ambiguous and dropped.

use glam::DVec2;
use rayon::prelude::*;

use super::report::IdentificationReport;
use super::{BlobFrame, WandConfig, WandSpec};
use crate::bundle::WandObservation;
use crate::camera::Projector;

/// Outcome of identification in one camera-frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// The blob indices of the wand's markers, in spec order.
    Found(Vec<usize>),
    /// Fewer blobs than markers.
    TooFewBlobs,
    /// No set matched; `collinear` says whether enough blobs lay on one line (so the
    /// spacing, not the line, failed).
    NotFound {
        /// Enough blobs were collinear.
        collinear: bool,
    },
    /// Several different blob sets matched.
    Ambiguous,
}

/// Spacing ratios of a spec: `(m_k − m_0) / (m_last − m_0)`.
pub fn spec_ratios(markers_m: &[f64]) -> Vec<f64> {
    let (Some(first), Some(last)) = (markers_m.first(), markers_m.last()) else {
        return Vec::new();
    };
    let len = last - first;
    markers_m.iter().map(|m| (m - first) / len).collect()
}

fn cross_ratio(t: [f64; 4]) -> f64 {
    ((t[2] - t[0]) * (t[3] - t[1])) / ((t[2] - t[1]) * (t[3] - t[0]))
}

/// Identifies the wand among `normalized` blob positions (undistorted normalized
/// coordinates; `None` for blobs that could not be undistorted). `focal_px` converts the
/// pixel tolerances.
pub fn identify_wand(
    normalized: &[Option<DVec2>],
    focal_px: f64,
    ratios: &[f64],
    config: &WandConfig,
) -> Outcome {
    let k = ratios.len();
    let pts: Vec<(usize, DVec2)> = normalized
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.map(|p| (i, p)))
        .collect();
    if pts.len() < k || k < 3 {
        return Outcome::TooFewBlobs;
    }
    let line_tol = config.line_tolerance_px / focal_px;
    let min_len = 20.0 / focal_px;
    let spec_cr: Vec<f64> = ratios
        .windows(4)
        .map(|w| cross_ratio([w[0], w[1], w[2], w[3]]))
        .collect();
    let mut collinear = false;
    let mut best: Option<(f64, Vec<usize>)> = None;
    let mut ambiguous = false;
    for &(ia, a) in &pts {
        for &(ib, b) in &pts {
            if ia == ib {
                continue;
            }
            let v = b - a;
            let len2 = v.length_squared();
            if len2 < min_len * min_len {
                continue;
            }
            let len = len2.sqrt();
            // Blobs on the segment, with their line parameter.
            let on_line: Vec<(usize, f64, f64)> = pts
                .iter()
                .filter(|(i, _)| *i != ia && *i != ib)
                .filter_map(|&(i, p)| {
                    let w = p - a;
                    let t = w.dot(v) / len2;
                    let dist = (w.perp_dot(v) / len).abs();
                    (dist < line_tol && t > 0.0 && t < 1.0).then_some((i, t, dist))
                })
                .collect();
            if on_line.len() + 2 < k {
                continue;
            }
            collinear = true;
            let mut chosen = vec![ia];
            let mut ts = vec![0.0];
            let mut score = 0.0;
            let mut ok = true;
            for r in &ratios[1..k - 1] {
                let pick = on_line
                    .iter()
                    .filter(|(i, t, _)| {
                        (t - r).abs() < config.ratio_tolerance && !chosen.contains(i)
                    })
                    .min_by(|x, y| (x.1 - r).abs().total_cmp(&(y.1 - r).abs()));
                let Some(&(i, t, dist)) = pick else {
                    ok = false;
                    break;
                };
                chosen.push(i);
                ts.push(t);
                score += (dist / line_tol).powi(2) + ((t - r) / config.ratio_tolerance).powi(2);
            }
            if !ok {
                continue;
            }
            chosen.push(ib);
            ts.push(1.0);
            let cr_ok = ts.windows(4).zip(&spec_cr).all(|(w, s)| {
                let c = cross_ratio([w[0], w[1], w[2], w[3]]);
                ((c - s) / s).abs() < config.cross_ratio_tolerance
            });
            if !cr_ok {
                continue;
            }
            match &best {
                None => best = Some((score, chosen)),
                Some((s, set)) => {
                    let mut x = set.clone();
                    let mut y = chosen.clone();
                    x.sort_unstable();
                    y.sort_unstable();
                    if x != y {
                        ambiguous = true;
                    }
                    if score < *s {
                        best = Some((score, chosen));
                    }
                }
            }
        }
    }
    if ambiguous {
        return Outcome::Ambiguous;
    }
    match best {
        Some((_, set)) => Outcome::Found(set),
        None => Outcome::NotFound { collinear },
    }
}

/// The wand found in every camera-frame of a take.
#[derive(Debug, Clone, Default)]
pub struct Identification {
    /// One entry per camera-frame where the wand was found, sorted by (frame, camera).
    pub observations: Vec<WandObservation>,
    /// The markers' centroids, pixels, `markers` per observation.
    pub points_px: Vec<DVec2>,
    /// Counts.
    pub report: IdentificationReport,
}

/// Normalized coordinates of a camera's blobs.
pub fn normalize(projector: &Projector, blobs: &[DVec2]) -> Vec<Option<DVec2>> {
    blobs.iter().map(|b| projector.undistort(*b)).collect()
}

/// Per camera: index, outcome, the wand's centroids, blob count.
type CameraOutcome = (usize, Outcome, Vec<DVec2>, usize);

/// Identifies the wand with marker positions `markers_m` in every camera-frame.
pub fn identify_markers(
    projectors: &[Projector],
    markers_m: &[f64],
    frames: &[BlobFrame],
    config: &WandConfig,
) -> Identification {
    let ratios = spec_ratios(markers_m);
    let per_frame: Vec<Vec<CameraOutcome>> = frames
        .par_iter()
        .map(|f| {
            projectors
                .iter()
                .enumerate()
                .map(|(c, p)| {
                    let blobs = f.camera(c);
                    let outcome =
                        identify_wand(&normalize(p, blobs), p.intrinsics.fx, &ratios, config);
                    let pts = match &outcome {
                        Outcome::Found(set) => {
                            set.iter().filter_map(|i| blobs.get(*i).copied()).collect()
                        }
                        _ => Vec::new(),
                    };
                    (c, outcome, pts, blobs.len())
                })
                .collect()
        })
        .collect();
    let mut out = Identification::default();
    let mut blob_counts = Vec::new();
    for (frame, cams) in per_frame.into_iter().enumerate() {
        for (c, outcome, pts, nblobs) in cams {
            blob_counts.push(nblobs);
            match outcome {
                Outcome::Found(_) if pts.len() == ratios.len() => {
                    out.report.identified += 1;
                    out.report.enough_blobs += 1;
                    out.observations.push(WandObservation {
                        frame: frame as u32,
                        camera: c as u16,
                        start: out.points_px.len() as u32,
                    });
                    out.points_px.extend(pts);
                }
                Outcome::Found(_) | Outcome::NotFound { collinear: false } => {
                    out.report.enough_blobs += 1;
                }
                Outcome::TooFewBlobs => {}
                Outcome::NotFound { collinear: true } => {
                    out.report.enough_blobs += 1;
                    out.report.collinear_mismatched += 1;
                }
                Outcome::Ambiguous => {
                    out.report.enough_blobs += 1;
                    out.report.ambiguous += 1;
                }
            }
        }
    }
    blob_counts.sort_unstable();
    out.report.camera_frames = blob_counts.len();
    out.report.median_blobs = blob_counts.get(blob_counts.len() / 2).copied().unwrap_or(0);
    out
}

/// Identifies the spec's wand in a take (see [`identify_markers`]).
pub fn identify_take(
    projectors: &[Projector],
    spec: &WandSpec,
    frames: &[BlobFrame],
    config: &WandConfig,
) -> Identification {
    identify_markers(projectors, &spec.markers_m, frames, config)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wand_at(a: DVec2, b: DVec2, ratios: &[f64]) -> Vec<Option<DVec2>> {
        ratios.iter().map(|r| Some(a + (b - a) * *r)).collect()
    }

    #[test]
    fn finds_the_wand_among_spurious_blobs_in_order() {
        let ratios = spec_ratios(&[0.0, 0.15, 0.5]);
        let mut blobs = vec![Some(DVec2::new(0.3, -0.2)), Some(DVec2::new(-0.1, 0.25))];
        let wand = wand_at(DVec2::new(0.1, 0.1), DVec2::new(-0.05, -0.12), &ratios);
        // Reversed order in the blob list.
        blobs.extend(wand.iter().rev().copied());
        let out = identify_wand(&blobs, 1600.0, &ratios, &WandConfig::default());
        assert_eq!(out, Outcome::Found(vec![4, 3, 2]));
    }

    #[test]
    fn rejects_wrong_spacing_and_reports_collinear() {
        let ratios = spec_ratios(&[0.0, 0.15, 0.5]);
        let other = spec_ratios(&[0.0, 0.25, 0.5]);
        let blobs = wand_at(DVec2::new(0.1, 0.1), DVec2::new(-0.05, -0.12), &other);
        let out = identify_wand(&blobs, 1600.0, &ratios, &WandConfig::default());
        assert_eq!(out, Outcome::NotFound { collinear: true });
    }

    #[test]
    fn five_marker_wand_uses_cross_ratios() {
        let ratios = spec_ratios(&[0.0, 0.1, 0.25, 0.45, 0.5]);
        let blobs = wand_at(DVec2::new(-0.2, 0.1), DVec2::new(0.15, 0.05), &ratios);
        let out = identify_wand(&blobs, 1600.0, &ratios, &WandConfig::default());
        assert_eq!(out, Outcome::Found(vec![0, 1, 2, 3, 4]));
        let mut wrong = blobs.clone();
        wrong[2] = Some(DVec2::new(-0.2, 0.1) + DVec2::new(0.35, -0.05) * 0.29);
        let out = identify_wand(&wrong, 1600.0, &ratios, &WandConfig::default());
        assert!(matches!(out, Outcome::NotFound { .. }), "{out:?}");
    }

    #[test]
    fn too_few_blobs_is_reported() {
        let ratios = spec_ratios(&[0.0, 0.15, 0.5]);
        let out = identify_wand(
            &[Some(DVec2::ZERO)],
            1600.0,
            &ratios,
            &WandConfig::default(),
        );
        assert_eq!(out, Outcome::TooFewBlobs);
    }
}
