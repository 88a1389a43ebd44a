//! Reconstructed 3D points as CSV (`points.csv`): one row per point per frame.
//!
//! Columns: `frame,label,x_m,y_m,z_m,cameras,mean_residual_px` where `label` is the marker
//! name (empty for an unlabelled point) and `cameras` the `;`-separated names of the cameras
//! used. Values are printed with Rust's shortest round-trip formatting.

use std::io::Write;

use crate::reconstruct::labelled::PointFrame;

/// Writes the header and every point of `frames`.
pub fn write_points_csv<W: Write>(
    mut w: W,
    frames: &[PointFrame],
    labels: &[String],
    cameras: &[String],
) -> std::io::Result<()> {
    writeln!(w, "frame,label,x_m,y_m,z_m,cameras,mean_residual_px")?;
    for f in frames {
        for i in 0..f.len() {
            let label = f.labels[i]
                .and_then(|l| labels.get(l as usize))
                .map_or("", String::as_str);
            let p = f.positions_m[i];
            let (cams, _) = f.observations(i);
            let names: Vec<&str> = cams
                .iter()
                .map(|c| cameras.get(usize::from(*c)).map_or("?", String::as_str))
                .collect();
            let res = f
                .mean_residual_px(i)
                .map(|r| r.to_string())
                .unwrap_or_default();
            writeln!(
                w,
                "{},{label},{},{},{},{},{res}",
                f.frame,
                p.x,
                p.y,
                p.z,
                names.join(";")
            )?;
        }
    }
    Ok(())
}
