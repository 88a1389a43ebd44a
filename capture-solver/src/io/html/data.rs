//! The page's inputs that are summaries of large files, filled row by row by the CLI.

use std::collections::BTreeMap;

use glam::DVec3;

use super::{MAX_FRAME, RESIDUAL_BINS, RESIDUAL_BIN_PX, SIGMA_BINS, SIGMA_BIN_MM};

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

/// `ik_frames.csv`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct IkFrames {
    /// Rows in file order.
    pub rows: Vec<IkFrame>,
}

/// Chosen columns of `joint_angles.csv` (see [`chosen_angle_columns`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointAngles {
    /// Time of each row, seconds.
    pub time_s: Vec<f64>,
    /// Column name and values (degrees), one value per row.
    pub columns: Vec<(String, Vec<Option<f64>>)>,
}

/// `solved_joints.csv`: joint centres per frame, frame-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SolvedJoints {
    /// Joint names, in first-seen order.
    pub names: Vec<String>,
    /// Frame numbers, in file order.
    pub frames: Vec<u32>,
    /// `frames.len() × names.len()` positions, metres, world.
    pub positions_m: Vec<Option<DVec3>>,
}

impl SolvedJoints {
    /// Adds a joint centre; a new frame number starts a new frame.
    pub fn push(&mut self, frame: u32, joint: &str, p_in_world: DVec3) {
        let j = if let Some(j) = self.names.iter().position(|n| n == joint) {
            j
        } else {
            // A joint first seen late: widen every frame already held.
            let old = self.names.len();
            self.names.push(joint.to_owned());
            let mut wider = Vec::with_capacity(self.frames.len() * (old + 1));
            for f in 0..self.frames.len() {
                wider.extend_from_slice(&self.positions_m[f * old..(f + 1) * old]);
                wider.push(None);
            }
            self.positions_m = wider;
            old
        };
        if self.frames.last() != Some(&frame) {
            self.frames.push(frame);
            self.positions_m
                .extend(std::iter::repeat_n(None, self.names.len()));
        }
        let n = self.names.len();
        let f = self.frames.len() - 1;
        if let Some(slot) = self.positions_m.get_mut(f * n + j) {
            *slot = Some(p_in_world);
        }
    }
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
