//! Reconstructed 3D points as CSV (`points.csv`): one row per point per frame.
//!
//! Columns: `frame,label,x_m,y_m,z_m,sigma_mm,residual_3d_mm,cameras,residuals_px` where
//! `label` is the marker name (empty for an unlabelled point), `sigma_mm` the RMS 1-σ
//! uncertainty `sqrt(trace Σ)` from the triangulation's covariance, `residual_3d_mm` the RMS
//! distance of the point to its rays, `cameras` the `;`-separated names of
//! the cameras used and `residuals_px` their reprojection residuals in the same order.
//! Values are printed with Rust's shortest round-trip formatting.

use std::io::Write;

use crate::reconstruct::labelled::PointFrame;

/// Streams point frames into CSV.
pub struct PointsCsvWriter<'a, W: Write> {
    out: W,
    labels: &'a [String],
    cameras: &'a [String],
}

impl<'a, W: Write> PointsCsvWriter<'a, W> {
    /// Writes the header.
    pub fn new(mut out: W, labels: &'a [String], cameras: &'a [String]) -> std::io::Result<Self> {
        writeln!(
            out,
            "frame,label,x_m,y_m,z_m,sigma_mm,residual_3d_mm,cameras,residuals_px"
        )?;
        Ok(Self {
            out,
            labels,
            cameras,
        })
    }

    /// Writes every point of a frame.
    pub fn write_frame(&mut self, f: &PointFrame) -> std::io::Result<()> {
        for i in 0..f.len() {
            let label = f.labels[i]
                .and_then(|l| self.labels.get(l as usize))
                .map_or("", String::as_str);
            let p = f.positions_m[i];
            let (cams, res) = f.observations(i);
            let names: Vec<&str> = cams
                .iter()
                .map(|c| {
                    self.cameras
                        .get(usize::from(*c))
                        .map_or("?", String::as_str)
                })
                .collect();
            let res: Vec<String> = res.iter().map(ToString::to_string).collect();
            let sigma = f
                .sigma_m(i)
                .map(|s| (s * 1e3).to_string())
                .unwrap_or_default();
            let r3 = f
                .residual_3d_m
                .get(i)
                .map(|r| (f64::from(*r) * 1e3).to_string())
                .unwrap_or_default();
            writeln!(
                self.out,
                "{},{label},{},{},{},{sigma},{r3},{},{}",
                f.frame,
                p.x,
                p.y,
                p.z,
                names.join(";"),
                res.join(";")
            )?;
        }
        Ok(())
    }
}

/// Writes the header and every point of `frames`.
pub fn write_points_csv<W: Write>(
    w: W,
    frames: &[PointFrame],
    labels: &[String],
    cameras: &[String],
) -> std::io::Result<()> {
    let mut csv = PointsCsvWriter::new(w, labels, cameras)?;
    for f in frames {
        csv.write_frame(f)?;
    }
    Ok(())
}
