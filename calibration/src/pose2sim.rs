//! Import and export of Pose2Sim's calibration TOML.
//!
//! One table per camera: `name`, `size = [w, h]`, `matrix` (3×3 K), `distortions`
//! (`[k1, k2, p1, p2]`, optionally `k3`), `rotation` (Rodrigues, `camera_from_world`),
//! `translation` (metres, `camera_from_world`), `fisheye`; plus a `[metadata]` table.

use toml::{Table, Value};

use crate::camera::{Camera, Intrinsics};
use crate::error::RigError;
use crate::rig::CameraRig;

fn numbers(table: &Table, camera: &str, field: &'static str) -> Result<Vec<f64>, RigError> {
    let bad = |what: &str| RigError::Invalid {
        camera: camera.to_owned(),
        field,
        what: what.to_owned(),
    };
    let value = table.get(field).ok_or_else(|| bad("is missing"))?;
    let array = value.as_array().ok_or_else(|| bad("is not an array"))?;
    let mut out = Vec::new();
    for v in array {
        match v {
            Value::Float(x) => out.push(*x),
            Value::Integer(i) => out.push(*i as f64),
            Value::Array(row) => {
                for x in row {
                    match x {
                        Value::Float(x) => out.push(*x),
                        Value::Integer(i) => out.push(*i as f64),
                        _ => return Err(bad("holds a non-number")),
                    }
                }
            }
            _ => return Err(bad("holds a non-number")),
        }
    }
    Ok(out)
}

fn fixed<const N: usize>(
    v: &[f64],
    camera: &str,
    field: &'static str,
) -> Result<[f64; N], RigError> {
    v.try_into().map_err(|_| RigError::Invalid {
        camera: camera.to_owned(),
        field,
        what: format!("has {} numbers, expected {N}", v.len()),
    })
}

/// Parses a Pose2Sim calibration TOML into a validated rig. Cameras keep the file's order.
pub fn rig_from_pose2sim_toml(text: &str) -> Result<CameraRig, RigError> {
    let table: Table = text.parse().map_err(|e: toml::de::Error| {
        let (line, column) = e.span().map_or((0, 0), |s| line_column(text, s.start));
        RigError::Parse {
            line,
            column,
            what: e.message().to_owned(),
        }
    })?;
    let mut cameras = Vec::new();
    for (key, value) in &table {
        if key == "metadata" {
            continue;
        }
        let Some(cam) = value.as_table() else {
            continue;
        };
        let name = cam
            .get("name")
            .and_then(Value::as_str)
            .unwrap_or(key)
            .to_owned();
        if cam.get("fisheye").and_then(Value::as_bool) == Some(true) {
            return Err(RigError::Invalid {
                camera: name,
                field: "fisheye",
                what: "is true; fisheye lenses are not supported".into(),
            });
        }
        let size = fixed::<2>(&numbers(cam, &name, "size")?, &name, "size")?;
        let k = fixed::<9>(&numbers(cam, &name, "matrix")?, &name, "matrix")?;
        let dist = numbers(cam, &name, "distortions")?;
        if !(4..=5).contains(&dist.len()) {
            return Err(RigError::Invalid {
                camera: name,
                field: "distortions",
                what: format!("has {} numbers, expected 4 or 5", dist.len()),
            });
        }
        let rvec = fixed::<3>(&numbers(cam, &name, "rotation")?, &name, "rotation")?;
        let tvec = fixed::<3>(&numbers(cam, &name, "translation")?, &name, "translation")?;
        if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(RigError::Invalid {
                camera: name,
                field: "matrix",
                what: "must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)".into(),
            });
        }
        let image_size_px = size_px(size, &name)?;
        cameras.push(Camera::from_opencv(
            name,
            image_size_px,
            Intrinsics {
                fx: k[0],
                fy: k[4],
                cx: k[2],
                cy: k[5],
            },
            &dist,
            rvec,
            tvec,
        ));
    }
    let rig = CameraRig::new(cameras);
    rig.validate()?;
    Ok(rig)
}

fn size_px(size: [f64; 2], camera: &str) -> Result<[u32; 2], RigError> {
    let mut out = [0_u32; 2];
    for (o, s) in out.iter_mut().zip(size) {
        if !(s.is_finite() && s >= 1.0 && s.fract() == 0.0 && s <= f64::from(u32::MAX)) {
            return Err(RigError::Invalid {
                camera: camera.to_owned(),
                field: "size",
                what: format!("must be whole positive pixel counts, got {size:?}"),
            });
        }
        *o = s as u32;
    }
    Ok(out)
}

fn line_column(text: &str, byte: usize) -> (usize, usize) {
    let before = text.get(..byte).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// Writes a rig as Pose2Sim calibration TOML (k3 is written as a fifth distortion value only
/// when non-zero, since Pose2Sim's own files carry four).
pub fn rig_to_pose2sim_toml(rig: &CameraRig) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    for cam in &rig.cameras {
        let (rvec, tvec) = cam.to_opencv_rvec_tvec();
        let i = cam.intrinsics;
        let d = cam.distortion;
        let dist = if d.k3 == 0.0 {
            format!("[ {:?}, {:?}, {:?}, {:?}]", d.k1, d.k2, d.p1, d.p2)
        } else {
            format!(
                "[ {:?}, {:?}, {:?}, {:?}, {:?}]",
                d.k1, d.k2, d.p1, d.p2, d.k3
            )
        };
        let key = toml_key(&cam.name);
        // Writing into a String cannot fail.
        let _ = write!(
            out,
            "[{key}]\nname = {name}\nsize = [ {w:?}, {h:?}]\nmatrix = [ [ {fx:?}, 0.0, {cx:?}], [ 0.0, {fy:?}, {cy:?}], [ 0.0, 0.0, 1.0]]\ndistortions = {dist}\nrotation = [ {r0:?}, {r1:?}, {r2:?}]\ntranslation = [ {t0:?}, {t1:?}, {t2:?}]\nfisheye = false\n\n",
            name = Value::String(cam.name.clone()),
            w = f64::from(cam.image_size_px[0]),
            h = f64::from(cam.image_size_px[1]),
            fx = i.fx,
            fy = i.fy,
            cx = i.cx,
            cy = i.cy,
            r0 = rvec[0],
            r1 = rvec[1],
            r2 = rvec[2],
            t0 = tvec[0],
            t1 = tvec[1],
            t2 = tvec[2],
        );
    }
    out.push_str("[metadata]\nadjusted = false\nerror = 0.0\n");
    out
}

fn toml_key(name: &str) -> String {
    if !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        name.to_owned()
    } else {
        Value::String(name.to_owned()).to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn qualisys_toml() -> String {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/data/pose2sim-demo/S00_Calibration/Calib_qualisys.toml");
        std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("shared data is absent ({}: {e})", path.display()))
    }

    #[test]
    fn loads_and_round_trips_the_qualisys_calibration() {
        let text = qualisys_toml();
        let rig = rig_from_pose2sim_toml(&text).expect("loads");
        assert_eq!(rig.cameras.len(), 4);
        assert_eq!(rig.cameras[0].name, "cam_01");
        assert_eq!(rig.cameras[0].image_size_px, [1088, 1920]);
        assert_eq!(rig.cameras[0].intrinsics.fx, 1681.244873046875);
        let (rvec, tvec) = rig.cameras[0].to_opencv_rvec_tvec();
        let want = [1.6882754799999993, 1.0483220499999997, -0.41955852000000016];
        for k in 0..3 {
            assert!((rvec[k] - want[k]).abs() < 1e-14);
        }
        assert!((tvec[0] - 0.3211048899999996).abs() < 1e-14);
        let again = rig_from_pose2sim_toml(&rig_to_pose2sim_toml(&rig)).expect("reloads");
        for (a, b) in rig.cameras.iter().zip(&again.cameras) {
            assert_eq!(a.name, b.name);
            assert_eq!(a.intrinsics, b.intrinsics);
            assert_eq!(a.distortion, b.distortion);
            let p = glam::DVec3::new(0.2, 0.1, 0.9);
            let (pa, pb) = (a.project(p), b.project(p));
            if let (Some(pa), Some(pb)) = (pa, pb) {
                assert!((pa - pb).length() < 1e-9);
            }
        }
    }

    #[test]
    fn malformed_toml_names_line_and_field() {
        let text = qualisys_toml();
        let e = rig_from_pose2sim_toml(&text.replacen("matrix = [", "matrix = ", 1))
            .expect_err("broken");
        assert!(matches!(e, RigError::Parse { line: 4, .. }), "{e}");
        let e = rig_from_pose2sim_toml(&text.replacen(
            "rotation = [ 1.688",
            "rotation = [ 2, 1.688",
            1,
        ))
        .expect_err("four numbers");
        assert!(e.to_string().contains("field rotation"), "{e}");
        let e = rig_from_pose2sim_toml(&text.replacen("distortions", "distorsions", 1))
            .expect_err("missing");
        assert!(
            e.to_string().contains("cam_01") && e.to_string().contains("distortions"),
            "{e}"
        );
        for cut in (0..text.len()).step_by(13) {
            let _ = rig_from_pose2sim_toml(&text[..cut]);
        }
    }
}
