//! OpenPose JSON keypoint files (one file per camera per frame), as Pose2Sim reads them.
//!
//! Each file is `{"version": 1.3, "people": [{"pose_keypoints_2d": [x, y, likelihood, …],
//! …}, …]}`; only `people[*].pose_keypoints_2d` is read. Keypoints are kept in model order
//! (index `i` is keypoint `i`); an undetected keypoint is written `0, 0, 0` and kept as such
//! (likelihood 0, see [`Keypoint::is_detected`]). Pose2Sim's person association writes `{}`
//! for a camera that lost the person (demo `pose-associated/cam03_json/cam03.0052.json`),
//! read as a person with no keypoints. [`read_openpose_folder`] orders files by the last
//! number in their names, as Pose2Sim does.
//!
//! # Pose2Sim's demo (`shared/data/pose2sim-demo`), as established and checked here
//!
//! The tests of this module (`pose2sim_checks`) re-derive every statement below from the
//! demo's data.
//!
//! * **Keypoints.** BODY_25B ([`BODY_25B_KEYPOINTS`]: 0 Nose, 1 LEye, 2 REye, 3 LEar,
//!   4 REar, 5 LShoulder, 6 RShoulder, 7 LElbow, 8 RElbow, 9 LWrist, 10 RWrist, 11 LHip,
//!   12 RHip, 13 LKnee, 14 RKnee, 15 LAnkle, 16 RAnkle, 17 UpperNeck, 18 HeadTop,
//!   19 LBigToe, 20 LSmallToe, 21 LHeel, 22 RBigToe, 23 RSmallToe, 24 RHeel). Pose2Sim
//!   (`skeletons.py`, `BODY_25B`, walked in pre-order by `RenderTree`) triangulates 21 of
//!   them, in the TRC column order of [`POSE2SIM_BODY_25B_MARKERS`]: the eyes and ears are
//!   left out, 17 is named `Neck` and 18 `Head`, and the root `CHip` has no keypoint.
//! * **Cameras.** Pose2Sim sorts the `*_json` folders by their last number and pairs the
//!   c-th folder with the c-th camera of the calibration file (`computeP` walks the TOML
//!   tables in order): `cam01_json` → `cam_01`, `cam02_json` → `cam_02`, `cam03_json` →
//!   `cam_03`, `cam04_json` → `cam_04`. Of the 24 possible pairings only this one fits:
//!   per-camera median reprojection errors 11.4, 7.9, 17.2 and 9.1 px, against ≥ 107 px for
//!   at least one camera under any other.
//! * **Axes and units.** The TRC is in metres (`Units m`) and Y-up: Pose2Sim's `zup2yup`
//!   writes the calibration world's `(x, y, z)` as TRC `(y, z, x)`, the inverse of exactly our
//!   [`crate::io::axes::vec_zup_from_yup`]. So `Trc::at_zup` gives calibration-world points
//!   directly: projected with the rig, the two best cameras reproject within a median 7.3 px
//!   (p99 13 px) of the 2D keypoints, against > 300 px for the identity, the inverse
//!   permutation or a rotation about X.
//! * **Frames.** TRC row `r` has `Frame#` `r + 1` and `Time` `(r + 1) / 60` s but holds JSON
//!   frame `r` (files `cam0c.{r:04}.json`; `OrigDataStartFrame` 0): offsets of ±1 frame fit
//!   worse (median 8.0–8.2 px against 7.3).
//! * **Triangulation.** The unfiltered TRC (`…_0-100.trc`) is, to 1e-15 m, Pose2Sim's
//!   likelihood-weighted DLT (`P = K [R | t]`, no distortion: `undistort_points = false`) of a
//!   camera subset chosen by its rule (demo `Config.toml`, `[triangulation]`): detections
//!   with likelihood < `likelihood_threshold_triangulation = 0.3` are discarded; then 0, 1, 2…
//!   cameras are dropped, keeping the subset of least mean reprojection error, until that
//!   error is under `reproj_error_threshold_triangulation = 15` px, with at least
//!   `min_cameras_for_triangulation = 2` cameras. This predicts the subset of all 2094
//!   triangulated points (2100 = 100 frames × 21); the other 6 (Nose, frames 4–8 and 15,
//!   2 cameras at > 65 px) were left missing and filled by the cubic interpolation
//!   (`interp_if_gap_smaller_than = 10`). `handle_LR_swap` is off.
//! * **Filtered files.** `…_filt_butterworth.trc` is the unfiltered one after a 4th-order
//!   6 Hz Butterworth (`[filtering]`); `…_filt_butterworth_LSTM.trc` is that file shifted
//!   by a constant −0.0325 m in Y plus 43 augmented `*_study` markers (64 in all).

use std::path::Path;

use serde::de::Error as _;
use serde::{Deserialize, Deserializer};

use crate::io::{read_text, IoError};

/// One 2D keypoint in image pixels (OpenCV convention: origin at the top-left pixel's
/// centre, x right, y down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Column, pixels.
    pub x_px: f64,
    /// Row, pixels.
    pub y_px: f64,
    /// The detector's confidence, 0 when the keypoint was not detected.
    pub likelihood: f64,
}

impl Keypoint {
    /// Whether the detector reported this keypoint (OpenPose writes `0, 0, 0` otherwise).
    pub fn is_detected(&self) -> bool {
        self.likelihood > 0.0
    }
}

/// The people of one camera frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseFrame {
    /// One keypoint list per person, in model order (index `i` is keypoint `i`, e.g.
    /// [`BODY_25B_KEYPOINTS`]). A person without `pose_keypoints_2d` (Pose2Sim's person
    /// association writes `{}` when the tracked person is not found in a camera) has an
    /// empty list.
    pub people: Vec<Vec<Keypoint>>,
}

/// OpenPose's BODY_25B keypoint names by index (`openpose` `poseParameters.cpp`,
/// `POSE_BODY_25B_BODY_PARTS`).
pub const BODY_25B_KEYPOINTS: [&str; 25] = [
    "Nose",
    "LEye",
    "REye",
    "LEar",
    "REar",
    "LShoulder",
    "RShoulder",
    "LElbow",
    "RElbow",
    "LWrist",
    "RWrist",
    "LHip",
    "RHip",
    "LKnee",
    "RKnee",
    "LAnkle",
    "RAnkle",
    "UpperNeck",
    "HeadTop",
    "LBigToe",
    "LSmallToe",
    "LHeel",
    "RBigToe",
    "RSmallToe",
    "RHeel",
];

/// The markers Pose2Sim triangulates from BODY_25B, in its TRC column order, with the
/// BODY_25B keypoint index each is read from (Pose2Sim `skeletons.py`, `BODY_25B`, walked
/// in pre-order; eyes and ears are not triangulated, UpperNeck is called `Neck` and HeadTop
/// `Head`).
pub const POSE2SIM_BODY_25B_MARKERS: [(&str, usize); 21] = [
    ("RHip", 12),
    ("RKnee", 14),
    ("RAnkle", 16),
    ("RBigToe", 22),
    ("RSmallToe", 23),
    ("RHeel", 24),
    ("LHip", 11),
    ("LKnee", 13),
    ("LAnkle", 15),
    ("LBigToe", 19),
    ("LSmallToe", 20),
    ("LHeel", 21),
    ("Neck", 17),
    ("Head", 18),
    ("Nose", 0),
    ("RShoulder", 6),
    ("RElbow", 8),
    ("RWrist", 10),
    ("LShoulder", 5),
    ("LElbow", 7),
    ("LWrist", 9),
];

#[derive(Deserialize)]
struct RawFrame {
    people: Vec<RawPerson>,
}

#[derive(Deserialize)]
struct RawPerson {
    #[serde(default, deserialize_with = "triplets")]
    pose_keypoints_2d: Vec<Keypoint>,
}

fn triplets<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Keypoint>, D::Error> {
    let flat = Vec::<f64>::deserialize(d)?;
    if flat.len() % 3 != 0 {
        return Err(D::Error::custom(format!(
            "pose_keypoints_2d has {} numbers, not a multiple of 3 (x, y, likelihood)",
            flat.len()
        )));
    }
    if let Some(bad) = flat.iter().find(|v| !v.is_finite()) {
        return Err(D::Error::custom(format!(
            "pose_keypoints_2d holds a non-finite number ({bad})"
        )));
    }
    Ok(flat
        .chunks_exact(3)
        .map(|c| Keypoint {
            x_px: c[0],
            y_px: c[1],
            likelihood: c[2],
        })
        .collect())
}

/// Parses one OpenPose JSON file. `what` names the file in errors; the error's line is
/// serde_json's, and its message ends with serde_json's line and column.
pub fn parse_openpose_json(text: &str, what: &str) -> Result<PoseFrame, IoError> {
    let raw: RawFrame = serde_json::from_str(text).map_err(|e| IoError::Line {
        what: what.to_owned(),
        line: e.line().max(1),
        msg: e.to_string(),
    })?;
    Ok(PoseFrame {
        people: raw
            .people
            .into_iter()
            .map(|p| p.pose_keypoints_2d)
            .collect(),
    })
}

/// The frame number of a file name: its last run of decimal digits (`cam01.0042.json` →
/// 42, `Static_cam_01.00007.json` → 7), as Pose2Sim matches files to frames.
pub fn frame_number_of(file_name: &str) -> Option<u64> {
    let bytes = file_name.as_bytes();
    let end = bytes.iter().rposition(u8::is_ascii_digit)? + 1;
    let start = bytes[..end]
        .iter()
        .rposition(|b| !b.is_ascii_digit())
        .map_or(0, |i| i + 1);
    file_name.get(start..end)?.parse().ok()
}

/// Reads every `*.json` file of a folder with its frame number (see [`frame_number_of`]),
/// sorted by frame number. A JSON file name without a number, or two files with the same
/// number, is an error.
pub fn read_openpose_folder_numbered(dir: &Path) -> Result<Vec<(u64, PoseFrame)>, IoError> {
    let entries = std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| IoError::os(dir, e))?;
        let path = entry.path();
        let is_json = path
            .extension()
            .is_some_and(|x| x.eq_ignore_ascii_case("json"));
        if !is_json || !path.is_file() {
            continue;
        }
        let name = entry.file_name().to_string_lossy().into_owned();
        let number = frame_number_of(&name).ok_or_else(|| IoError::Format {
            what: path.display().to_string(),
            offset: 0,
            msg: "the file name carries no frame number".into(),
        })?;
        files.push((number, path));
    }
    files.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
    if let Some(w) = files.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(IoError::Format {
            what: w[1].1.display().to_string(),
            offset: 0,
            msg: format!(
                "frame number {} is also carried by {}",
                w[0].0,
                w[0].1.display()
            ),
        });
    }
    files
        .into_iter()
        .map(|(number, path)| {
            let text = read_text(&path)?;
            Ok((
                number,
                parse_openpose_json(&text, &path.display().to_string())?,
            ))
        })
        .collect()
}

/// Reads every `*.json` file of a folder, sorted by the frame number in the file names
/// (see [`read_openpose_folder_numbered`], which also returns the numbers; gaps in the
/// numbering are not filled).
pub fn read_openpose_folder(dir: &Path) -> Result<Vec<PoseFrame>, IoError> {
    Ok(read_openpose_folder_numbered(dir)?
        .into_iter()
        .map(|(_, f)| f)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn shared(rel: &str) -> PathBuf {
        crate::test_support::shared_data(rel)
    }

    const TRIAL: &str = "pose2sim-demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial";

    #[test]
    fn parses_keypoints_and_missing_ones() {
        let f = parse_openpose_json(
            r#"{"version": 1.3, "people": [
                {"person_id": [-1], "pose_keypoints_2d": [1.5, 2, 0.9, 0, 0, 0],
                 "face_keypoints_2d": []},
                {}
            ]}"#,
            "a.json",
        )
        .unwrap();
        assert_eq!(f.people.len(), 2);
        assert_eq!(
            f.people[0],
            vec![
                Keypoint {
                    x_px: 1.5,
                    y_px: 2.0,
                    likelihood: 0.9
                },
                Keypoint {
                    x_px: 0.0,
                    y_px: 0.0,
                    likelihood: 0.0
                }
            ]
        );
        assert!(f.people[0][0].is_detected() && !f.people[0][1].is_detected());
        assert!(f.people[1].is_empty());
        let none = parse_openpose_json(r#"{"people": []}"#, "b.json").unwrap();
        assert!(none.people.is_empty());
    }

    #[test]
    fn malformed_json_names_file_and_line() {
        for (text, line, needle) in [
            (
                "{\"people\": [\n{\"pose_keypoints_2d\": [1, 2]}]}",
                2,
                "multiple of 3",
            ),
            (
                "{\"people\": [\n{\"pose_keypoints_2d\": [1, 2, \"x\"]}]}",
                2,
                "invalid type",
            ),
            (
                "{\"people\": [\n{\"pose_keypoints_2d\": [1, 2, 3]}",
                2,
                "EOF",
            ),
            ("{\"version\": 1.3}", 1, "missing field `people`"),
            ("{\"people\": \n\n {}}", 3, "invalid type"),
            ("", 1, "EOF"),
            ("[1, 2", 1, "invalid type"),
            (
                "{\"people\": [{\"pose_keypoints_2d\": [1e999, 0, 0]}]}",
                1,
                "number",
            ),
            (
                "{\"people\": [{\"pose_keypoints_2d\": [NaN, 0, 0]}]}",
                1,
                "column",
            ),
        ] {
            let e = parse_openpose_json(text, "bad.json").unwrap_err();
            let msg = e.to_string();
            match e {
                IoError::Line { line: l, .. } => assert_eq!(l, line, "{msg}"),
                other => panic!("{other}"),
            }
            assert!(msg.starts_with("bad.json: line "), "{msg}");
            assert!(msg.contains(needle), "{msg} lacks {needle}");
        }
    }

    #[test]
    fn every_prefix_of_a_real_file_is_handled() {
        let p = shared(&format!("{TRIAL}/pose/cam01_json/cam01.0000.json"));
        let text = std::fs::read_to_string(p).unwrap();
        assert_eq!(parse_openpose_json(&text, "full").unwrap().people.len(), 2);
        for (i, _) in text.char_indices() {
            assert!(parse_openpose_json(&text[..i], "prefix").is_err(), "{i}");
        }
    }

    #[test]
    fn frame_numbers_from_names() {
        assert_eq!(frame_number_of("cam01.0042.json"), Some(42));
        assert_eq!(frame_number_of("Static_cam_01.00007.json"), Some(7));
        assert_eq!(frame_number_of("vid_000000000012_keypoints.json"), Some(12));
        assert_eq!(frame_number_of("keypoints.json"), None);
        assert_eq!(frame_number_of("x99999999999999999999999.json"), None);
    }

    #[test]
    fn folder_errors() {
        let dir = std::env::temp_dir().join(format!("openpose-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ok = r#"{"people": []}"#;
        std::fs::write(dir.join("c.0002.json"), ok).unwrap();
        std::fs::write(dir.join("c.0010.json"), r#"{"people": [{}]}"#).unwrap();
        std::fs::write(dir.join("notes.txt"), "not json").unwrap();
        let frames = read_openpose_folder_numbered(&dir).unwrap();
        assert_eq!(
            frames.iter().map(|f| f.0).collect::<Vec<_>>(),
            vec![2, 10],
            "numeric, not lexicographic, order"
        );
        std::fs::write(dir.join("c_2.json"), ok).unwrap();
        let e = read_openpose_folder(&dir).unwrap_err().to_string();
        assert!(e.contains("frame number 2"), "{e}");
        std::fs::remove_file(dir.join("c_2.json")).unwrap();
        std::fs::write(dir.join("c.0011.json"), "{\"people\": [}").unwrap();
        let e = read_openpose_folder(&dir).unwrap_err().to_string();
        assert!(e.contains("c.0011.json: line 1"), "{e}");
        std::fs::remove_file(dir.join("c.0011.json")).unwrap();
        std::fs::write(dir.join("nonumber.json"), ok).unwrap();
        let e = read_openpose_folder(&dir).unwrap_err().to_string();
        assert!(e.contains("no frame number"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(matches!(
            read_openpose_folder(&dir),
            Err(IoError::Os { .. })
        ));
    }

    #[test]
    fn real_folders_read() {
        for (stage, people) in [("pose", [2, 2, 1, 1]), ("pose-associated", [1, 1, 1, 1])] {
            for (c, cam) in ["cam01_json", "cam02_json", "cam03_json", "cam04_json"]
                .iter()
                .enumerate()
            {
                let dir = shared(&format!("{TRIAL}/{stage}/{cam}"));
                let frames = read_openpose_folder_numbered(&dir).unwrap();
                assert_eq!(frames.len(), 100, "{stage}/{cam}");
                assert!(frames.iter().enumerate().all(|(i, f)| f.0 == i as u64));
                // Usual number of people per frame (pose/cam01 has 3 once).
                let usual = frames
                    .iter()
                    .filter(|f| f.1.people.len() == people[c])
                    .count();
                assert!(usual >= 99, "{stage}/{cam}: {usual}");
                for (_, f) in &frames {
                    for p in &f.people {
                        assert!(p.len() == 25 || p.is_empty());
                    }
                }
            }
        }
        let f =
            read_openpose_folder(&shared(&format!("{TRIAL}/pose-associated/cam01_json"))).unwrap();
        let nose = f[0].people[0][0];
        assert_eq!(
            (nose.x_px, nose.y_px, nose.likelihood),
            (505.232, 431.63, 0.664216)
        );
        // cam03 lost the participant at frame 52 after association: `{}`.
        let f =
            read_openpose_folder(&shared(&format!("{TRIAL}/pose-associated/cam03_json"))).unwrap();
        assert_eq!(f[52].people.len(), 1);
        assert!(f[52].people[0].is_empty());
    }
}

#[cfg(test)]
mod pose2sim_checks {
    //! Numerical checks of the facts in the module docs against Pose2Sim's demo output.

    use super::*;
    use crate::io::axes::{vec_yup_from_zup, vec_zup_from_yup};
    use crate::io::trc::{parse_trc, Trc};
    use calibration::camera::Camera;
    use calibration::rig::CameraRig;
    use glam::{DVec2, DVec3};
    use nalgebra::{DMatrix, Matrix3, Matrix3x4, Vector4};
    use std::path::PathBuf;

    const TRIAL: &str = "S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial";
    const UNFILTERED: &str = "S00_P00_T01_BalancingTrial_0-100.trc";
    const BUTTERWORTH: &str = "S00_P00_T01_BalancingTrial_0-100_filt_butterworth.trc";
    const LIKELIHOOD_THRESHOLD: f64 = 0.3;
    const REPROJ_THRESHOLD_PX: f64 = 15.0;

    fn demo(rel: &str) -> PathBuf {
        crate::test_support::shared_data(&format!("pose2sim-demo/{rel}"))
    }

    type AxisMap = fn(DVec3) -> DVec3;

    struct Demo {
        rig: CameraRig,
        /// Per camera (cam01_json … cam04_json), per frame.
        frames: Vec<Vec<PoseFrame>>,
    }

    fn load() -> Demo {
        let toml = std::fs::read_to_string(demo("S00_Calibration/Calib_qualisys.toml")).unwrap();
        let rig = calibration::pose2sim::rig_from_pose2sim_toml(&toml).unwrap();
        let names: Vec<&str> = rig.cameras.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["cam_01", "cam_02", "cam_03", "cam_04"]);
        let frames = (1..=4)
            .map(|c| {
                let dir = demo(&format!("{TRIAL}/pose-associated/cam0{c}_json"));
                read_openpose_folder(&dir).unwrap()
            })
            .collect();
        Demo { rig, frames }
    }

    fn trc(file: &str) -> Trc {
        let text = std::fs::read_to_string(demo(&format!("{TRIAL}/pose-3d/{file}"))).unwrap();
        parse_trc(&text, file).unwrap()
    }

    /// Detections (camera, x, y, likelihood) of BODY_25B keypoint `kp` at JSON frame `f`.
    fn observations(d: &Demo, f: usize, kp: usize) -> Vec<(usize, f64, f64, f64)> {
        (0..4)
            .filter_map(|c| {
                let k = d.frames[c].get(f)?.people.first()?.get(kp)?;
                k.is_detected().then_some((c, k.x_px, k.y_px, k.likelihood))
            })
            .collect()
    }

    /// Pose2Sim's `P = K [R | t]` (no distortion; `undistort_points = false`).
    fn projection(cam: &Camera) -> Matrix3x4<f64> {
        let pr = cam.projector();
        let k = pr.intrinsics;
        let kk = Matrix3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
        let mut rt = Matrix3x4::zeros();
        for i in 0..3 {
            for j in 0..3 {
                rt[(i, j)] = pr.rotation.col(j)[i];
            }
            rt[(i, 3)] = pr.translation[i];
        }
        kk * rt
    }

    /// Pose2Sim's `weighted_triangulation`: DLT rows scaled by the likelihood, SVD.
    fn weighted_dlt(ps: &[Matrix3x4<f64>], obs: &[(usize, f64, f64, f64)]) -> DVec3 {
        let mut a = DMatrix::zeros(2 * obs.len(), 4);
        for (r, &(c, x, y, w)) in obs.iter().enumerate() {
            for j in 0..4 {
                a[(2 * r, j)] = (ps[c][(0, j)] - x * ps[c][(2, j)]) * w;
                a[(2 * r + 1, j)] = (ps[c][(1, j)] - y * ps[c][(2, j)]) * w;
            }
        }
        let svd = a.svd(false, true);
        let vt = svd.v_t.unwrap();
        let smallest = svd.singular_values.imin();
        let v = vt.row(smallest);
        DVec3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3])
    }

    fn mean_reprojection_px(
        ps: &[Matrix3x4<f64>],
        obs: &[(usize, f64, f64, f64)],
        q: DVec3,
    ) -> f64 {
        let sum: f64 = obs
            .iter()
            .map(|&(c, x, y, _)| {
                let h = ps[c] * Vector4::new(q.x, q.y, q.z, 1.0);
                (DVec2::new(h[0] / h[2], h[1] / h[2]) - DVec2::new(x, y)).length()
            })
            .sum();
        sum / obs.len() as f64
    }

    fn subset(obs: &[(usize, f64, f64, f64)], mask: u32) -> Vec<(usize, f64, f64, f64)> {
        obs.iter()
            .copied()
            .filter(|o| mask & (1 << o.0) != 0)
            .collect()
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// Per (TRC row, marker): the mean of the two smallest reprojection errors over the
    /// cameras above the likelihood threshold, projecting `map(TRC point)` with our camera
    /// model into JSON frame `row + offset`. Pose2Sim kept a point only if the mean error
    /// over the (≥ 2) cameras it used was under 15 px, which bounds this statistic.
    fn best_two_errors(d: &Demo, t: &Trc, map: AxisMap, offset: i64) -> Vec<f64> {
        let mut out = Vec::new();
        for row in 0..t.num_frames() {
            let Ok(f) = usize::try_from(row as i64 + offset) else {
                continue;
            };
            for (name, kp) in POSE2SIM_BODY_25B_MARKERS {
                let world = map(t.at(row, t.marker(name).unwrap()).unwrap());
                let mut e: Vec<f64> = observations(d, f, kp)
                    .into_iter()
                    .filter(|o| o.3 >= LIKELIHOOD_THRESHOLD)
                    .filter_map(|(c, x, y, _)| {
                        let px = d.rig.cameras[c].project(world)?;
                        Some((px - DVec2::new(x, y)).length())
                    })
                    .collect();
                e.sort_by(f64::total_cmp);
                if e.len() >= 2 {
                    out.push(f64::midpoint(e[0], e[1]));
                }
            }
        }
        out
    }

    /// Reprojection errors, over every TRC point, of calibration camera `cam` against the
    /// keypoints of folder `folder` (detections above the likelihood threshold).
    fn camera_errors(d: &Demo, t: &Trc, cam: usize, folder: usize) -> Vec<f64> {
        let mut out = Vec::new();
        for row in 0..t.num_frames() {
            for (name, kp) in POSE2SIM_BODY_25B_MARKERS {
                let world = vec_zup_from_yup(t.at(row, t.marker(name).unwrap()).unwrap());
                let k = d.frames[folder][row].people.first().and_then(|p| p.get(kp));
                if let Some(k) = k.filter(|k| k.likelihood >= LIKELIHOOD_THRESHOLD) {
                    let px = d.rig.cameras[cam].project(world).unwrap();
                    out.push((px - DVec2::new(k.x_px, k.y_px)).length());
                }
            }
        }
        out
    }

    fn permutations4() -> Vec<[usize; 4]> {
        let mut out = Vec::new();
        for code in 0..256_usize {
            let p = [code & 3, (code >> 2) & 3, (code >> 4) & 3, (code >> 6) & 3];
            if (0..4).all(|x| p.contains(&x)) {
                out.push(p);
            }
        }
        out
    }

    #[test]
    fn trc_axes_are_our_yup_mapping_and_rows_are_json_frames() {
        let d = load();
        let t = trc(UNFILTERED);
        assert_eq!(t.marker_names.len(), POSE2SIM_BODY_25B_MARKERS.len());
        for (i, (name, _)) in POSE2SIM_BODY_25B_MARKERS.iter().enumerate() {
            assert_eq!(t.marker_names[i], *name, "TRC column order");
        }
        let right = best_two_errors(&d, &t, vec_zup_from_yup, 0);
        assert_eq!(right.len(), 2100);
        let n = right.len();
        let mut sorted = right.clone();
        sorted.sort_by(f64::total_cmp);
        let (med, p99) = (sorted[n / 2], sorted[n * 99 / 100]);
        assert!(
            med < 10.0 && p99 < REPROJ_THRESHOLD_PX,
            "median {med} p99 {p99}"
        );
        // Other axis hypotheses are hundreds of pixels off.
        let wrong: [(&str, AxisMap); 3] = [
            ("identity", |v| v),
            ("inverse permutation", vec_yup_from_zup),
            ("rotation about X", |v| DVec3::new(v.x, -v.z, v.y)),
        ];
        for (what, map) in wrong {
            let m = median(best_two_errors(&d, &t, map, 0));
            assert!(m > 200.0, "{what}: median {m}");
        }
        // Folder c pairs with calibration camera c: of the 24 pairings, only that one has
        // every camera's median reprojection error small.
        let mut fitting = Vec::new();
        for perm in permutations4() {
            let medians: Vec<f64> = (0..4)
                .map(|c| median(camera_errors(&d, &t, c, perm[c])))
                .collect();
            if medians.iter().all(|m| *m < 20.0) {
                fitting.push((perm, medians));
            }
        }
        assert_eq!(fitting.len(), 1, "{fitting:?}");
        assert_eq!(fitting[0].0, [0, 1, 2, 3]);
        // TRC row r (Frame# r + 1) is JSON frame r: neighbouring frames fit worse.
        for off in [-1, 1] {
            let m = median(best_two_errors(&d, &t, vec_zup_from_yup, off));
            assert!(m > med + 0.5, "offset {off}: {m} vs {med}");
        }
        assert_eq!((t.frame_numbers[0], t.times_secs[0]), (1, 1.0 / 60.0));
    }

    #[test]
    fn unfiltered_trc_is_pose2sims_weighted_dlt_with_camera_dropping() {
        let d = load();
        let ps: Vec<_> = d.rig.cameras.iter().map(projection).collect();
        let t = trc(UNFILTERED);
        let filtered = trc(BUTTERWORTH);
        let (mut exact, mut rejected, mut filtered_far) = (0, 0, 0);
        for row in 0..100 {
            for (name, kp) in POSE2SIM_BODY_25B_MARKERS {
                let m = t.marker(name).unwrap();
                let target = vec_zup_from_yup(t.at(row, m).unwrap());
                let obs = observations(&d, row, kp);
                // The camera subset whose weighted DLT is the TRC point.
                let used = (1u32..16)
                    .filter(|&mask| {
                        let s = subset(&obs, mask);
                        s.len() >= 2 && s.len() == mask.count_ones() as usize
                    })
                    .find(|&mask| {
                        (weighted_dlt(&ps, &subset(&obs, mask)) - target).length() < 1e-9
                    });
                // Pose2Sim's rule: drop detections under the likelihood threshold, then drop
                // 0, 1, 2… more cameras, keeping the subset of least mean reprojection error,
                // until that error is under 15 px; with < 2 cameras left the point is missing
                // (and interpolated later).
                let valid: Vec<_> = obs
                    .iter()
                    .copied()
                    .filter(|o| o.3 >= LIKELIHOOD_THRESHOLD)
                    .collect();
                let mut predicted = None;
                for dropped in 0..=valid.len().saturating_sub(2) {
                    let best = (1u32..16)
                        .filter(|&mask| {
                            let s = subset(&valid, mask);
                            s.len() == mask.count_ones() as usize
                                && s.len() + dropped == valid.len()
                        })
                        .map(|mask| {
                            let s = subset(&valid, mask);
                            (mean_reprojection_px(&ps, &s, weighted_dlt(&ps, &s)), mask)
                        })
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    if let Some((_, mask)) = best.filter(|b| b.0 < REPROJ_THRESHOLD_PX) {
                        predicted = Some(mask);
                        break;
                    }
                }
                assert_eq!(used, predicted, "row {row} {name}");
                if used.is_some() {
                    exact += 1;
                } else {
                    rejected += 1;
                }
                let fm = filtered.at(row, filtered.marker(name).unwrap()).unwrap();
                if (vec_zup_from_yup(fm) - target).length() > 1e-6 {
                    filtered_far += 1;
                }
            }
        }
        // 2094 points are exactly Pose2Sim's triangulation; 6 (the nose at rows 4-8 and 15,
        // seen by 2 cameras at > 65 px) were rejected and interpolated.
        assert_eq!((exact, rejected), (2094, 6));
        // The Butterworth file is not the triangulation.
        assert!(filtered_far > 2000, "{filtered_far}");
    }
}
