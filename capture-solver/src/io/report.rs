//! `report.json`, schema `capture-solver/report/v1`: every key is always present; a key whose
//! stage did not run, or that needs absent ground truth, is `null`. Units are in key names
//! (millimetres and degrees appear only here, converted by the caller from SI).

use serde::Serialize;

/// The schema tag.
pub const REPORT_SCHEMA: &str = "capture-solver/report/v1";

/// The whole report.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Report {
    /// Always [`REPORT_SCHEMA`].
    pub schema: &'static str,
    /// What went in.
    pub input: InputSection,
    /// Rig calibration against the true rig.
    pub calibration: CalibrationSection,
    /// 3D reconstruction.
    pub reconstruction: ReconstructionSection,
    /// Trajectory labelling.
    pub labelling: LabellingSection,
    /// Gap filling.
    pub gap_fill: GapFillSection,
    /// Inverse kinematics.
    pub ik: IkSection,
    /// Props tracked as rigid bodies, one entry per prop (`null` when no prop was given).
    pub rigid_bodies: Option<Vec<RigidBodyEntry>>,
    /// The face solved to blend-shape weights (`null` when no face model was given).
    pub face: Option<FaceEntry>,
    /// Timing.
    pub timing: TimingSection,
    /// What a person should look at: implausible results, ignored markers (empty when
    /// nothing is wrong).
    pub warnings: Vec<String>,
}

impl Report {
    /// An empty report (all nulls) with the schema tag set.
    pub fn new() -> Self {
        Self {
            schema: REPORT_SCHEMA,
            ..Self::default()
        }
    }

    /// Pretty JSON text.
    pub fn to_json(&self) -> String {
        // Plain structs of numbers and strings always serialise.
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }
}

/// `input`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct InputSection {
    /// Frames in the take.
    pub frames: Option<usize>,
    /// Cameras in the rig.
    pub cameras: Option<usize>,
    /// Markers in the marker set.
    pub markers: Option<usize>,
    /// Frame rate, Hz.
    pub rate_hz: Option<f64>,
}

/// One camera of `calibration.per_camera`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CameraCalibration {
    /// Camera name.
    pub name: String,
    /// RMS reprojection error, pixels.
    pub image_error_px: Option<f64>,
    /// Error of the camera centre, millimetres.
    pub world_error_mm: Option<f64>,
}

/// `calibration`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CalibrationSection {
    /// RMS reprojection error over all cameras, pixels.
    pub reprojection_rms_px: Option<f64>,
    /// RMS camera rotation error, microradians.
    pub rotation_error_urad: Option<f64>,
    /// RMS camera centre error, millimetres.
    pub center_error_mm: Option<f64>,
    /// Wand length error, millimetres.
    pub wand_length_error_mm: Option<f64>,
    /// Per camera.
    pub per_camera: Option<Vec<CameraCalibration>>,
}

/// `reconstruction`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReconstructionSection {
    /// RMS 3D error against the truth, millimetres.
    pub rmse_mm: Option<f64>,
    /// Cramér–Rao bound of the RMS 3D error, millimetres.
    pub crlb_mm: Option<f64>,
    /// Fraction of true samples (seen by ≥ 2 cameras) reconstructed.
    pub recall: Option<f64>,
    /// Fraction of reconstructed points that are ghosts.
    pub ghost_rate: Option<f64>,
    /// Mean reprojection residual, pixels.
    pub mean_residual_px: Option<f64>,
    /// Centroid noise σ the reconstruction used (given, or estimated from the take), pixels.
    pub sigma_px: Option<f64>,
    /// σ as estimated from the take's leading frames (`null` when σ was given or too few
    /// residuals were found), pixels.
    pub sigma_px_estimated: Option<f64>,
    /// Throughput, frames per second (all threads).
    pub frames_per_second: Option<f64>,
}

/// `labelling`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LabellingSection {
    /// Fraction of samples labelled correctly.
    pub accuracy: Option<f64>,
    /// Macro F1 (ghost class included).
    pub f1: Option<f64>,
    /// Unresolved swaps.
    pub swaps: Option<usize>,
    /// Throughput, frames per second.
    pub frames_per_second: Option<f64>,
    /// Swaps the labeller repaired: each trajectory cut where it stopped fitting its label.
    pub swaps_fixed: Option<Vec<SwapFixed>>,
    /// Samples no label fits, kept in the take as `*N` trajectories.
    pub unnamed_samples: Option<usize>,
    /// Trajectories kept as `*N`.
    pub unnamed_trajectories: Option<usize>,
    /// Median over named samples of their trajectory's normalised distance residual
    /// against the labelling model (see `labels.csv`).
    pub fit_median_z: Option<f64>,
    /// Named samples in trajectories whose confidence is below one half.
    pub low_confidence_samples: Option<usize>,
    /// The fit of every named trajectory, one row each, written beside the take.
    pub trajectories_file: Option<String>,
}

/// The fit of one named trajectory to the labelling model (a row of `labels.csv`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelFit {
    /// Marker name.
    pub marker: String,
    /// First frame (from the take's first frame).
    pub first_frame: usize,
    /// Samples.
    pub frames: usize,
    /// Frames checked against the model's partners.
    pub checked: usize,
    /// Median RMS normalised residual over the checked frames.
    pub median_z: Option<f64>,
    /// Fraction of the checked frames within the acceptance residual.
    pub confidence: f64,
}

/// [`crate::track::label::fit_summary`] of named fits.
pub fn label_fit_summary(fits: &[LabelFit]) -> (Option<f64>, usize, usize) {
    crate::track::label::summarise_fits(fits.iter().map(|f| (f.median_z, f.frames, f.confidence)))
}

/// The rows of `labels.csv`: a header naming the units, then one line per trajectory.
pub fn label_fits_csv(fits: &[LabelFit]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("marker,first_frame,frames,checked_frames,median_z,confidence\n");
    for f in fits {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{:.3}",
            f.marker,
            f.first_frame,
            f.frames,
            f.checked,
            f.median_z.map_or(String::new(), |z| format!("{z:.3}")),
            f.confidence
        );
    }
    s
}

/// One repaired swap in `labelling.swaps_fixed`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SwapFixed {
    /// The marker whose trajectory was cut.
    pub marker: String,
    /// Frame index (from the take's first frame) of the cut.
    pub frame: usize,
}

/// `gap_fill`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct GapFillSection {
    /// Samples filled.
    pub filled_samples: Option<usize>,
    /// RMS error of filled samples against the truth, millimetres.
    pub rmse_mm: Option<f64>,
    /// Gaps found.
    pub gaps: Option<usize>,
    /// Gaps filled.
    pub gaps_filled: Option<usize>,
    /// Gaps left missing, with why.
    pub gaps_left_open: Option<GapsLeftOpen>,
    /// RMS of the fills' own error estimates over the filled samples, millimetres.
    pub estimated_rmse_mm: Option<f64>,
    /// Share of filled gaps whose estimated error is within a factor of 2 of their RMS
    /// error against the truth.
    pub estimate_within_2x: Option<f64>,
    /// Per method that filled something.
    pub per_method: Option<Vec<GapFillMethod>>,
}

/// Gaps left missing by the fill, by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct GapsLeftOpen {
    /// Longer than every method's maximum gap.
    pub too_long: usize,
    /// No method could fill them.
    pub no_method: usize,
    /// No held-back stretch to estimate an error on.
    pub no_estimate: usize,
    /// The least estimated error was above the limit.
    pub estimate_too_high: usize,
}

/// One fill method's share of `gap_fill`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GapFillMethod {
    /// Method name (`rigid_body`, `pca`, `skeleton`, `pattern`, `spline`).
    pub method: String,
    /// Gaps it filled.
    pub gaps: usize,
    /// Samples it filled.
    pub samples: usize,
    /// RMS of its error estimates over its samples, millimetres.
    pub estimated_rmse_mm: Option<f64>,
    /// RMS error of its samples against the truth, millimetres.
    pub rmse_mm: Option<f64>,
}

impl GapFillSection {
    /// The counts and estimates of a fill run (figures against the truth stay `None`).
    pub fn from_fill(r: &crate::track::fill::FillReport) -> Self {
        use crate::track::fill::LeftOpen;
        use crate::track::take::FillMethod;
        let per_method = FillMethod::ALL
            .iter()
            .enumerate()
            .filter(|(k, _)| r.gaps_filled.get(*k).is_some_and(|n| *n > 0))
            .map(|(k, m)| {
                let (mut s2, mut n) = (0.0, 0usize);
                for o in r.outcomes.iter().filter(|o| o.method == Some(*m)) {
                    if let Some(e) = o.estimated_error_m {
                        s2 += e * e * o.gap.len as f64;
                        n += o.gap.len;
                    }
                }
                GapFillMethod {
                    method: m.name().to_owned(),
                    gaps: r.gaps_filled.get(k).copied().unwrap_or(0),
                    samples: r.samples_filled.get(k).copied().unwrap_or(0),
                    estimated_rmse_mm: (n > 0).then(|| (s2 / n as f64).sqrt() * 1e3),
                    rmse_mm: None,
                }
            })
            .collect();
        Self {
            filled_samples: Some(r.filled_samples()),
            rmse_mm: None,
            gaps: Some(r.gaps),
            gaps_filled: Some(r.gaps - r.gaps_unfilled),
            gaps_left_open: Some(GapsLeftOpen {
                too_long: r.left_open(LeftOpen::TooLong),
                no_method: r.left_open(LeftOpen::NoMethod),
                no_estimate: r.left_open(LeftOpen::NoEstimate),
                estimate_too_high: r.left_open(LeftOpen::EstimateTooHigh),
            }),
            estimated_rmse_mm: r.estimated_rmse_m().map(|e| e * 1e3),
            estimate_within_2x: None,
            per_method: Some(per_method),
        }
    }
}

/// `face`: facial markers solved to blend-shape weights.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FaceEntry {
    /// The face model's name.
    pub name: String,
    /// Its blend shapes.
    pub shapes: usize,
    /// Its markers.
    pub markers: usize,
    /// Frames with a solve.
    pub frames_solved: usize,
    /// Frames without enough stabilising markers to remove the head's motion.
    pub frames_too_few_stabilising: usize,
    /// RMS of the weights against the true weights over solved frames and shapes (`null`
    /// without truth).
    pub weights_rmse: Option<f64>,
    /// RMS of the markers' residual distances after the fit, millimetres.
    pub marker_rms_mm: Option<f64>,
    /// The weights table, relative to the report.
    pub weights_file: String,
}

/// One prop of `rigid_bodies`. The accuracy keys are `null` without true poses.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RigidBodyEntry {
    /// The prop's name.
    pub name: String,
    /// Frames with a pose.
    pub frames_tracked: usize,
    /// Frames whose pose came from a pattern search (the rest were tracked on).
    pub frames_searched: usize,
    /// Markers dropped by the χ² test over the take.
    pub outliers_dropped: usize,
    /// RMS position error of the pivot against the truth, millimetres.
    pub position_rmse_mm: Option<f64>,
    /// Its Cramér–Rao bound (from the reconstructed points' covariances), millimetres.
    pub position_crlb_mm: Option<f64>,
    /// RMS rotation error against the truth, degrees.
    pub rotation_rmse_deg: Option<f64>,
    /// Its Cramér–Rao bound, degrees.
    pub rotation_crlb_deg: Option<f64>,
    /// The poses file, relative to the report.
    pub poses_file: String,
}

/// `ik`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct IkSection {
    /// RMS joint-angle error against the truth, degrees.
    pub joint_angle_rmse_deg: Option<f64>,
    /// RMS marker residual, millimetres.
    pub marker_rms_mm: Option<f64>,
    /// Largest marker residual, millimetres.
    pub marker_max_mm: Option<f64>,
    /// Throughput, frames per second.
    pub frames_per_second: Option<f64>,
}

/// `timing`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TimingSection {
    /// Wall time of the whole run, seconds.
    pub total_seconds: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_report_has_every_key_as_null() {
        let v: serde_json::Value = serde_json::from_str(&Report::new().to_json()).expect("json");
        assert_eq!(v["schema"], REPORT_SCHEMA);
        for (section, keys) in [
            ("input", &["frames", "cameras", "markers", "rate_hz"][..]),
            (
                "calibration",
                &[
                    "reprojection_rms_px",
                    "rotation_error_urad",
                    "center_error_mm",
                    "wand_length_error_mm",
                    "per_camera",
                ],
            ),
            (
                "reconstruction",
                &[
                    "rmse_mm",
                    "crlb_mm",
                    "recall",
                    "ghost_rate",
                    "mean_residual_px",
                    "sigma_px",
                    "sigma_px_estimated",
                    "frames_per_second",
                ],
            ),
            (
                "labelling",
                &["accuracy", "f1", "swaps", "frames_per_second"],
            ),
            (
                "gap_fill",
                &[
                    "filled_samples",
                    "rmse_mm",
                    "gaps",
                    "gaps_filled",
                    "gaps_left_open",
                    "estimated_rmse_mm",
                    "estimate_within_2x",
                    "per_method",
                ],
            ),
            (
                "ik",
                &[
                    "joint_angle_rmse_deg",
                    "marker_rms_mm",
                    "marker_max_mm",
                    "frames_per_second",
                ],
            ),
            ("timing", &["total_seconds"]),
        ] {
            assert!(v["face"].is_null() && v["rigid_bodies"].is_null());
            for k in keys {
                assert!(
                    v[section].get(*k).is_some_and(serde_json::Value::is_null),
                    "{section}.{k}"
                );
            }
        }
    }
}
