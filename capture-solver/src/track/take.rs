//! A labelled marker take: per marker, per frame, a sample with its provenance.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::TrackError;

/// How a filled sample was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FillMethod {
    /// Cubic spline through the measured samples around the gap.
    Spline,
    /// A donor marker's motion plus an offset interpolated across the gap.
    Pattern,
    /// The rigid motion of three or more markers on the same segment.
    RigidBody,
    /// Forward kinematics of a fitted skeleton.
    Skeleton,
    /// Low-rank (principal-component) reconstruction from the other markers of the set.
    Pca,
    /// Filled before the take reached us, by an unknown method (C3D residual 0).
    Imported,
}

impl FillMethod {
    /// Every method this module runs, in the slot order of
    /// [`FillReport`](super::fill::FillReport) counts.
    pub const ALL: [Self; 5] = [
        Self::RigidBody,
        Self::Pattern,
        Self::Spline,
        Self::Skeleton,
        Self::Pca,
    ];

    /// Short name (`spline`, `pattern`, `rigid_body`, `skeleton`, `pca`, `imported`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Spline => "spline",
            Self::Pattern => "pattern",
            Self::RigidBody => "rigid_body",
            Self::Skeleton => "skeleton",
            Self::Pca => "pca",
            Self::Imported => "imported",
        }
    }
}

/// Where a sample came from.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Provenance {
    /// No sample.
    #[default]
    Missing,
    /// Reconstructed from cameras.
    Measured {
        /// Cameras that saw it (0 when the source does not say).
        cameras: u16,
        /// Bit `c` set when take camera `c` (< 64) saw it.
        camera_mask: u64,
        /// Mean reprojection residual, pixels, when known.
        residual_px: Option<f32>,
        /// 3D residual (as C3D stores it), metres, when known.
        residual_m: Option<f32>,
    },
    /// Made by a gap fill.
    Filled(FillMethod),
}

impl Provenance {
    /// A measured sample whose cameras are unknown (e.g. read from TRC).
    pub const MEASURED_UNKNOWN: Self = Self::Measured {
        cameras: 0,
        camera_mask: 0,
        residual_px: None,
        residual_m: None,
    };

    /// Whether the sample is measured.
    pub fn is_measured(self) -> bool {
        matches!(self, Self::Measured { .. })
    }

    /// The fill method, for a filled sample.
    pub fn fill_method(self) -> Option<FillMethod> {
        match self {
            Self::Filled(m) => Some(m),
            _ => None,
        }
    }
}

/// Named marker trajectories over a run of frames, structure-of-arrays, marker-major:
/// sample `(marker m, frame f)` is at index `m * frames + f` of both arrays.
///
/// Invariant: `positions_m[i].is_some()` exactly when `provenance[i]` is not
/// [`Provenance::Missing`]; the setters keep it. A filled sample may carry the fill's
/// estimated error ([`MarkerTake::fill_error_m`]); every other setter clears it.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerTake {
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Frame number of the first frame (as the source numbers frames).
    pub first_frame: u32,
    /// Frames.
    pub frames: usize,
    /// Marker names.
    pub names: Vec<String>,
    /// Positions, metres, world.
    positions_m: Vec<Option<DVec3>>,
    /// Provenance of each sample.
    provenance: Vec<Provenance>,
    /// Estimated RMS error of each filled sample's fill, metres, when known.
    fill_error_m: Vec<Option<f32>>,
}

impl MarkerTake {
    /// A take with every sample missing.
    pub fn new(names: Vec<String>, frames: usize, rate_hz: f64) -> Self {
        let n = names.len() * frames;
        Self {
            rate_hz,
            first_frame: 0,
            frames,
            names,
            positions_m: vec![None; n],
            provenance: vec![Provenance::Missing; n],
            fill_error_m: vec![None; n],
        }
    }

    /// From frame-major positions (`frames × markers`, as TRC and C3D store them), every
    /// present sample measured with unknown cameras.
    pub fn from_frame_major(
        names: Vec<String>,
        rate_hz: f64,
        positions_m: &[Option<DVec3>],
    ) -> Result<Self, TrackError> {
        let markers = names.len();
        if markers == 0 || positions_m.len() % markers != 0 {
            return Err(TrackError::Mismatch {
                what: format!(
                    "{} samples are not a whole number of frames of {markers} markers",
                    positions_m.len()
                ),
            });
        }
        let frames = positions_m.len() / markers;
        let mut t = Self::new(names, frames, rate_hz);
        for (i, p) in positions_m.iter().enumerate() {
            if let Some(p) = p {
                t.set(i % markers, i / markers, *p, Provenance::MEASURED_UNKNOWN);
            }
        }
        Ok(t)
    }

    /// Frame-major positions (`frames × markers`), for writers.
    pub fn to_frame_major(&self) -> Vec<Option<DVec3>> {
        let m = self.markers();
        let mut out = vec![None; self.frames * m];
        for marker in 0..m {
            for f in 0..self.frames {
                out[f * m + marker] = self.position(marker, f);
            }
        }
        out
    }

    /// Appends a marker with every sample missing; returns its index.
    pub fn push_marker(&mut self, name: String) -> usize {
        self.names.push(name);
        self.positions_m
            .resize(self.names.len() * self.frames, None);
        self.provenance
            .resize(self.names.len() * self.frames, Provenance::Missing);
        self.fill_error_m
            .resize(self.names.len() * self.frames, None);
        self.names.len() - 1
    }

    /// Appends marker `m` of `other` (a take over the same frames) with its samples and
    /// their provenance; returns its index here.
    pub fn push_marker_from(&mut self, other: &Self, m: usize) -> usize {
        let k = self.push_marker(other.names.get(m).cloned().unwrap_or_default());
        for f in 0..self.frames.min(other.frames) {
            if let Some(p) = other.position(m, f) {
                self.set(k, f, p, other.provenance(m, f));
                self.set_fill_error_m(k, f, other.fill_error_m(m, f));
            }
        }
        k
    }

    /// Number of present (measured or filled) samples.
    pub fn present(&self) -> usize {
        self.positions_m.iter().filter(|p| p.is_some()).count()
    }

    /// Frames `first..first + count` (clamped) as a take of their own, numbered from
    /// `first_frame + first`.
    pub fn frames_range(&self, first: usize, count: usize) -> Self {
        let first = first.min(self.frames);
        let count = count.min(self.frames - first);
        let mut out = Self::new(self.names.clone(), count, self.rate_hz);
        out.first_frame = self.first_frame + first as u32;
        for m in 0..self.markers() {
            let (src, dst) = (m * self.frames + first, m * count);
            out.positions_m[dst..dst + count].copy_from_slice(&self.positions_m[src..src + count]);
            out.provenance[dst..dst + count].copy_from_slice(&self.provenance[src..src + count]);
            out.fill_error_m[dst..dst + count]
                .copy_from_slice(&self.fill_error_m[src..src + count]);
        }
        out
    }

    /// Keeps the markers for which `keep(name, trajectory)` is true (in their order) and
    /// removes the others with their samples; returns how many were removed.
    pub fn retain_markers(
        &mut self,
        mut keep: impl FnMut(&str, &[Option<DVec3>]) -> bool,
    ) -> usize {
        let n = self.frames;
        let mut kept = 0;
        let before = self.markers();
        for m in 0..before {
            let range = m * n..(m + 1) * n;
            if !keep(&self.names[m], &self.positions_m[range.clone()]) {
                continue;
            }
            if kept != m {
                self.names.swap(kept, m);
                self.positions_m.copy_within(range.clone(), kept * n);
                self.provenance.copy_within(range.clone(), kept * n);
                self.fill_error_m.copy_within(range, kept * n);
            }
            kept += 1;
        }
        self.names.truncate(kept);
        self.positions_m.truncate(kept * n);
        self.provenance.truncate(kept * n);
        self.fill_error_m.truncate(kept * n);
        before - kept
    }

    /// Runs of consecutive frames as one take, in one pass (names: the union, in order of
    /// first appearance; rate and first frame of the first run). `None` for no runs. The
    /// caller checks that the runs follow each other.
    pub fn concat(runs: &[Self]) -> Option<Self> {
        let first = runs.first()?;
        let mut names: Vec<String> = Vec::new();
        let mut index = std::collections::HashMap::new();
        for run in runs {
            for n in &run.names {
                if !index.contains_key(n.as_str()) {
                    index.insert(n.as_str(), names.len());
                    names.push(n.clone());
                }
            }
        }
        let frames = runs.iter().map(|r| r.frames).sum();
        let mut out = Self::new(names, frames, first.rate_hz);
        out.first_frame = first.first_frame;
        let mut offset = 0;
        for run in runs {
            for (m, n) in run.names.iter().enumerate() {
                let Some(&k) = index.get(n.as_str()) else {
                    continue;
                };
                let (src, dst) = (m * run.frames, k * frames + offset);
                out.positions_m[dst..dst + run.frames]
                    .copy_from_slice(&run.positions_m[src..src + run.frames]);
                out.provenance[dst..dst + run.frames]
                    .copy_from_slice(&run.provenance[src..src + run.frames]);
                out.fill_error_m[dst..dst + run.frames]
                    .copy_from_slice(&run.fill_error_m[src..src + run.frames]);
            }
            offset += run.frames;
        }
        Some(out)
    }

    /// This take followed by the frames of `next` (its frames come after this take's;
    /// names are the union, in order of first appearance).
    pub fn appended(&self, next: &Self) -> Self {
        let mut names = self.names.clone();
        for n in &next.names {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
        let mut out = Self::new(names, self.frames + next.frames, self.rate_hz);
        out.first_frame = self.first_frame;
        for (part, offset) in [(self, 0), (next, self.frames)] {
            for m in 0..part.markers() {
                let Some(k) = out.marker(&part.names[m]) else {
                    continue;
                };
                for f in 0..part.frames {
                    if let Some(p) = part.position(m, f) {
                        out.set(k, offset + f, p, part.provenance(m, f));
                        out.set_fill_error_m(k, offset + f, part.fill_error_m(m, f));
                    }
                }
            }
        }
        out
    }

    /// Number of markers.
    pub fn markers(&self) -> usize {
        self.names.len()
    }

    /// Index of the marker called `name`.
    pub fn marker(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    fn index(&self, marker: usize, frame: usize) -> Option<usize> {
        (marker < self.names.len() && frame < self.frames).then(|| marker * self.frames + frame)
    }

    /// Position of a sample; `None` when missing or out of range.
    pub fn position(&self, marker: usize, frame: usize) -> Option<DVec3> {
        self.index(marker, frame)
            .and_then(|i| self.positions_m.get(i).copied().flatten())
    }

    /// Provenance of a sample ([`Provenance::Missing`] out of range).
    pub fn provenance(&self, marker: usize, frame: usize) -> Provenance {
        self.index(marker, frame)
            .and_then(|i| self.provenance.get(i).copied())
            .unwrap_or_default()
    }

    /// Positions of one marker over all frames.
    pub fn trajectory(&self, marker: usize) -> &[Option<DVec3>] {
        let a = (marker * self.frames).min(self.positions_m.len());
        let b = ((marker + 1) * self.frames).min(self.positions_m.len());
        &self.positions_m[a..b]
    }

    /// Provenance of one marker over all frames.
    pub fn trajectory_provenance(&self, marker: usize) -> &[Provenance] {
        let a = (marker * self.frames).min(self.provenance.len());
        let b = ((marker + 1) * self.frames).min(self.provenance.len());
        &self.provenance[a..b]
    }

    /// Sets a sample (ignored out of range). `Provenance::Missing` clears it. Any fill
    /// estimate of the sample is cleared.
    pub fn set(&mut self, marker: usize, frame: usize, p: DVec3, provenance: Provenance) {
        if let Some(i) = self.index(marker, frame) {
            if provenance == Provenance::Missing {
                self.positions_m[i] = None;
            } else {
                self.positions_m[i] = Some(p);
            }
            self.provenance[i] = provenance;
            self.fill_error_m[i] = None;
        }
    }

    /// Sets a filled sample with the estimated RMS error of its fill, metres.
    pub fn set_filled(
        &mut self,
        marker: usize,
        frame: usize,
        p: DVec3,
        method: FillMethod,
        estimated_error_m: Option<f64>,
    ) {
        self.set(marker, frame, p, Provenance::Filled(method));
        self.set_fill_error_m(marker, frame, estimated_error_m);
    }

    /// The estimated RMS error of a filled sample's fill, metres, when known.
    pub fn fill_error_m(&self, marker: usize, frame: usize) -> Option<f64> {
        self.index(marker, frame)
            .and_then(|i| self.fill_error_m.get(i).copied().flatten())
            .map(f64::from)
    }

    /// Sets the estimated error of a filled sample (ignored for any other sample).
    pub fn set_fill_error_m(&mut self, marker: usize, frame: usize, e: Option<f64>) {
        if let Some(i) = self.index(marker, frame) {
            if self.provenance[i].fill_method().is_some() {
                self.fill_error_m[i] = e.filter(|e| e.is_finite()).map(|e| e as f32);
            }
        }
    }

    /// Clears a sample.
    pub fn clear(&mut self, marker: usize, frame: usize) {
        if let Some(i) = self.index(marker, frame) {
            self.positions_m[i] = None;
            self.provenance[i] = Provenance::Missing;
            self.fill_error_m[i] = None;
        }
    }

    /// Counts of measured, filled (per method) and missing samples.
    pub fn counts(&self) -> SampleCounts {
        let mut c = SampleCounts::default();
        for p in &self.provenance {
            match p {
                Provenance::Missing => c.missing += 1,
                Provenance::Measured { .. } => c.measured += 1,
                Provenance::Filled(m) => match m {
                    FillMethod::Spline => c.spline += 1,
                    FillMethod::Pattern => c.pattern += 1,
                    FillMethod::RigidBody => c.rigid_body += 1,
                    FillMethod::Skeleton => c.skeleton += 1,
                    FillMethod::Pca => c.pca += 1,
                    FillMethod::Imported => c.imported += 1,
                },
            }
        }
        c
    }

    /// Gaps of one marker: maximal runs of missing frames `(first, len)`, with whether a
    /// present sample bounds them before and after.
    pub fn gaps(&self, marker: usize) -> Vec<Gap> {
        let t = self.trajectory(marker);
        let mut out = Vec::new();
        let mut f = 0;
        while f < t.len() {
            if t[f].is_some() {
                f += 1;
                continue;
            }
            let start = f;
            while f < t.len() && t[f].is_none() {
                f += 1;
            }
            out.push(Gap {
                marker,
                first: start,
                len: f - start,
                bounded_before: start > 0,
                bounded_after: f < t.len(),
            });
        }
        out
    }
}

/// A run of missing frames of one marker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Gap {
    /// Marker index.
    pub marker: usize,
    /// First missing frame.
    pub first: usize,
    /// Missing frames.
    pub len: usize,
    /// A present sample precedes it.
    pub bounded_before: bool,
    /// A present sample follows it.
    pub bounded_after: bool,
}

/// Sample counts of a take.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SampleCounts {
    /// Measured samples.
    pub measured: usize,
    /// Spline-filled samples.
    pub spline: usize,
    /// Pattern-filled samples.
    pub pattern: usize,
    /// Rigid-body-filled samples.
    pub rigid_body: usize,
    /// Skeleton-filled samples.
    pub skeleton: usize,
    /// PCA-filled samples.
    pub pca: usize,
    /// Samples filled before import.
    pub imported: usize,
    /// Missing samples.
    pub missing: usize,
}

impl std::ops::AddAssign for SampleCounts {
    /// Counts of two runs of frames together.
    fn add_assign(&mut self, o: Self) {
        self.measured += o.measured;
        self.spline += o.spline;
        self.pattern += o.pattern;
        self.rigid_body += o.rigid_body;
        self.skeleton += o.skeleton;
        self.pca += o.pca;
        self.imported += o.imported;
        self.missing += o.missing;
    }
}

impl SampleCounts {
    /// Filled samples of every method.
    pub fn filled(&self) -> usize {
        self.spline + self.pattern + self.rigid_body + self.skeleton + self.pca + self.imported
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retained_markers_keep_their_samples_and_order() {
        let mut t = MarkerTake::new(
            vec!["a".into(), "b".into(), "c".into(), "d".into()],
            3,
            100.0,
        );
        for m in 0..4 {
            for f in 0..3 {
                if (m + f) % 2 == 0 {
                    t.set(
                        m,
                        f,
                        DVec3::splat((10 * m + f) as f64),
                        Provenance::Filled(FillMethod::Spline),
                    );
                    t.set_fill_error_m(m, f, Some(0.001 * m as f64));
                }
            }
        }
        let mut kept = t.clone();
        assert_eq!(kept.retain_markers(|n, _| n == "b" || n == "d"), 2);
        let mut expected = MarkerTake::new(Vec::new(), 3, 100.0);
        expected.push_marker_from(&t, 1);
        expected.push_marker_from(&t, 3);
        assert_eq!(kept, expected);
        assert_eq!(kept.names, ["b", "d"]);
        assert_eq!(kept.position(1, 1), Some(DVec3::splat(31.0)));
        assert_eq!(kept.retain_markers(|_, _| false), 2);
        assert_eq!((kept.markers(), kept.present()), (0, 0));
    }

    #[test]
    fn setters_keep_position_and_provenance_in_step() {
        let mut t = MarkerTake::new(vec!["A".into(), "B".into()], 4, 100.0);
        t.set(1, 2, DVec3::X, Provenance::MEASURED_UNKNOWN);
        assert_eq!(t.position(1, 2), Some(DVec3::X));
        t.set(1, 2, DVec3::Y, Provenance::Missing);
        assert_eq!(t.position(1, 2), None);
        t.set(0, 9, DVec3::X, Provenance::MEASURED_UNKNOWN);
        assert_eq!(t.counts().missing, 8);
    }

    #[test]
    fn frame_major_round_trips_and_gaps_are_found() {
        let names = vec!["A".into(), "B".into()];
        let p = |x: f64| Some(DVec3::splat(x));
        let fm = vec![p(0.0), None, None, p(1.0), None, p(2.0), p(3.0), None];
        let t = MarkerTake::from_frame_major(names, 50.0, &fm).expect("whole frames");
        assert_eq!(t.frames, 4);
        assert_eq!(t.to_frame_major(), fm);
        let g = t.gaps(0);
        assert_eq!(g.len(), 1);
        assert_eq!((g[0].first, g[0].len), (1, 2));
        assert!(g[0].bounded_before && g[0].bounded_after);
        let g = t.gaps(1);
        assert_eq!(g.len(), 2);
        assert!(!g[0].bounded_before && g[1].first == 3 && !g[1].bounded_after);
    }

    #[test]
    fn ragged_frame_major_input_is_an_error() {
        let r = MarkerTake::from_frame_major(vec!["A".into(), "B".into()], 50.0, &[None; 3]);
        assert!(r.is_err());
    }
}
