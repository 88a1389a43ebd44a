//! Trajectories: linking points frame to frame.
//!
//! Each live trajectory predicts its next position with constant velocity,
//! `x̂(f) = 2 x(f−1) − x(f−2)` (the last position when it has one point), and may take a
//! point within its gate: `max(min_gate_m, max_accel_m_s2 · Δt²)` around a
//! constant-velocity prediction (the largest acceleration that prediction can miss),
//! `max_speed_m_s · Δt` around a one-point trajectory's position. Points and trajectories
//! are then assigned by minimising
//!
//! ```text
//!   Σ over matched (t, p) |x̂_t − x_p|²  +  Σ over unmatched t  gate_t²
//! ```
//!
//! exactly (Kuhn–Munkres on each connected component of the gated bipartite graph; most
//! components are one trajectory and one point). A match is *ambiguous* when another
//! point was within `ambiguity_m` of the same distance to the prediction, or another
//! trajectory predicted the point about as well; then the trajectory ends and the point
//! starts a new one, so a trajectory never jumps between markers where it cannot tell
//! them apart. Unmatched points start trajectories; unmatched trajectories end.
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
    /// A second candidate this close to the best makes the match ambiguous, metres.
    pub ambiguity_m: f64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            min_gate_m: 0.008,
            max_accel_m_s2: 500.0,
            max_speed_m_s: 10.0,
            ambiguity_m: 0.002,
        }
    }
}

impl LinkConfig {
    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), TrackError> {
        positive("min_gate_m", self.min_gate_m)?;
        positive("max_accel_m_s2", self.max_accel_m_s2)?;
        positive("max_speed_m_s", self.max_speed_m_s)?;
        if !(self.ambiguity_m.is_finite() && self.ambiguity_m >= 0.0) {
            return Err(TrackError::Config {
                field: "ambiguity_m",
                what: format!("must be ≥ 0, got {}", self.ambiguity_m),
            });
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkReport {
    /// Trajectories made.
    pub trajectories: usize,
    /// Trajectories ended because a match was ambiguous.
    pub ambiguous_ends: usize,
    /// Components solved by Kuhn–Munkres (more than one trajectory or point).
    pub assignments_solved: usize,
}

struct Live {
    id: u32,
    prev: Option<DVec3>,
    last: DVec3,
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
    for f in 0..cloud.frames() {
        let range = cloud.frame(f);
        let pts = &cloud.positions_m[range.clone()];
        let (pred, gate): (Vec<DVec3>, Vec<f64>) = live
            .iter()
            .map(|l| match l.prev {
                Some(p) => (2.0 * l.last - p, accel_gate),
                None => (l.last, speed_gate),
            })
            .unzip();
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
        for (t, l) in live.iter().enumerate() {
            let Some(p) = assignment[t] else { continue };
            let d = pred[t].distance(pts[p]);
            // Another point nearly as close to this prediction, or another trajectory
            // that predicted this point nearly as well.
            let rival = edges.iter().any(|&(et, ep, d2)| {
                ((et as usize == t) != (ep as usize == p)) && d2.sqrt() < d + config.ambiguity_m
            });
            if rival {
                report.ambiguous_ends += 1;
                continue;
            }
            point_taken[p] = true;
            let global = (range.start + p) as u32;
            out.trajectories[l.id as usize].points.push(global);
            out.of_point[global as usize] = l.id;
            next_live.push(Live {
                id: l.id,
                prev: Some(l.last),
                last: pts[p],
            });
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
            });
        }
        std::mem::swap(&mut live, &mut next_live);
        progress.advance(1);
    }
    progress.finish();
    report.trajectories = out.trajectories.len();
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
