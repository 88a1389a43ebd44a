//! The unlabelled points of a take, frame by frame, structure-of-arrays.

use std::ops::Range;

use glam::DVec3;

use super::take::{MarkerTake, Provenance};
use crate::reconstruct::labelled::PointFrame;

/// Points of a take: frame `f` holds points `frame_start[f]..frame_start[f + 1]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloudTake {
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Frame number of the first frame.
    pub first_frame: u32,
    /// Offsets of each frame's points; length frames + 1.
    pub frame_start: Vec<u32>,
    /// Positions, metres, world.
    pub positions_m: Vec<DVec3>,
    /// Provenance of each point (always measured here).
    pub provenance: Vec<Provenance>,
    /// Labels the points carried in the source (seed labels), `None` for anonymous points.
    pub labels: Vec<Option<u32>>,
}

impl PointCloudTake {
    /// An empty take.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            frame_start: vec![0],
            ..Self::default()
        }
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.frame_start.len().saturating_sub(1)
    }

    /// Number of points in all frames.
    pub fn len(&self) -> usize {
        self.positions_m.len()
    }

    /// Whether there are no points.
    pub fn is_empty(&self) -> bool {
        self.positions_m.is_empty()
    }

    /// Point indices of frame `f` (empty out of range).
    pub fn frame(&self, f: usize) -> Range<usize> {
        match (self.frame_start.get(f), self.frame_start.get(f + 1)) {
            (Some(&a), Some(&b)) => a as usize..b as usize,
            _ => 0..0,
        }
    }

    /// Appends a frame of points.
    pub fn push_frame(
        &mut self,
        points: impl IntoIterator<Item = (DVec3, Provenance, Option<u32>)>,
    ) {
        if self.frame_start.is_empty() {
            self.frame_start.push(0);
        }
        for (p, prov, label) in points {
            self.positions_m.push(p);
            self.provenance.push(prov);
            self.labels.push(label);
        }
        self.frame_start.push(self.positions_m.len() as u32);
    }

    /// Appends a reconstructed frame, keeping its labels (none in unlabelled mode) and
    /// each point's cameras and mean residual.
    pub fn push_point_frame(&mut self, frame: &PointFrame) {
        let points: Vec<_> = (0..frame.len())
            .map(|i| {
                let (cams, _) = frame.observations(i);
                let mask = cams
                    .iter()
                    .filter(|&&c| c < 64)
                    .fold(0_u64, |m, &c| m | (1 << c));
                let prov = Provenance::Measured {
                    cameras: cams.len() as u16,
                    camera_mask: mask,
                    residual_px: frame.mean_residual_px(i).map(|r| r as f32),
                    residual_m: frame.residual_3d_m.get(i).copied(),
                };
                let label = frame.labels.get(i).copied().flatten();
                (frame.positions_m[i], prov, label)
            })
            .collect();
        self.push_frame(points);
    }

    /// From reconstructed frames (in frame order).
    pub fn from_point_frames(frames: &[PointFrame], rate_hz: f64) -> Self {
        let mut out = Self::new(rate_hz);
        out.first_frame = frames.first().map_or(0, |f| f.frame);
        for f in frames {
            out.push_point_frame(f);
        }
        out
    }

    /// The present samples of a labelled take as points; samples of frames before
    /// `labelled_until` keep their marker index as label, later ones are anonymous. Within
    /// a frame points are in marker order.
    pub fn from_marker_take(take: &MarkerTake, labelled_until: usize) -> Self {
        let mut out = Self::new(take.rate_hz);
        out.first_frame = take.first_frame;
        for f in 0..take.frames {
            let pts: Vec<_> = (0..take.markers())
                .filter_map(|m| {
                    take.position(m, f).map(|p| {
                        let label = (f < labelled_until).then_some(m as u32);
                        (p, take.provenance(m, f), label)
                    })
                })
                .collect();
            out.push_frame(pts);
        }
        out
    }
}

/// The labelled points of reconstructed frames as a take: point labels index `names`;
/// unlabelled points and labels beyond `names` are dropped, and a label seen twice in a
/// frame keeps its first point.
pub fn labelled_take(frames: &[PointFrame], names: Vec<String>, rate_hz: f64) -> MarkerTake {
    let mut take = MarkerTake::new(names, frames.len(), rate_hz);
    take.first_frame = frames.first().map_or(0, |f| f.frame);
    let cloud = PointCloudTake::from_point_frames(frames, rate_hz);
    for f in 0..cloud.frames() {
        for i in cloud.frame(f) {
            if let Some(l) = cloud.labels[i] {
                let l = l as usize;
                if take.position(l, f).is_none() {
                    take.set(l, f, cloud.positions_m[i], cloud.provenance[i]);
                }
            }
        }
    }
    take
}

/// Every point of reconstructed frames as a take, nothing dropped: a labelled point goes to
/// its marker in `names`; an unlabelled point (and a label's second point in a frame, or a
/// label beyond `names`) goes to an anonymous slot `*0`, `*1`, … — the k-th such point of a
/// frame to slot `*k`, so slots are not trajectories (tracking makes those). Frames are
/// indexed from the first frame's number; a frame number that is missing is an empty frame.
pub fn take_from_point_frames(
    frames: &[PointFrame],
    names: Vec<String>,
    rate_hz: f64,
) -> MarkerTake {
    let first = frames.iter().map(|f| f.frame).min().unwrap_or(0);
    let count = frames
        .iter()
        .map(|f| (f.frame - first) as usize + 1)
        .max()
        .unwrap_or(0);
    let named = names.len();
    let mut take = MarkerTake::new(names, count, rate_hz);
    take.first_frame = first;
    let mut slots = 0usize;
    for frame in frames {
        let f = (frame.frame - first) as usize;
        let mut cloud = PointCloudTake::new(rate_hz);
        cloud.push_point_frame(frame);
        let mut k = 0usize;
        for i in cloud.frame(0) {
            let (p, prov) = (cloud.positions_m[i], cloud.provenance[i]);
            let slot = match cloud.labels[i] {
                Some(l) if (l as usize) < named && take.position(l as usize, f).is_none() => {
                    l as usize
                }
                _ => {
                    while slots <= k {
                        take.push_marker(format!("*{slots}"));
                        slots += 1;
                    }
                    k += 1;
                    named + k - 1
                }
            };
            take.set(slot, f, p, prov);
        }
    }
    take
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marker_take_becomes_points_with_labels_only_before_the_cut() {
        let mut t = MarkerTake::new(vec!["A".into(), "B".into()], 3, 100.0);
        for f in 0..3 {
            t.set(0, f, DVec3::X * f as f64, Provenance::MEASURED_UNKNOWN);
        }
        t.set(1, 2, DVec3::Y, Provenance::MEASURED_UNKNOWN);
        let c = PointCloudTake::from_marker_take(&t, 1);
        assert_eq!(c.frames(), 3);
        assert_eq!(c.frame(2), 2..4);
        assert_eq!(c.labels, vec![Some(0), None, None, None]);
        assert_eq!(c.frame(7), 0..0);
    }
}
