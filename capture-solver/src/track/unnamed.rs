//! Trajectories a labeller could not name, kept as `*N` markers.
//!
//! A studio keeps every sample of a take: what the labeller leaves unnamed (ghosts, a
//! marker the model does not know, a stretch too short to decide) stays in the take as an
//! anonymous trajectory `*N`, as Vicon Nexus and QTM show unlabelled trajectories, for
//! manual labelling later. Each trajectory's unnamed points form one `*N` (a trajectory has
//! at most one point per frame, so they never collide); numbering continues after the
//! largest `*N` the take already has, in trajectory order, so it is deterministic.

use serde::Serialize;

use super::cloud::PointCloudTake;
use super::link::Trajectories;
use super::take::MarkerTake;

/// What [`keep_unnamed`] added.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct UnnamedReport {
    /// Anonymous trajectories added (`*N` markers).
    pub trajectories: usize,
    /// Samples they hold.
    pub samples: usize,
}

/// Whether a name is an anonymous trajectory's (`*` followed by digits).
pub fn is_unnamed(name: &str) -> bool {
    name.strip_prefix('*')
        .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
}

/// Appends to `take` one `*N` marker per trajectory of `tracks` holding points that
/// `point_labels` leaves `None` (indices into `cloud`); `take` covers the cloud's frames.
pub fn keep_unnamed(
    cloud: &PointCloudTake,
    tracks: &Trajectories,
    point_labels: &[Option<u32>],
    take: &mut MarkerTake,
) -> UnnamedReport {
    let mut next = take
        .names
        .iter()
        .filter(|n| is_unnamed(n))
        .filter_map(|n| n[1..].parse::<usize>().ok())
        .max()
        .map_or(0, |n| n + 1);
    let mut report = UnnamedReport::default();
    for t in &tracks.trajectories {
        let unnamed: Vec<(usize, usize)> = t
            .points
            .iter()
            .enumerate()
            .filter(|&(_, &p)| point_labels.get(p as usize).copied().flatten().is_none())
            .map(|(i, &p)| (t.first_frame + i, p as usize))
            .collect();
        if unnamed.is_empty() {
            continue;
        }
        let m = take.push_marker(format!("*{next}"));
        next += 1;
        report.trajectories += 1;
        for (f, p) in unnamed {
            if let (Some(x), Some(prov)) = (cloud.positions_m.get(p), cloud.provenance.get(p)) {
                take.set(m, f, *x, *prov);
                report.samples += 1;
            }
        }
    }
    report
}

/// Removes every `*N` marker from a take; returns how many samples they held.
pub fn drop_unnamed(take: &mut MarkerTake) -> usize {
    let mut dropped = 0;
    take.retain_markers(|name, samples| {
        let unnamed = is_unnamed(name);
        if unnamed {
            dropped += samples.iter().flatten().count();
        }
        !unnamed
    });
    dropped
}

#[cfg(test)]
mod tests {
    use glam::DVec3;

    use super::*;
    use crate::track::link::{link, LinkConfig};
    use crate::track::take::Provenance;

    #[test]
    fn unnamed_points_become_star_markers_and_nothing_is_lost() {
        // Two markers moving apart; only marker 0 is named by the "labeller".
        let mut cloud = PointCloudTake::new(100.0);
        for f in 0..10 {
            let x = f as f64 * 0.001;
            cloud.push_frame([
                (DVec3::new(x, 0.0, 1.0), Provenance::MEASURED_UNKNOWN, None),
                (DVec3::new(x, 0.5, 1.0), Provenance::MEASURED_UNKNOWN, None),
            ]);
        }
        let (tracks, _) = link(&cloud, &LinkConfig::default()).expect("links");
        let labels: Vec<Option<u32>> = (0..cloud.len())
            .map(|i| (i % 2 == 0).then_some(0))
            .collect();
        let mut take = MarkerTake::new(vec!["A".into(), "*4".into()], 10, 100.0);
        for f in 0..10 {
            take.set(0, f, cloud.positions_m[2 * f], Provenance::MEASURED_UNKNOWN);
        }
        let r = keep_unnamed(&cloud, &tracks, &labels, &mut take);
        assert_eq!(
            r,
            UnnamedReport {
                trajectories: 1,
                samples: 10
            }
        );
        assert_eq!(take.names, ["A", "*4", "*5"]);
        assert_eq!(take.present(), cloud.len());
        assert_eq!(take.position(2, 3), Some(cloud.positions_m[7]));
        assert_eq!(drop_unnamed(&mut take), 10);
        assert_eq!(take.names, ["A"]);
    }

    #[test]
    fn only_star_digits_are_unnamed() {
        assert!(is_unnamed("*0") && is_unnamed("*12"));
        assert!(!is_unnamed("*") && !is_unnamed("LASI") && !is_unnamed("*a1"));
    }
}
