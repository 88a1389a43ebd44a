//! Subject calibration: scale a skeleton's segments and place its markers to fit one
//! subject, from a static trial or the first frames of a take.
//!
//! Method (in the spirit of OpenSim's scale tool, with the marker pairs chosen
//! automatically):
//!
//! 1. Solve IK with the nominal skeleton on every calibration frame.
//! 2. For every joint whose segment and parent both carry markers, scale the joint's offset
//!    by the ratio of measured to model distance between the centroids of the two segments'
//!    markers, averaged over the frames (the centroids are rigid in their segments, so the
//!    ratio is the segment's scale when the subject is a scaled version of the model).
//! 3. Solve IK again with the scaled skeleton and place every marker at the mean, over the
//!    frames, of its measurement expressed in its segment's frame:
//!    `segment_from_marker = mean_f (world_from_segment_f⁻¹ · y_f)`.
//!
//! Steps 2–3 are repeated [`CalibrationConfig::rounds`] times. Objective of step 3 (per
//! marker): `Σ_f ‖world_from_segment_f · x − y_f‖²`, minimised in closed form by the mean.
//! A marker never measured keeps its offset; a joint with no marker pairs keeps its length.
//! Returns the calibrated skeleton and a report; never fails on data.

use glam::DVec3;

use super::ik::{IkConfig, MarkerTake, Solver};
use super::Skeleton;

/// Calibration settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationConfig {
    /// Scale-then-place rounds.
    pub rounds: usize,
    /// IK settings for the calibration frames.
    pub ik: IkConfig,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            rounds: 8,
            ik: IkConfig {
                always_cold: true,
                ..IkConfig::default()
            },
        }
    }
}

/// What calibration did.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationReport {
    /// Frames used.
    pub frames: usize,
    /// Per segment, the product of the scale factors applied to its joint offset (1 when
    /// unchanged).
    pub segment_scale: Vec<f64>,
    /// Markers placed from measurements (the others keep their offsets).
    pub markers_placed: usize,
    /// RMS marker residual over the calibration frames after calibration, metres.
    pub rms_m: Option<f64>,
}

fn solve_all(skeleton: &Skeleton, take: &MarkerTake, config: &IkConfig) -> Vec<Vec<f64>> {
    let mut solver = Solver::new(skeleton, config);
    (0..take.frame_count())
        .map(|f| {
            let (p, filled) = take.frame(f);
            solver.solve_frame(f, p, filled, None).0
        })
        .collect()
}

/// Calibrates `nominal` to the subject seen in `take` (see the module doc).
pub fn calibrate(
    nominal: &Skeleton,
    take: &MarkerTake,
    config: &CalibrationConfig,
) -> (Skeleton, CalibrationReport) {
    let mut skeleton = nominal.clone();
    let frames = take.frame_count();
    let mut scale = vec![1.0; skeleton.segments.len()];
    let mut placed = 0;
    let mut world = Vec::new();
    for _ in 0..config.rounds.max(1) {
        // Step 2: segment scales from centroid distances.
        let poses = solve_all(&skeleton, take, &config.ik);
        let mut ratio_sum = vec![0.0; skeleton.segments.len()];
        let mut ratio_count = vec![0usize; skeleton.segments.len()];
        for (f, q) in poses.iter().enumerate() {
            skeleton.forward(q, &mut world);
            let model = skeleton.markers_in_world(&world);
            let (measured, _) = take.frame(f);
            let centroid = |seg: usize, pick: &dyn Fn(usize) -> Option<DVec3>| {
                let (mut s, mut n) = (DVec3::ZERO, 0.0);
                for (m, mk) in skeleton.markers.iter().enumerate() {
                    // Only markers measured in this frame, for both centroids alike.
                    if mk.segment == seg && measured.get(m).copied().flatten().is_some() {
                        if let Some(p) = pick(m) {
                            s += p;
                            n += 1.0;
                        }
                    }
                }
                (n > 0.0).then(|| s / n)
            };
            let meas = |m: usize| measured.get(m).copied().flatten();
            let modl = |m: usize| model.get(m).copied();
            for (s, seg) in skeleton.segments.iter().enumerate() {
                let Some(p) = seg.parent else {
                    continue;
                };
                if let (Some(a), Some(b), Some(c), Some(d)) = (
                    centroid(s, &meas),
                    centroid(p, &meas),
                    centroid(s, &modl),
                    centroid(p, &modl),
                ) {
                    let model_d = (c - d).length();
                    if model_d > 1e-3 {
                        ratio_sum[s] += (a - b).length() / model_d;
                        ratio_count[s] += 1;
                    }
                }
            }
        }
        for (s, seg) in skeleton.segments.iter_mut().enumerate() {
            if ratio_count[s] > 0 {
                let r = ratio_sum[s] / ratio_count[s] as f64;
                seg.joint.offset_m *= r;
                scale[s] *= r;
            }
        }
        // Step 3: markers placed in their segments.
        let poses = solve_all(&skeleton, take, &config.ik);
        let mut sum = vec![DVec3::ZERO; skeleton.markers.len()];
        let mut count = vec![0usize; skeleton.markers.len()];
        for (f, q) in poses.iter().enumerate() {
            skeleton.forward(q, &mut world);
            let (measured, _) = take.frame(f);
            for (m, mk) in skeleton.markers.iter().enumerate() {
                if let (Some(y), Some(w)) =
                    (measured.get(m).copied().flatten(), world.get(mk.segment))
                {
                    sum[m] += w.inverse().transform_point3(y);
                    count[m] += 1;
                }
            }
        }
        placed = 0;
        for (m, mk) in skeleton.markers.iter_mut().enumerate() {
            if count[m] > 0 {
                mk.segment_from_marker_m = sum[m] / count[m] as f64;
                placed += 1;
            }
        }
    }
    let poses = solve_all(&skeleton, take, &config.ik);
    let (mut sum2, mut n) = (0.0, 0usize);
    for (f, q) in poses.iter().enumerate() {
        skeleton.forward(q, &mut world);
        let model = skeleton.markers_in_world(&world);
        for (m, y) in take.frame(f).0.iter().enumerate() {
            if let (Some(y), Some(p)) = (y, model.get(m)) {
                sum2 += (*p - *y).length_squared();
                n += 1;
            }
        }
    }
    let report = CalibrationReport {
        frames,
        segment_scale: scale,
        markers_placed: placed,
        rms_m: (n > 0).then(|| (sum2 / n as f64).sqrt()),
    };
    (skeleton, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::default::{from_motion, truth_coordinates};
    use crate::skeleton::ik::{joint_angle_errors, solve_take};
    use crate::synthetic::body::procedural_walk;
    use crate::synthetic::markers::plug_in_gait;

    #[test]
    fn calibration_recovers_a_larger_subject() {
        // The subject is 8 % larger than the nominal model; skin offsets stay as they are.
        let nominal_motion = procedural_walk(0.1, 120.0);
        let nominal_markers = plug_in_gait(&nominal_motion).expect("places");
        let nominal = from_motion(&nominal_motion, &nominal_markers).expect("builds");
        let mut subject = procedural_walk(2.0, 120.0);
        for j in &mut subject.joints {
            j.offset_m *= 1.08;
        }
        for p in &mut subject.root_translation_m {
            p.z *= 1.08;
        }
        let markers = plug_in_gait(&subject).expect("places");
        let truth_body = from_motion(&subject, &markers).expect("builds");
        let mut positions = Vec::new();
        for f in 0..subject.frame_count() {
            let w = subject.world_from_joints(f);
            positions.extend(
                markers
                    .iter()
                    .map(|m| Some(w[m.joint].transform_point3(m.joint_from_marker_m))),
            );
        }
        let take = MarkerTake::measured(markers.len(), 120.0, positions);
        let first = MarkerTake::measured(
            markers.len(),
            120.0,
            take.positions_m[..30 * markers.len()].to_vec(),
        );
        let (calibrated, report) =
            calibrate(&nominal.skeleton, &first, &CalibrationConfig::default());
        let mut worst_length = 0.0_f64;
        for (s, seg) in calibrated.segments.iter().enumerate().skip(1) {
            let truth = truth_body.skeleton.segments[s].joint.offset_m.length();
            worst_length = worst_length.max((seg.joint.offset_m.length() - truth).abs());
        }
        let truth: Vec<f64> = (0..subject.frame_count())
            .flat_map(|f| truth_coordinates(&truth_body, &subject, f))
            .collect();
        let before = solve_take(&nominal.skeleton, &take, &IkConfig::default());
        let after = solve_take(&calibrated, &take, &IkConfig::default());
        let (rmse_before, _) = joint_angle_errors(&nominal.skeleton, &before, &truth);
        let (rmse_after, _) = joint_angle_errors(&calibrated, &after, &truth);
        let (rms_before, _) = before.marker_rms_max_m();
        let (rms_after, _) = after.marker_rms_max_m();
        eprintln!(
            "calibration: worst segment length error {:.2} mm, calibration RMS {:.3} mm; \
             walk IK marker RMS {:.2} -> {:.2} mm, joint-angle RMSE {:.2} -> {:.2} deg",
            worst_length * 1e3,
            report.rms_m.expect("rms") * 1e3,
            rms_before.expect("rms") * 1e3,
            rms_after.expect("rms") * 1e3,
            rmse_before.to_degrees(),
            rmse_after.to_degrees()
        );
        assert_eq!(report.markers_placed, markers.len());
        assert!(rms_after.expect("rms") < 0.5 * rms_before.expect("rms"));
        assert!(rmse_after < rmse_before);
        assert!(
            worst_length < 0.02,
            "worst segment length error {worst_length} m"
        );
    }
}
