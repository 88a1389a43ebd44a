//! Rigid-body poses as CSV: the solved poses of a prop (`<name>_poses.csv`) and the true
//! poses of a synthetic prop (`truth_prop.csv`).
//!
//! `<name>_poses.csv` columns (units in the names): `frame, time_s, markers` (markers used;
//! 0 where the prop was not found, and the other fields empty), `x_m, y_m, z_m` (the pivot
//! in the world, Z up), `qx, qy, qz, qw` (`world_from_pivot`), `rx_deg, ry_deg, rz_deg`
//! (the same rotation as Euler angles, `R = Rx(rx)·Ry(ry)·Rz(rz)`), `residual_mm` (RMS
//! distance of the markers from their fitted positions), `position_sigma_mm` and
//! `rotation_sigma_deg` (`sqrt(trace)` of the pose covariance's position and rotation blocks).

use std::fmt::Write;

use glam::{DAffine3, DQuat, DVec3, EulerRot};

use super::IoError;
use crate::rigid::{FramePose, RigidBodyDef};

/// Header of the poses CSV.
pub const POSES_HEADER: &str = "frame,time_s,markers,x_m,y_m,z_m,qx,qy,qz,qw,rx_deg,ry_deg,rz_deg,residual_mm,position_sigma_mm,rotation_sigma_deg";

/// Header of `truth_prop.csv`.
pub const TRUTH_HEADER: &str = "frame,time_s,x_m,y_m,z_m,qx,qy,qz,qw";

/// The poses CSV of one prop: one row per frame `first_frame..first_frame + poses.len()`.
pub fn poses_csv(
    def: &RigidBodyDef,
    poses: &[Option<FramePose>],
    first_frame: u32,
    rate_hz: f64,
) -> String {
    let mut out = String::with_capacity(64 + poses.len() * 160);
    out.push_str(POSES_HEADER);
    out.push('\n');
    for (i, pose) in poses.iter().enumerate() {
        let frame = first_frame + i as u32;
        let time = f64::from(frame) / rate_hz;
        match pose {
            None => {
                let _ = writeln!(out, "{frame},{time:.6},0,,,,,,,,,,,,,");
            }
            Some(p) => {
                let (q, x) = p.world_from_pivot(def);
                let (rx, ry, rz) = q.to_euler(EulerRot::XYZ);
                let (rot, pos) = p.pivot_covariance(def);
                // Writing to a String cannot fail.
                let _ = writeln!(
                    out,
                    "{frame},{time:.6},{},{:.6},{:.6},{:.6},{:.8},{:.8},{:.8},{:.8},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5}",
                    p.markers_used(),
                    x.x,
                    x.y,
                    x.z,
                    q.x,
                    q.y,
                    q.z,
                    q.w,
                    rx.to_degrees(),
                    ry.to_degrees(),
                    rz.to_degrees(),
                    p.residual_rms_m * 1e3,
                    pos.trace().max(0.0).sqrt() * 1e3,
                    rot.trace().max(0.0).sqrt().to_degrees(),
                );
            }
        }
    }
    out
}

/// `truth_prop.csv` text: `world_from_prop` per frame from frame 0.
pub fn write_truth_csv(world_from_prop: &[DAffine3], rate_hz: f64) -> String {
    let mut out = String::from(TRUTH_HEADER);
    out.push('\n');
    for (f, w) in world_from_prop.iter().enumerate() {
        let (_, q, t) = w.to_scale_rotation_translation();
        let _ = writeln!(
            out,
            "{f},{:.6},{:.9},{:.9},{:.9},{:.12},{:.12},{:.12},{:.12}",
            f as f64 / rate_hz,
            t.x,
            t.y,
            t.z,
            q.x,
            q.y,
            q.z,
            q.w
        );
    }
    out
}

/// Reads `truth_prop.csv`: the rotation and translation of `world_from_prop` per frame, in
/// frame order from frame 0. `what` names the file in errors.
pub fn read_truth_csv(text: &str, what: &str) -> Result<Vec<(DQuat, DVec3)>, IoError> {
    let err = |line: usize, msg: String| IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == TRUTH_HEADER => {}
        _ => return Err(err(1, format!("expected the header {TRUTH_HEADER:?}"))),
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| err(i + 1, format!("not a number: {e}")))?;
        if v.len() != 9 || !v.iter().all(|x| x.is_finite()) {
            return Err(err(i + 1, "expected 9 finite fields".into()));
        }
        if v[0] as usize != out.len() {
            return Err(err(
                i + 1,
                format!("frame {} where {} was expected", v[0], out.len()),
            ));
        }
        let q = DQuat::from_xyzw(v[5], v[6], v[7], v[8]);
        if (q.length() - 1.0).abs() > 1e-6 {
            return Err(err(i + 1, "the quaternion is not a unit quaternion".into()));
        }
        out.push((q.normalize(), DVec3::new(v[2], v[3], v[4])));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_columns_are_x_then_y_then_z() {
        let (a, b, c) = (0.3, -0.2, 1.1);
        let q = DQuat::from_rotation_x(a) * DQuat::from_rotation_y(b) * DQuat::from_rotation_z(c);
        let (x, y, z) = q.to_euler(EulerRot::XYZ);
        assert!((x - a).abs() < 1e-12 && (y - b).abs() < 1e-12 && (z - c).abs() < 1e-12);
    }

    #[test]
    fn truth_reads_back_and_errors_name_the_line() {
        let w = vec![
            DAffine3::from_rotation_translation(DQuat::from_rotation_z(0.5), DVec3::X),
            DAffine3::from_rotation_translation(DQuat::from_rotation_x(-0.5), DVec3::Y),
        ];
        let text = write_truth_csv(&w, 100.0);
        let back = read_truth_csv(&text, "t.csv").expect("reads");
        assert_eq!(back.len(), 2);
        assert!((back[1].1 - DVec3::Y).length() < 1e-9);
        let broken = format!("{TRUTH_HEADER}\n0,0,1,2,3,0,0,0,NaN\n");
        let e = read_truth_csv(&broken, "t.csv").expect_err("nan");
        assert!(e.to_string().contains("t.csv: line 2"), "{e}");
    }
}
