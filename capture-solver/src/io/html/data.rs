//! The page's inputs that are summaries of large files, filled row by row by the CLI.

use std::collections::BTreeMap;

use glam::DVec3;

use super::{
    MAX_FRAME, MAX_PLOT_BUCKETS, RESIDUAL_BINS, RESIDUAL_BIN_PX, SIGMA_BINS, SIGMA_BIN_MM,
    VIEW_FRAMES,
};

/// A streaming summary of `points.csv`: points per frame, per-camera contributions and
/// residual histograms, σ histogram and σ per label. Memory is O(frames × cameras).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointsSummary {
    /// Camera names, in first-seen order.
    pub cameras: Vec<String>,
    /// Points per frame (index = frame number).
    pub points_per_frame: Vec<u32>,
    /// Points each camera contributed to, per frame: `[camera][frame]`.
    pub camera_points: Vec<Vec<u32>>,
    /// Residual histogram per camera, bins of [`RESIDUAL_BIN_PX`]: `[camera][bin]`.
    pub residual_hist: Vec<Vec<u64>>,
    /// Histogram of σ, bins of [`SIGMA_BIN_MM`].
    pub sigma_hist: Vec<u64>,
    /// Sum and count of σ (mm) per label (labelled points only).
    pub sigma_by_label: BTreeMap<String, (f64, u64)>,
    /// Rows taken.
    pub rows: u64,
    /// Rows rejected (frame beyond [`MAX_FRAME`]).
    pub rejected: u64,
}

impl PointsSummary {
    /// An empty summary.
    pub fn new() -> Self {
        Self {
            sigma_hist: vec![0; SIGMA_BINS],
            ..Self::default()
        }
    }

    /// Adds one point: its frame, label (empty when unlabelled), σ (mm), and the cameras
    /// that saw it with their residuals (px; `None` when unknown), pairwise.
    pub fn add(
        &mut self,
        frame: usize,
        label: &str,
        sigma_mm: Option<f64>,
        cameras: &[&str],
        residuals_px: &[Option<f64>],
    ) {
        if frame > MAX_FRAME {
            self.rejected += 1;
            return;
        }
        self.rows += 1;
        if self.points_per_frame.len() <= frame {
            self.points_per_frame.resize(frame + 1, 0);
        }
        self.points_per_frame[frame] += 1;
        if let Some(s) = sigma_mm.filter(|s| s.is_finite() && *s >= 0.0) {
            let bin = ((s / SIGMA_BIN_MM) as usize).min(SIGMA_BINS - 1);
            self.sigma_hist[bin] += 1;
            if !label.is_empty() {
                let e = self.sigma_by_label.entry(label.to_owned()).or_default();
                e.0 += s;
                e.1 += 1;
            }
        }
        for (i, name) in cameras.iter().enumerate() {
            let c = if let Some(c) = self.cameras.iter().position(|n| n == name) {
                c
            } else {
                self.cameras.push((*name).to_owned());
                self.camera_points.push(Vec::new());
                self.residual_hist.push(vec![0; RESIDUAL_BINS]);
                self.cameras.len() - 1
            };
            let per_frame = &mut self.camera_points[c];
            if per_frame.len() <= frame {
                per_frame.resize(frame + 1, 0);
            }
            per_frame[frame] += 1;
            if let Some(r) = residuals_px
                .get(i)
                .copied()
                .flatten()
                .filter(|r| r.is_finite() && *r >= 0.0)
            {
                let bin = ((r / RESIDUAL_BIN_PX) as usize).min(RESIDUAL_BINS - 1);
                self.residual_hist[c][bin] += 1;
            }
        }
    }
}

/// A line plot's series reduced as it is read: each run of `per` consecutive rows keeps
/// its minimum and its maximum (in row order), so spikes survive and a series of any length
/// takes at most 2 × `buckets` points. Polylines break at a run with no finite value. With
/// the row count given up front the runs are those of a reduction over the whole series.
#[derive(Debug, Clone, PartialEq)]
pub struct Decimator {
    per: usize,
    rows: usize,
    lo: Option<(usize, f64, f64)>,
    hi: Option<(usize, f64, f64)>,
    lines: Vec<Vec<(f64, f64)>>,
    current: Vec<(f64, f64)>,
}

/// A reduced series: polylines of `(x, y)` and whether rows were merged.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Decimated {
    /// Polylines, in row order.
    pub lines: Vec<Vec<(f64, f64)>>,
    /// Whether runs of more than one row were reduced.
    pub decimated: bool,
}

impl Decimator {
    /// For a series of `rows` rows reduced to at most `buckets` runs (every row kept when
    /// there are at most two per run).
    pub fn new(rows: usize, buckets: usize) -> Self {
        let per = if rows <= 2 * buckets {
            1
        } else {
            rows.div_ceil(buckets.max(1))
        };
        Self {
            per,
            rows: 0,
            lo: None,
            hi: None,
            lines: Vec::new(),
            current: Vec::new(),
        }
    }

    /// The next row: its x and its value (`None` or non-finite: no value).
    pub fn push(&mut self, x: f64, y: Option<f64>) {
        if let Some(v) = y.filter(|v| v.is_finite()) {
            let i = self.rows;
            if self.lo.is_none_or(|(_, _, l)| v < l) {
                self.lo = Some((i, x, v));
            }
            if self.hi.is_none_or(|(_, _, h)| v > h) {
                self.hi = Some((i, x, v));
            }
        }
        self.rows += 1;
        if self.rows % self.per == 0 {
            self.close_run();
        }
    }

    fn close_run(&mut self) {
        match (self.lo.take(), self.hi.take()) {
            (Some(a), Some(b)) if a.0 == b.0 => self.current.push((a.1, a.2)),
            (Some(a), Some(b)) => {
                let (p, q) = if a.0 < b.0 { (a, b) } else { (b, a) };
                self.current.push((p.1, p.2));
                self.current.push((q.1, q.2));
            }
            _ => {
                if !self.current.is_empty() {
                    self.lines.push(std::mem::take(&mut self.current));
                }
            }
        }
    }

    /// The reduced series.
    pub fn finish(mut self) -> Decimated {
        if self.rows % self.per != 0 {
            self.close_run();
        }
        if !self.current.is_empty() {
            self.lines.push(std::mem::take(&mut self.current));
        }
        Decimated {
            lines: self.lines,
            decimated: self.per > 1,
        }
    }
}

/// The first and last x a series was given (`None` before any row).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct XEnds(pub Option<(f64, f64)>);

impl XEnds {
    /// Notes the next row's x.
    pub fn push(&mut self, x: f64) {
        self.0 = Some(self.0.map_or((x, x), |(first, _)| (first, x)));
    }
}

/// One row of `ik_frames.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct IkFrame {
    /// Frame number.
    pub frame: u32,
    /// Marker RMS error, mm (`None` when the frame was not solved).
    pub rms_mm: Option<f64>,
    /// Largest marker error, mm.
    pub max_mm: Option<f64>,
    /// The marker with the largest error.
    pub worst_marker: Option<String>,
    /// Solver iterations.
    pub iterations: Option<u32>,
    /// Termination reason (`cost_tolerance`, `max_iterations`, …).
    pub termination: String,
}

/// Frames stopped at the iteration cap that the page lists by number.
pub const CAPPED_LISTED: usize = 40;

/// `ik_frames.csv` summarised row by row (see [`IkFrames::builder`]): O(buckets + markers),
/// not O(frames).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IkFrames {
    /// Rows read.
    pub rows: usize,
    /// First and last frame number.
    pub frames: XEnds,
    /// Marker RMS per frame, x = frame number.
    pub rms_mm: Decimated,
    /// Largest marker error per frame, x = frame number.
    pub max_mm: Decimated,
    /// Frames in which each marker had the largest error.
    pub worst_marker: BTreeMap<String, usize>,
    /// Frames per termination reason.
    pub termination: BTreeMap<String, usize>,
    /// Frames stopped at the iteration cap (`max_iterations`).
    pub capped: usize,
    /// The first [`CAPPED_LISTED`] of them.
    pub capped_first: Vec<u32>,
}

/// Builds an [`IkFrames`] from rows as they are read.
#[derive(Debug, Clone)]
pub struct IkFramesBuilder {
    out: IkFrames,
    rms: Decimator,
    max: Decimator,
}

impl IkFrames {
    /// A builder for a file of `rows` rows (the count sets the plots' runs; see
    /// [`Decimator`]).
    pub fn builder(rows: usize) -> IkFramesBuilder {
        IkFramesBuilder {
            out: Self::default(),
            rms: Decimator::new(rows, MAX_PLOT_BUCKETS),
            max: Decimator::new(rows, MAX_PLOT_BUCKETS),
        }
    }

    /// All rows at once.
    pub fn from_rows(rows: &[IkFrame]) -> Self {
        let mut b = Self::builder(rows.len());
        for r in rows {
            b.push(r);
        }
        b.finish()
    }
}

impl IkFramesBuilder {
    /// The next row.
    pub fn push(&mut self, r: &IkFrame) {
        let o = &mut self.out;
        o.rows += 1;
        let x = f64::from(r.frame);
        o.frames.push(x);
        self.rms.push(x, r.rms_mm);
        self.max.push(x, r.max_mm);
        if let Some(m) = r.worst_marker.as_deref().filter(|m| !m.is_empty()) {
            if let Some(c) = o.worst_marker.get_mut(m) {
                *c += 1;
            } else {
                o.worst_marker.insert(m.to_owned(), 1);
            }
        }
        if let Some(c) = o.termination.get_mut(r.termination.as_str()) {
            *c += 1;
        } else {
            o.termination.insert(r.termination.clone(), 1);
        }
        if r.termination == "max_iterations" {
            o.capped += 1;
            if o.capped_first.len() < CAPPED_LISTED {
                o.capped_first.push(r.frame);
            }
        }
    }

    /// The summary.
    pub fn finish(self) -> IkFrames {
        IkFrames {
            rms_mm: self.rms.finish(),
            max_mm: self.max.finish(),
            ..self.out
        }
    }
}

/// Chosen columns of `joint_angles.csv` (see [`chosen_angle_columns`]), reduced row by
/// row (see [`JointAngles::builder`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointAngles {
    /// Rows read (rows with a time).
    pub rows: usize,
    /// First and last time, seconds.
    pub time_s: XEnds,
    /// Column name and its values (degrees) over time (x = seconds).
    pub columns: Vec<(String, Decimated)>,
}

/// Builds a [`JointAngles`] from rows as they are read.
#[derive(Debug, Clone)]
pub struct JointAnglesBuilder {
    rows: usize,
    time_s: XEnds,
    columns: Vec<(String, Decimator)>,
}

impl JointAngles {
    /// A builder for `rows` rows (with a time) of the columns `names`.
    pub fn builder(rows: usize, names: Vec<String>) -> JointAnglesBuilder {
        JointAnglesBuilder {
            rows: 0,
            time_s: XEnds::default(),
            columns: names
                .into_iter()
                .map(|n| (n, Decimator::new(rows, MAX_PLOT_BUCKETS)))
                .collect(),
        }
    }
}

impl JointAnglesBuilder {
    /// The next row: its time and one value per column (missing values: `None`).
    pub fn push(&mut self, time_s: f64, values: impl IntoIterator<Item = Option<f64>>) {
        self.rows += 1;
        self.time_s.push(time_s);
        for ((_, d), v) in self.columns.iter_mut().zip(values) {
            d.push(time_s, v);
        }
    }

    /// The summary.
    pub fn finish(self) -> JointAngles {
        JointAngles {
            rows: self.rows,
            time_s: self.time_s,
            columns: self
                .columns
                .into_iter()
                .map(|(n, d)| (n, d.finish()))
                .collect(),
        }
    }
}

/// `solved_joints.csv`: joint centres per frame, frame-major. Every frame's number is kept,
/// positions only for the frames the page shows ([`SolvedJoints::push_if`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SolvedJoints {
    /// Joint names, in first-seen order.
    pub names: Vec<String>,
    /// Frame numbers, in file order.
    pub frames: Vec<u32>,
    /// Frames whose positions are held, in file order.
    pub held: Vec<u32>,
    /// `held.len() × names.len()` positions, metres, world.
    pub positions_m: Vec<Option<DVec3>>,
}

impl SolvedJoints {
    /// Adds a joint centre; a new frame number starts a new frame.
    pub fn push(&mut self, frame: u32, joint: &str, p_in_world: DVec3) {
        self.push_if(frame, joint, p_in_world, true);
    }

    /// Adds a joint centre, holding its position only when `hold` (the frame and the
    /// joint's name are noted either way).
    pub fn push_if(&mut self, frame: u32, joint: &str, p_in_world: DVec3, hold: bool) {
        let j = if let Some(j) = self.names.iter().position(|n| n == joint) {
            j
        } else {
            // A joint first seen late: widen every frame already held.
            let old = self.names.len();
            self.names.push(joint.to_owned());
            let mut wider = Vec::with_capacity(self.held.len() * (old + 1));
            for f in 0..self.held.len() {
                wider.extend_from_slice(&self.positions_m[f * old..(f + 1) * old]);
                wider.push(None);
            }
            self.positions_m = wider;
            old
        };
        if self.frames.last() != Some(&frame) {
            self.frames.push(frame);
        }
        if !hold {
            return;
        }
        if self.held.last() != Some(&frame) {
            self.held.push(frame);
            self.positions_m
                .extend(std::iter::repeat_n(None, self.names.len()));
        }
        let n = self.names.len();
        let f = self.held.len() - 1;
        if let Some(slot) = self.positions_m.get_mut(f * n + j) {
            *slot = Some(p_in_world);
        }
    }
}

/// The frames the 3D view shows of `frame_numbers` (every `stride`-th, at most
/// [`VIEW_FRAMES`]) and the stride.
pub fn view_frames(frame_numbers: &[u32]) -> (Vec<u32>, usize) {
    let stride = frame_numbers.len().div_ceil(VIEW_FRAMES).max(1);
    (
        frame_numbers.iter().step_by(stride).copied().collect(),
        stride,
    )
}

/// Which columns of a `joint_angles.csv` header the page plots: the `_deg` columns of at
/// most four joints, knees and hips first, then elbows and shoulders (else the first
/// non-root joints), in header order.
pub fn chosen_angle_columns(header: &[&str]) -> Vec<usize> {
    let joint_of = |c: &str| {
        c.strip_suffix("_deg")
            .and_then(|s| s.rsplit_once('_'))
            .map(|(j, _)| j.to_owned())
    };
    let mut joints: Vec<String> = Vec::new();
    for c in header {
        if let Some(j) = joint_of(c) {
            if !joints.contains(&j) {
                joints.push(j);
            }
        }
    }
    let root = joints.first().cloned();
    let mut chosen: Vec<String> = Vec::new();
    for key in ["Knee", "Hip", "Elbow", "Shoulder"] {
        for j in &joints {
            if chosen.len() < 4
                && j.contains(key)
                && Some(j) != root.as_ref()
                && !chosen.contains(j)
            {
                chosen.push(j.clone());
            }
        }
    }
    for j in joints.iter().skip(1) {
        if chosen.len() < 4 && !chosen.contains(j) {
            chosen.push(j.clone());
        }
    }
    header
        .iter()
        .enumerate()
        .filter(|(_, c)| joint_of(c).is_some_and(|j| chosen.contains(&j)))
        .map(|(i, _)| i)
        .collect()
}
