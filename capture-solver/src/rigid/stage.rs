//! The prop stage of a take: every prop solved in each reconstructed frame, and the points
//! it took removed from the frame before the body's tracking and labelling see it, so a
//! body marker's label can never go to a prop's point, nor a prop's point join a body
//! trajectory.
//!
//! Frames stream through [`PropStage::push`]; the stage keeps each prop's pose and taken
//! points per frame (its output, O(props × frames)), and nothing else across frames but the
//! trackers' last two poses.

use crate::reconstruct::labelled::PointFrame;

use super::{FramePose, RigidBodyDef, RigidConfig, RigidError, RigidReport, RigidTracker};

/// One prop's output over a take.
#[derive(Debug, Clone)]
pub struct PropTrack {
    /// Its definition.
    pub def: RigidBodyDef,
    /// First frame number.
    pub first_frame: u32,
    /// Pose per frame from `first_frame` (`None` where it was not found).
    pub poses: Vec<Option<FramePose>>,
    /// The points it took per frame, labelled with the marker's index in the definition.
    pub points: Vec<PointFrame>,
    /// What the tracker did.
    pub report: RigidReport,
}

impl PropTrack {
    /// Names of its markers in a take, `prop:marker`.
    pub fn take_names(&self) -> Vec<String> {
        self.def
            .markers
            .iter()
            .map(|m| format!("{}:{m}", self.def.name))
            .collect()
    }
}

/// Every prop of a take, frame by frame.
#[derive(Debug)]
pub struct PropStage {
    trackers: Vec<RigidTracker>,
    tracks: Vec<PropTrack>,
}

impl PropStage {
    /// A stage for these props (solved in order: a point the first takes is not offered
    /// to the second).
    pub fn new(defs: Vec<RigidBodyDef>, config: &RigidConfig) -> Result<Self, RigidError> {
        let mut trackers = Vec::new();
        let mut tracks = Vec::new();
        for def in defs {
            if tracks.iter().any(|t: &PropTrack| t.def.name == def.name) {
                return Err(RigidError::Invalid {
                    body: def.name.clone(),
                    field: "name",
                    what: "two props have this name".into(),
                });
            }
            trackers.push(RigidTracker::new(def.clone(), config.clone())?);
            tracks.push(PropTrack {
                def,
                first_frame: 0,
                poses: Vec::new(),
                points: Vec::new(),
                report: RigidReport::default(),
            });
        }
        Ok(Self { trackers, tracks })
    }

    /// Whether there are no props.
    pub fn is_empty(&self) -> bool {
        self.trackers.is_empty()
    }

    /// Solves every prop in `frame` and returns the frame without the points they took.
    /// Frames must come in order, one after the other.
    pub fn push(&mut self, frame: PointFrame) -> PointFrame {
        if self.trackers.is_empty() {
            return frame;
        }
        let mut owner: Vec<Option<(usize, u32)>> = vec![None; frame.len()];
        for (p, (tracker, track)) in self.trackers.iter_mut().zip(&mut self.tracks).enumerate() {
            if track.poses.is_empty() {
                track.first_frame = frame.frame;
            }
            let taken: Vec<bool> = owner.iter().map(Option::is_some).collect();
            let pose = tracker.push(
                frame.frame,
                &frame.positions_m,
                &frame.covariance_m2,
                &taken,
            );
            if let Some(pose) = &pose {
                for (k, j) in pose.point_of_marker.iter().enumerate() {
                    if let Some(slot) = j.and_then(|j| owner.get_mut(j)) {
                        *slot = Some((p, k as u32));
                    }
                }
            }
            track.poses.push(pose);
        }
        let mut rest = PointFrame::new(frame.frame);
        let mut taken: Vec<PointFrame> = (0..self.tracks.len())
            .map(|_| PointFrame::new(frame.frame))
            .collect();
        for (i, o) in owner.iter().enumerate() {
            match o {
                None => copy_point(&frame, i, None, &mut rest),
                Some((p, k)) => copy_point(&frame, i, Some(*k), &mut taken[*p]),
            }
        }
        for (track, t) in self.tracks.iter_mut().zip(taken) {
            track.points.push(t);
        }
        rest
    }

    /// Every prop's output.
    pub fn finish(self) -> Vec<PropTrack> {
        self.trackers
            .into_iter()
            .zip(self.tracks)
            .map(|(tracker, mut track)| {
                track.report = tracker.report().clone();
                track
            })
            .collect()
    }
}

/// Appends point `i` of `from` to `to`, labelled `relabel` when given (else as it was).
fn copy_point(from: &PointFrame, i: usize, relabel: Option<u32>, to: &mut PointFrame) {
    let (Some(&a), Some(&b)) = (from.obs_start.get(i), from.obs_start.get(i + 1)) else {
        return;
    };
    let r = a as usize..b as usize;
    to.labels
        .push(relabel.or_else(|| from.labels.get(i).copied().flatten()));
    to.positions_m
        .push(from.positions_m.get(i).copied().unwrap_or_default());
    to.obs_camera
        .extend_from_slice(from.obs_camera.get(r.clone()).unwrap_or(&[]));
    to.obs_centroid
        .extend_from_slice(from.obs_centroid.get(r.clone()).unwrap_or(&[]));
    to.obs_residual_px
        .extend_from_slice(from.obs_residual_px.get(r).unwrap_or(&[]));
    to.obs_start.push(to.obs_camera.len() as u32);
    to.covariance_m2
        .push(from.covariance_m2.get(i).copied().unwrap_or([f64::NAN; 6]));
    to.residual_3d_m
        .push(from.residual_3d_m.get(i).copied().unwrap_or(f32::NAN));
}

/// A prop's accuracy against its true poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PropAccuracy {
    /// Frames with a pose and a true pose.
    pub frames: usize,
    /// RMS rotation error of the pivot frame, radians.
    pub rotation_rmse_rad: f64,
    /// Its Cramér–Rao bound, radians: `sqrt(mean over frames of trace(F⁻¹)_rotation)`.
    pub rotation_crlb_rad: f64,
    /// RMS position error of the pivot, metres.
    pub position_rmse_m: f64,
    /// Its Cramér–Rao bound, metres.
    pub position_crlb_m: f64,
}

impl PropTrack {
    /// Frames with a pose.
    pub fn frames_tracked(&self) -> usize {
        self.poses.iter().flatten().count()
    }

    /// Accuracy against `truth[frame] = (rotation, translation)` of `world_from_body`, over
    /// the frames with a pose. The bound of each frame is [`super::pose_crlb`] at the true
    /// pose with the covariances of the points the pose was solved from; `None` when no
    /// frame has both.
    pub fn accuracy(&self, truth: &[(glam::DQuat, glam::DVec3)]) -> Option<PropAccuracy> {
        let (mut r2, mut rb, mut p2, mut pb, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
        for (i, (pose, points)) in self.poses.iter().zip(&self.points).enumerate() {
            let Some(pose) = pose else { continue };
            let Some(&(q, t)) = truth.get(self.first_frame as usize + i) else {
                continue;
            };
            let used: Vec<(usize, [f64; 6])> = points
                .labels
                .iter()
                .zip(&points.covariance_m2)
                .filter_map(|(k, c)| k.map(|k| (k as usize, *c)))
                .collect();
            let Some(bound) = super::pose_crlb(&self.def, q, &used) else {
                continue;
            };
            let (rot_b, pos_b) = super::crlb_pivot_blocks(&self.def, q, &bound);
            let (q_est, x_est) = pose.world_from_pivot(&self.def);
            let q_true = q * self.def.pivot_axes();
            let x_true = t + q * self.def.pivot();
            r2 += super::rotation_error_rad(q_est, q_true).powi(2);
            p2 += x_est.distance_squared(x_true);
            rb += rot_b.trace();
            pb += pos_b.trace();
            n += 1;
        }
        (n > 0).then(|| {
            let k = n as f64;
            PropAccuracy {
                frames: n,
                rotation_rmse_rad: (r2 / k).sqrt(),
                rotation_crlb_rad: (rb / k).sqrt(),
                position_rmse_m: (p2 / k).sqrt(),
                position_crlb_m: (pb / k).sqrt(),
            }
        })
    }
}
