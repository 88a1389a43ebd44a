//! Trajectories: linking points frame to frame.
//!
//! Each live trajectory predicts its next position with constant velocity,
//! `x̂(f) = 2 x(f−1) − x(f−2)` (the last position when it has one point), and keeps its own
//! *prediction scale* `s`: the RMS of its past prediction errors `|x̂ − x|` over about
//! `scale_window_secs` (each error clipped at `gate_sigmas · s`, so one outlier does not
//! blow it up), pulled towards the take's running scale while it has few errors. Its gate
//! is
//!
//! ```text
//!   gate = max(min_gate_m, max_accel_m_s2 · Δt², gate_sigmas · s)
//! ```
//!
//! (the noise floor; the largest acceleration a constant-velocity prediction may miss, in
//! physical units, so the same settings hold at 50 and at 480 Hz; and the trajectory's own
//! jitter), and `max(min_gate_m, max_speed_m_s · Δt)` around a one-point trajectory's
//! position. Points and trajectories are then assigned by minimising
//!
//! ```text
//!   Σ over matched (t, p) |x̂_t − x_p|²  +  Σ over unmatched t  gate_t²
//! ```
//!
//! exactly (Kuhn–Munkres on each connected component of the gated bipartite graph; most
//! components are one trajectory and one point). A match is *ambiguous* when another
//! point was within `max(ambiguity_m, ambiguity_sigmas · s)` of the same distance to the
//! prediction, or another trajectory predicted the point about as well; then the
//! trajectory ends and the point starts a new one, so a trajectory never jumps between
//! markers where it cannot tell them apart. Points within `coincident_m` of each other
//! (one marker reported twice, or a file listing a modelled point at a marker's place)
//! are not rivals of each other, and neither are trajectories that followed such twins:
//! each twin keeps its own trajectory. Unmatched points start trajectories; unmatched
//! trajectories end.
//!
//! Deterministic: components are visited in order of their smallest trajectory index, and
//! ties in the assignment are broken by the solver's fixed order.

use glam::DVec3;
use pathfinding::matrix::Matrix;
use pathfinding::prelude::kuhn_munkres_min;
use serde::{Deserialize, Serialize};

use super::cloud::PointCloudTake;
use super::{positive, TrackError};
use crate::progress::{NoProgress, Progress};

/// Options of linking.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// Smallest gate around a prediction (noise floor), metres.
    pub min_gate_m: f64,
    /// Largest acceleration a constant-velocity prediction is allowed to miss, m/s².
    pub max_accel_m_s2: f64,
    /// Largest speed of a marker (gate of a one-point trajectory), m/s.
    pub max_speed_m_s: f64,
    /// A second candidate this close to the best makes the match ambiguous, metres (at
    /// least; see `ambiguity_sigmas`).
    pub ambiguity_m: f64,
    /// Gate in units of the trajectory's own prediction scale (0: the fixed gates alone).
    /// Off by default: on the C3D.org takes, 4 with `ambiguity_sigmas` 2 labelled fewer
    /// samples right and more wrong than the fixed gates (see the README).
    pub gate_sigmas: f64,
    /// Ambiguity margin in units of the trajectory's own prediction scale (0: the fixed
    /// `ambiguity_m` alone).
    pub ambiguity_sigmas: f64,
    /// Span over which a trajectory's prediction scale is averaged, seconds.
    pub scale_window_secs: f64,
    /// Points closer than this are twins, not rivals, metres (0: off, the default).
    pub coincident_m: f64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            min_gate_m: 0.008,
            max_accel_m_s2: 500.0,
            max_speed_m_s: 10.0,
            ambiguity_m: 0.002,
            gate_sigmas: 0.0,
            ambiguity_sigmas: 0.0,
            scale_window_secs: 0.25,
            coincident_m: 0.0,
        }
    }
}

impl LinkConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), TrackError> {
        positive("min_gate_m", self.min_gate_m)?;
        positive("max_accel_m_s2", self.max_accel_m_s2)?;
        positive("max_speed_m_s", self.max_speed_m_s)?;
        positive("scale_window_secs", self.scale_window_secs)?;
        for (field, v) in [
            ("gate_sigmas", self.gate_sigmas),
            ("ambiguity_m", self.ambiguity_m),
            ("ambiguity_sigmas", self.ambiguity_sigmas),
            ("coincident_m", self.coincident_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TrackError::Config {
                    field,
                    what: format!("must be ≥ 0, got {v}"),
                });
            }
        }
        Ok(())
    }
}

/// A trajectory: one point in each of consecutive frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Trajectory {
    /// Frame of its first point.
    pub first_frame: usize,
    /// Index (into the cloud's arrays) of its point in each frame.
    pub points: Vec<u32>,
}

impl Trajectory {
    /// Frames covered.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether it has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// One past its last frame.
    pub fn end_frame(&self) -> usize {
        self.first_frame + self.points.len()
    }
}

/// Trajectories of a take.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trajectories {
    /// In order of their first frame (then of the point that started them).
    pub trajectories: Vec<Trajectory>,
    /// Trajectory of each point of the cloud.
    pub of_point: Vec<u32>,
}

/// Counts of a linking run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LinkReport {
    /// Trajectories made.
    pub trajectories: usize,
    /// Trajectories ended because a match was ambiguous.
    pub ambiguous_ends: usize,
    /// Components solved by Kuhn–Munkres (more than one trajectory or point).
    pub assignments_solved: usize,
    /// The take's prediction scale at the end (RMS prediction error of matched points),
    /// metres.
    pub prediction_scale_m: f64,
}

struct Live {
    id: u32,
    prev: Option<DVec3>,
    last: DVec3,
    /// Running mean of clipped squared prediction errors, m², and how many went in.
    err2: f64,
    errors: usize,
}

/// Pseudo-errors of the take's scale behind each trajectory's own.
const PRIOR_ERRORS: f64 = 3.0;

impl Live {
    /// The prediction scale: the trajectory's own errors pooled with `PRIOR_ERRORS` of
    /// the take's.
    fn scale(&self, take_err2: f64) -> f64 {
        let n = self.errors as f64;
        ((n * self.err2 + PRIOR_ERRORS * take_err2) / (n + PRIOR_ERRORS)).sqrt()
    }
}

/// Costs are squared distances in µm² (integers for the exact solver).
fn cost_um2(d2_m2: f64) -> i64 {
    (d2_m2 * 1e12).round() as i64
}

/// Links the points of `cloud` into trajectories.
pub fn link(
    cloud: &PointCloudTake,
    config: &LinkConfig,
) -> Result<(Trajectories, LinkReport), TrackError> {
    link_with_progress(cloud, config, &NoProgress)
}

/// [`link`], reporting to `progress` as stage `"link"` in frames (one advance per frame).
pub fn link_with_progress(
    cloud: &PointCloudTake,
    config: &LinkConfig,
    progress: &dyn Progress,
) -> Result<(Trajectories, LinkReport), TrackError> {
    config.validate()?;
    positive("rate_hz", cloud.rate_hz)?;
    progress.start("link", "frames", cloud.frames() as u64);
    let dt = 1.0 / cloud.rate_hz;
    let accel_gate = config.min_gate_m.max(config.max_accel_m_s2 * dt * dt);
    let speed_gate = config.min_gate_m.max(config.max_speed_m_s * dt);
    let window = (config.scale_window_secs * cloud.rate_hz).max(2.0);
    // The take's scale starts at the noise floor's and follows the matched errors.
    let mut take_err2 = (config.min_gate_m / config.gate_sigmas.max(1.0)).powi(2);
    let mut out = Trajectories {
        trajectories: Vec::new(),
        of_point: vec![u32::MAX; cloud.len()],
    };
    let mut report = LinkReport::default();
    let mut live: Vec<Live> = Vec::new();
    // Scratch, reused every frame.
    let mut edges: Vec<(u32, u32, f64)> = Vec::new();
    let mut next_live: Vec<Live> = Vec::new();
    let mut point_taken: Vec<bool> = Vec::new();
    let mut frame_err2: Vec<f64> = Vec::new();
    let c2 = config.coincident_m * config.coincident_m;
    for f in 0..cloud.frames() {
        let range = cloud.frame(f);
        let pts = &cloud.positions_m[range.clone()];
        let mut pred = Vec::with_capacity(live.len());
        let mut gate = Vec::with_capacity(live.len());
        let mut margin = Vec::with_capacity(live.len());
        for l in &live {
            let s = l.scale(take_err2);
            if let Some(p) = l.prev {
                pred.push(2.0 * l.last - p);
                gate.push(accel_gate.max(config.gate_sigmas * s));
            } else {
                pred.push(l.last);
                gate.push(speed_gate.max(config.gate_sigmas * s));
            }
            margin.push(config.ambiguity_m.max(config.ambiguity_sigmas * s));
        }
        edges.clear();
        for (t, (x, g)) in pred.iter().zip(&gate).enumerate() {
            for (p, y) in pts.iter().enumerate() {
                let d2 = x.distance_squared(*y);
                if d2 < g * g {
                    edges.push((t as u32, p as u32, d2));
                }
            }
        }
        let assignment = assign(live.len(), pts.len(), &edges, &gate, &mut report);
        // Ambiguity: another candidate nearly as close, for the trajectory or the point.
        point_taken.clear();
        point_taken.resize(pts.len(), false);
        next_live.clear();
        frame_err2.clear();
        for (t, l) in live.iter().enumerate() {
            let Some(p) = assignment[t] else { continue };
            let d = pred[t].distance(pts[p]);
            // Another point nearly as close to this prediction, or another trajectory
            // that predicted this point nearly as well; twins are not rivals.
            let rival = edges.iter().any(|&(et, ep, d2)| {
                let (et, ep) = (et as usize, ep as usize);
                if (et == t) == (ep == p) || d2.sqrt() >= d + margin[t] {
                    return false;
                }
                if et == t {
                    pts[ep].distance_squared(pts[p]) > c2
                } else {
                    live[et].last.distance_squared(l.last) > c2
                }
            });
            if rival {
                report.ambiguous_ends += 1;
                continue;
            }
            point_taken[p] = true;
            let global = (range.start + p) as u32;
            out.trajectories[l.id as usize].points.push(global);
            out.of_point[global as usize] = l.id;
            let (err2, errors) = if l.prev.is_some() {
                let s = l.scale(take_err2);
                let clip = if config.gate_sigmas > 0.0 {
                    config.gate_sigmas * s
                } else {
                    f64::INFINITY
                };
                let e2 = (d * d).min(clip * clip);
                frame_err2.push(d * d);
                let n = (l.errors as f64 + 1.0).min(window);
                (l.err2 + (e2 - l.err2) / n, l.errors + 1)
            } else {
                (l.err2, l.errors)
            };
            next_live.push(Live {
                id: l.id,
                prev: Some(l.last),
                last: pts[p],
                err2,
                errors,
            });
        }
        if !frame_err2.is_empty() {
            // The frame's median error moves the take's scale (robust to a few jumps).
            let mid = frame_err2.len() / 2;
            let (_, m, _) = frame_err2.select_nth_unstable_by(mid, f64::total_cmp);
            take_err2 += (*m - take_err2) / window;
        }
        for (p, taken) in point_taken.iter().enumerate() {
            if *taken {
                continue;
            }
            let id = out.trajectories.len() as u32;
            let global = (range.start + p) as u32;
            out.trajectories.push(Trajectory {
                first_frame: f,
                points: vec![global],
            });
            out.of_point[global as usize] = id;
            next_live.push(Live {
                id,
                prev: None,
                last: pts[p],
                err2: 0.0,
                errors: 0,
            });
        }
        std::mem::swap(&mut live, &mut next_live);
        progress.advance(1);
    }
    progress.finish();
    report.trajectories = out.trajectories.len();
    report.prediction_scale_m = take_err2.sqrt();
    Ok((out, report))
}

/// The optimal assignment of trajectories to points over gated `edges` (trajectory, point,
/// squared distance); `None` for a trajectory left unmatched (cost `gate²`).
pub(super) fn assign(
    trajectories: usize,
    points: usize,
    edges: &[(u32, u32, f64)],
    gate: &[f64],
    report: &mut LinkReport,
) -> Vec<Option<usize>> {
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut result = vec![None; trajectories];
    if edges.is_empty() {
        return result;
    }
    // Union–find over trajectories (0..T) and points (T..T+P).
    let mut parent: Vec<usize> = (0..trajectories + points).collect();
    for &(t, p, _) in edges {
        let a = root(&mut parent, t as usize);
        let b = root(&mut parent, trajectories + p as usize);
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    // Group edges by component root (a trajectory index, the smallest in it).
    let mut by_root: Vec<(usize, u32, u32, f64)> = edges
        .iter()
        .map(|&(t, p, d2)| (root(&mut parent, t as usize), t, p, d2))
        .collect();
    by_root.sort_by_key(|a| (a.0, a.1, a.2));
    for comp in by_root.chunk_by(|a, b| a.0 == b.0) {
        let mut ts: Vec<u32> = comp.iter().map(|e| e.1).collect();
        ts.dedup();
        let mut ps: Vec<u32> = comp.iter().map(|e| e.2).collect();
        ps.sort_unstable();
        ps.dedup();
        if comp.len() == 1 {
            result[comp[0].1 as usize] = Some(comp[0].2 as usize);
            continue;
        }
        report.assignments_solved += 1;
        // Square matrix: rows = trajectories then one dummy row per point; columns =
        // points then one "unmatched" column per trajectory.
        let (nt, np) = (ts.len(), ps.len());
        let n = nt + np;
        let big = i64::MAX / (4 * n as i64 + 4);
        let mut m = Matrix::new(n, n, big);
        for (r, &t) in ts.iter().enumerate() {
            let g = gate.get(t as usize).copied().unwrap_or(0.0);
            m[(r, np + r)] = cost_um2(g * g);
        }
        for r in nt..n {
            for c in 0..n {
                // A point left to a dummy row starts a trajectory (free); dummy rows also
                // absorb the unused "unmatched" columns.
                m[(r, c)] = 0;
            }
        }
        for &(_, t, p, d2) in comp {
            let (Ok(r), Ok(c)) = (ts.binary_search(&t), ps.binary_search(&p)) else {
                continue;
            };
            m[(r, c)] = cost_um2(d2);
        }
        let (_, cols) = kuhn_munkres_min(&m);
        for (r, &t) in ts.iter().enumerate() {
            if let Some(&c) = cols.get(r) {
                if c < np {
                    result[t as usize] = Some(ps[c] as usize);
                }
            }
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::take::Provenance;

    fn cloud(frames: &[Vec<DVec3>], rate_hz: f64) -> PointCloudTake {
        let mut c = PointCloudTake::new(rate_hz);
        for f in frames {
            c.push_frame(f.iter().map(|p| (*p, Provenance::MEASURED_UNKNOWN, None)));
        }
        c
    }

    #[test]
    fn crossing_markers_keep_their_trajectories() {
        // Two markers pass each other 10 mm apart at 1 m/s, 100 Hz; points are listed in
        // an order that changes, so only the prediction can tell them apart.
        let frames: Vec<Vec<DVec3>> = (0..40)
            .map(|f| {
                let x = -0.2 + 0.01 * f as f64;
                let a = DVec3::new(x, 0.0, 1.0);
                let b = DVec3::new(-x, 0.01, 1.0);
                if f % 2 == 0 {
                    vec![a, b]
                } else {
                    vec![b, a]
                }
            })
            .collect();
        let c = cloud(&frames, 100.0);
        let (t, _) = link(&c, &LinkConfig::default()).expect("links");
        for tr in &t.trajectories {
            let ys: Vec<f64> = tr
                .points
                .iter()
                .map(|&i| c.positions_m[i as usize].y)
                .collect();
            assert!(ys.iter().all(|y| (*y - ys[0]).abs() < 1e-12), "jumped");
        }
        // They may end at the crossing (ambiguous) but never merge.
        assert!(t.trajectories.len() >= 2);
    }

    #[test]
    fn ambiguous_match_ends_the_trajectory_instead_of_guessing() {
        // One still marker, then two points equally near it.
        let mut frames = vec![vec![DVec3::ZERO]; 5];
        frames.push(vec![
            DVec3::new(0.002, 0.0, 0.0),
            DVec3::new(-0.002, 0.0, 0.0),
        ]);
        let c = cloud(&frames, 100.0);
        let (t, r) = link(&c, &LinkConfig::default()).expect("links");
        assert_eq!(r.ambiguous_ends, 1);
        assert_eq!(t.trajectories.len(), 3);
        assert_eq!(t.trajectories[0].len(), 5);
    }

    #[test]
    fn a_point_beyond_the_gate_starts_a_new_trajectory() {
        let frames: Vec<Vec<DVec3>> = (0..10)
            .map(|f| vec![DVec3::new(if f < 5 { 0.0 } else { 0.2 }, 0.0, 0.0)])
            .collect();
        let (t, _) = link(&cloud(&frames, 100.0), &LinkConfig::default()).expect("links");
        assert_eq!(t.trajectories.len(), 2);
        assert_eq!(t.trajectories[1].first_frame, 5);
    }

    #[test]
    fn progress_counts_every_frame_and_changes_nothing() {
        let frames: Vec<Vec<DVec3>> = (0..40)
            .map(|f| {
                let x = -0.2 + 0.01 * f as f64;
                vec![DVec3::new(x, 0.0, 1.0), DVec3::new(-x, 0.01, 1.0)]
            })
            .collect();
        let c = cloud(&frames, 100.0);
        let plain = link(&c, &LinkConfig::default()).expect("links");
        let p = crate::progress::CountingProgress::new();
        let counted = link_with_progress(&c, &LinkConfig::default(), &p).expect("links");
        assert_eq!(plain, counted);
        let s = p.stages();
        assert_eq!(s.len(), 1);
        assert_eq!(
            (s[0].stage.as_str(), s[0].unit.as_str()),
            ("link", "frames")
        );
        assert_eq!((s[0].done, s[0].total, s[0].finished), (40, 40, true));
    }

    #[test]
    fn adaptive_gates_follow_a_jittery_marker_the_fixed_gate_breaks() {
        // 240 Hz, a still marker with 3 mm jitter per axis: constant-velocity prediction
        // errors often exceed the fixed 8 mm gate; the marker's own scale widens it.
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let n = rand_distr::Normal::new(0.0, 0.003).expect("normal");
        let frames: Vec<Vec<DVec3>> = (0..480)
            .map(|_| {
                let e = DVec3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng));
                vec![DVec3::new(0.0, 0.0, 1.0) + e, DVec3::new(1.0, 0.0, 1.0)]
            })
            .collect();
        let c = cloud(&frames, 240.0);
        let (fixed, _) = link(&c, &LinkConfig::default()).expect("links");
        let adaptive = LinkConfig {
            gate_sigmas: 4.0,
            ambiguity_sigmas: 2.0,
            ..LinkConfig::default()
        };
        let (t, r) = link(&c, &adaptive).expect("links");
        assert!(
            fixed.trajectories.len() > 20,
            "{}",
            fixed.trajectories.len()
        );
        assert!(
            t.trajectories.len() <= 6,
            "{} trajectories",
            t.trajectories.len()
        );
        // The scale reported is the jitter's: CV prediction error RMS is √6 · √3 · 3 mm.
        assert!(r.prediction_scale_m > 0.005, "{}", r.prediction_scale_m);
    }

    #[test]
    fn twins_keep_their_trajectories() {
        // A marker reported twice, 0.2 mm apart: with coincident_m the two are not rivals.
        let frames: Vec<Vec<DVec3>> = (0..30)
            .map(|f| {
                let x = DVec3::new(0.002 * f as f64, 0.0, 1.0);
                vec![x, x + DVec3::new(0.0002, 0.0, 0.0)]
            })
            .collect();
        let c = cloud(&frames, 100.0);
        let (plain, _) = link(&c, &LinkConfig::default()).expect("links");
        assert!(plain.trajectories.len() > 2);
        let config = LinkConfig {
            coincident_m: 0.0005,
            ..LinkConfig::default()
        };
        let (t, r) = link(&c, &config).expect("links");
        assert_eq!(t.trajectories.len(), 2);
        assert_eq!(r.ambiguous_ends, 0);
    }

    #[test]
    fn optimal_assignment_beats_greedy() {
        // Predictions at 0 and 7 mm, points at 3 and −4 mm, gate 8 mm: nearest-first
        // would pair trajectory 0 with the point at 3 mm and leave trajectory 1 unmatched.
        let edges = vec![(0, 0, 9e-6), (0, 1, 16e-6), (1, 0, 16e-6)];
        let gate = vec![0.008, 0.008];
        let mut r = LinkReport::default();
        let a = assign(2, 2, &edges, &gate, &mut r);
        assert_eq!(a, vec![Some(1), Some(0)]);
        assert_eq!(r.assignments_solved, 1);
    }
}
