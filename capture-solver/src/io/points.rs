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

/// One row of a points.csv.
struct Row {
    frame: u32,
    label: Option<String>,
    p: glam::DVec3,
    prov: crate::track::take::Provenance,
}

/// Checks the frame numbers of a text take's rows (`(frame, line)` pairs, any order) before a
/// dense take is allocated from them: a run of more than [`super::centroids::MAX_EMPTY_SECS`]
/// at `rate_hz` without a row between two frames that have rows, or a span longer than
/// [`super::centroids::MAX_TAKE_SECS`], is taken for a corrupt frame number and refused,
/// naming its line (a take is dense in memory: one frame 10⁶ makes a million-frame take).
/// A pair with line 0 stands for the take's fixed first frame (no row).
pub fn check_frame_span(
    rows: &[(u64, usize)],
    what: &str,
    rate_hz: f64,
) -> Result<(), super::IoError> {
    let frames_in = |secs: f64| (secs * rate_hz).ceil().max(1.0) as u64;
    let mut sorted: Vec<(u64, usize)> = rows.to_vec();
    sorted.sort_unstable();
    sorted.dedup_by_key(|r| r.0);
    let (Some(&(first, first_line)), Some(&(last, last_line))) = (sorted.first(), sorted.last())
    else {
        return Ok(());
    };
    let most_empty = frames_in(super::centroids::MAX_EMPTY_SECS);
    for pair in sorted.windows(2) {
        let [(a, line_a), (b, line_b)] = [pair[0], pair[1]];
        let empty = b - a - 1;
        if empty > most_empty {
            let previous = if line_a == 0 {
                format!("the take's first frame, {a}")
            } else {
                format!("the previous frame with a row, {a} (line {line_a})")
            };
            return Err(super::IoError::Line {
                what: what.to_owned(),
                line: line_b,
                msg: format!(
                    "frame {b} comes {empty} frames after {previous}: more than an hour at \
                     {rate_hz} Hz without a point, taken for a corrupt frame number"
                ),
            });
        }
    }
    let span = last - first + 1;
    let most = frames_in(super::centroids::MAX_TAKE_SECS);
    if span > most {
        return Err(super::IoError::Line {
            what: what.to_owned(),
            line: last_line,
            msg: format!(
                "frames {first} (line {first_line}) to {last} span {span} frames, more than a day at {rate_hz} Hz ({most} frames)"
            ),
        });
    }
    Ok(())
}

/// Most samples (markers × frames) of the take [`read_points_take`] makes, per row of the
/// file: a take in which fewer than one sample in this many is present is taken for corrupt
/// frame numbers rather than allocated.
pub const MAX_CELLS_PER_ROW: u64 = 1000;

/// Reads a `points.csv` (as `reconstruct` or a take writer makes it) as a take at
/// `rate_hz` (the file carries no rate). Columns are found by name; `frame,label,x_m,y_m,
/// z_m` are required, `residual_3d_mm`, `cameras` and `residuals_px` kept when present.
/// A named row goes to its marker (first appearance order); the k-th unnamed row of a
/// frame goes to slot `*k` (numbered after any `*N` the file names). Cameras written as
/// `#i` set bit `i` of the camera mask; named cameras are counted (mask unknown). Besides
/// [`check_frame_span`]'s bounds, a take with fewer than one present sample in
/// [`MAX_CELLS_PER_ROW`] is refused, naming the line of its last frame.
pub fn read_points_take(
    text: &str,
    what: &str,
    rate_hz: f64,
) -> Result<crate::track::take::MarkerTake, super::IoError> {
    use crate::track::take::{MarkerTake, Provenance};
    let err = |line: usize, msg: String| super::IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| err(1, "empty file: no header".into()))?
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let need = |name: &str| {
        col(name).ok_or_else(|| {
            err(
                1,
                format!(
                    "no column {name:?} (a points.csv has frame,label,x_m,y_m,z_m,…; got {:?})",
                    header.join(",")
                ),
            )
        })
    };
    let (cf, cl, cx, cy, cz) = (
        need("frame")?,
        need("label")?,
        need("x_m")?,
        need("y_m")?,
        need("z_m")?,
    );
    let (cr, cc) = (col("residual_3d_mm"), col("cameras"));
    let cres = col("residuals_px");
    let mut rows = Vec::new();
    let mut frame_lines = Vec::new();
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |c: usize, name: &str| {
            cells
                .get(c)
                .copied()
                .ok_or_else(|| err(n, format!("no {name} cell ({} cells)", cells.len())))
        };
        let num = |c: usize, name: &str| -> Result<f64, super::IoError> {
            let s = cell(c, name)?;
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(n, format!("{name} {s:?} is not a finite number")))
        };
        let frame: u32 = cell(cf, "frame")?
            .parse()
            .map_err(|_| err(n, format!("frame {:?} is not a frame number", cells[cf])))?;
        let label = cell(cl, "label")?;
        let p = glam::DVec3::new(num(cx, "x_m")?, num(cy, "y_m")?, num(cz, "z_m")?);
        let residual_m = match cr.and_then(|c| cells.get(c)).filter(|s| !s.is_empty()) {
            Some(_) => {
                let mm = num(cr.unwrap_or(0), "residual_3d_mm")?;
                Some(single(mm * 1e-3).ok_or_else(|| err(n, out_of_range("residual_3d_mm", mm)))?)
            }
            None => None,
        };
        let cams: Vec<&str> = cc
            .and_then(|c| cells.get(c))
            .map(|s| s.split(';').filter(|c| !c.is_empty()).collect())
            .unwrap_or_default();
        let mask = cams
            .iter()
            .filter_map(|c| c.strip_prefix('#')?.parse::<u32>().ok())
            .filter(|&c| c < 64)
            .fold(0u64, |m, c| m | (1 << c));
        let res: Vec<f64> = match cres.and_then(|c| cells.get(c)) {
            Some(s) => s
                .split(';')
                .filter(|r| !r.is_empty())
                .map(|r| {
                    r.parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| err(n, format!("residuals_px {r:?} is not a finite number")))
                })
                .collect::<Result<_, _>>()?,
            None => Vec::new(),
        };
        let residual_px = match res.len() {
            0 => None,
            k => {
                let mean = res.iter().sum::<f64>() / k as f64;
                Some(single(mean).ok_or_else(|| err(n, out_of_range("residuals_px", mean)))?)
            }
        };
        frame_lines.push((u64::from(frame), n));
        rows.push(Row {
            frame,
            label: (!label.is_empty()).then(|| label.to_owned()),
            p,
            prov: Provenance::Measured {
                cameras: cams.len() as u16,
                camera_mask: mask,
                residual_px,
                residual_m,
            },
        });
    }
    check_frame_span(&frame_lines, what, rate_hz)?;
    let mut names: Vec<String> = Vec::new();
    let mut index = std::collections::HashMap::new();
    // Rows that take an unnamed slot `*N`, per frame: rows without a label and rows whose
    // label the frame already has.
    let mut unnamed_per_frame: std::collections::HashMap<u32, usize> =
        std::collections::HashMap::new();
    let mut labelled: std::collections::HashSet<(u32, &str)> = std::collections::HashSet::new();
    for r in &rows {
        if let Some(l) = &r.label {
            if !index.contains_key(l) {
                index.insert(l.clone(), names.len());
                names.push(l.clone());
            }
            if labelled.insert((r.frame, l.as_str())) {
                continue;
            }
        }
        *unnamed_per_frame.entry(r.frame).or_default() += 1;
    }
    drop(labelled);
    let first = rows.iter().map(|r| r.frame).min().unwrap_or(0);
    let frames = rows
        .iter()
        .map(|r| (r.frame - first) as usize + 1)
        .max()
        .unwrap_or(0);
    // The take is dense (markers × frames samples); rows far apart in frame numbers would
    // otherwise make a few hundred bytes of text a take of gigabytes.
    let markers = names.len() + unnamed_per_frame.values().copied().max().unwrap_or(0);
    let cells = frames as u64 * markers as u64;
    let most_cells = MAX_CELLS_PER_ROW * rows.len() as u64;
    if cells > most_cells {
        let (last, line) = frame_lines.iter().copied().max().unwrap_or((0, 1));
        return Err(err(
            line,
            format!(
                "{} rows make a take of {markers} markers × {frames} frames (to frame {last}): \
                 fewer than one sample in {MAX_CELLS_PER_ROW} present, taken for corrupt frame numbers",
                rows.len()
            ),
        ));
    }
    drop(frame_lines);
    let mut next_star = names
        .iter()
        .filter_map(|n| n.strip_prefix('*')?.parse::<usize>().ok())
        .max()
        .map_or(0, |n| n + 1);
    let mut take = MarkerTake::new(names, frames, rate_hz);
    take.first_frame = first;
    let mut slots: Vec<usize> = Vec::new();
    let mut cursor = (u32::MAX, 0usize);
    for r in rows {
        let f = (r.frame - first) as usize;
        let named = r
            .label
            .as_ref()
            .and_then(|l| index.get(l).copied())
            .filter(|&m| take.position(m, f).is_none());
        let m = if let Some(m) = named {
            m
        } else {
            if cursor.0 != r.frame {
                cursor = (r.frame, 0);
            }
            while slots.len() <= cursor.1 {
                slots.push(take.push_marker(format!("*{next_star}")));
                next_star += 1;
            }
            let m = slots[cursor.1];
            cursor.1 += 1;
            m
        };
        take.set(m, f, r.p, r.prov);
    }
    Ok(take)
}

/// Writes a take as `points.csv`: one row per present sample, frames numbered as the take
/// numbers them; cameras as `#i` from the camera mask, `residual_3d_mm` when known. Filled
/// samples are written too, with empty provenance columns.
pub fn write_take_csv<W: Write>(
    mut w: W,
    take: &crate::track::take::MarkerTake,
) -> std::io::Result<()> {
    use crate::track::take::Provenance;
    writeln!(
        w,
        "frame,label,x_m,y_m,z_m,sigma_mm,residual_3d_mm,cameras,residuals_px"
    )?;
    for f in 0..take.frames {
        for m in 0..take.markers() {
            let Some(p) = take.position(m, f) else {
                continue;
            };
            let (r3, cams) = match take.provenance(m, f) {
                Provenance::Measured {
                    camera_mask,
                    residual_m,
                    ..
                } => (
                    residual_m.map(|r| (f64::from(r) * 1e3).to_string()),
                    (0..64)
                        .filter(|c| camera_mask & (1 << c) != 0)
                        .map(|c| format!("#{c}"))
                        .collect::<Vec<_>>()
                        .join(";"),
                ),
                _ => (None, String::new()),
            };
            writeln!(
                w,
                "{},{},{},{},{},,{},{cams},",
                take.first_frame as usize + f,
                take.names[m],
                p.x,
                p.y,
                p.z,
                r3.unwrap_or_default()
            )?;
        }
    }
    Ok(())
}

/// A figure stored as `f32`; `None` when it does not fit one (a finite `f64` beyond
/// `f32::MAX` would be written back as `inf`).
fn single(v: f64) -> Option<f32> {
    let x = v as f32;
    x.is_finite().then_some(x)
}

fn out_of_range(name: &str, v: f64) -> String {
    format!(
        "{name} {v:e} is out of range (stored as a 32-bit float, at most {:e})",
        f32::MAX
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::take::{MarkerTake, Provenance};
    use glam::DVec3;

    #[test]
    fn a_take_round_trips_through_csv_and_unnamed_rows_get_slots() {
        let mut t = MarkerTake::new(vec!["A".into(), "*0".into()], 3, 100.0);
        t.first_frame = 5;
        let prov = Provenance::Measured {
            cameras: 2,
            camera_mask: 0b1001,
            residual_px: None,
            residual_m: Some(0.000_25),
        };
        t.set(0, 0, DVec3::new(0.1, 0.2, 0.3), prov);
        t.set(1, 2, DVec3::new(1.0, 2.0, 3.0), prov);
        let mut buf = Vec::new();
        write_take_csv(&mut buf, &t).expect("writes");
        let text = String::from_utf8(buf).expect("utf8");
        let back = read_points_take(&text, "t.csv", 100.0).expect("reads");
        assert_eq!(back.names, t.names);
        assert_eq!(back.first_frame, 5);
        assert_eq!(back.position(1, 2), t.position(1, 2));
        assert_eq!(back.provenance(0, 0), prov);
        let anon = "frame,label,x_m,y_m,z_m\n0,,1,0,0\n0,,2,0,0\n1,A,0,0,0\n1,,3,0,0\n";
        let a = read_points_take(anon, "a.csv", 50.0).expect("reads");
        assert_eq!(a.names, ["A", "*0", "*1"]);
        assert_eq!(a.present(), 4);
        assert_eq!(a.position(1, 1), Some(DVec3::new(3.0, 0.0, 0.0)));
    }

    #[test]
    fn rows_an_hour_apart_are_not_a_take_of_millions_of_frames() {
        use std::fmt::Write as _;
        // 48 rows, each gap under the hour check_frame_span allows, spanning 23 hours: read
        // as it stands, 2 markers × 9 936 001 frames (a 776-byte file, gigabytes in memory).
        let mut text = String::from("frame,label,x_m,y_m,z_m\n");
        for i in 0..24 {
            let _ = write!(text, "{},a,0,0,0\n{},b,0,0,0\n", i * 432_000, i * 432_000);
        }
        let e = read_points_take(&text, "p.csv", 120.0).expect_err("sparse");
        let msg = e.to_string();
        assert!(
            msg.contains("p.csv: line 49") && msg.contains("9936001 frames"),
            "{msg}"
        );
        // The same rows a frame apart read.
        let mut dense = String::from("frame,label,x_m,y_m,z_m\n");
        for i in 0..24 {
            let _ = write!(dense, "{i},a,0,0,0\n{i},b,0,0,0\n");
        }
        assert_eq!(
            read_points_take(&dense, "p.csv", 120.0)
                .map(|t| t.frames)
                .ok(),
            Some(24)
        );
    }

    #[test]
    fn a_label_twice_in_a_frame_takes_a_slot_and_counts_toward_the_take_size() {
        let head = "frame,label,x_m,y_m,z_m\n";
        // Frame 0 names A three times: A and two slots; nothing is lost.
        let text = format!("{head}0,A,1,0,0\n0,A,2,0,0\n0,A,3,0,0\n1,A,4,0,0\n");
        let t = read_points_take(&text, "p.csv", 100.0).expect("reads");
        assert_eq!(t.names, ["A", "*0", "*1"]);
        assert_eq!(t.present(), 4);
        // 20 rows of one label in frames 0 and 1, and a row at frame 5000: 10 markers ×
        // 5001 frames is too sparse for 21 rows (it was counted as 1 marker × 5001 frames,
        // read, and refused when written back and read again).
        let mut text = head.to_owned();
        for f in 0..2 {
            for k in 0..10 {
                text += &[f.to_string(), "A".into(), k.to_string(), "0,0\n".into()].join(",");
            }
        }
        text.push_str("5000,A,0,0,0\n");
        let e = read_points_take(&text, "p.csv", 100.0)
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.contains("10 markers × 5001 frames")),
            "{e:?}"
        );
    }

    #[test]
    fn a_bad_cell_names_the_line() {
        let e = read_points_take("frame,label,x_m,y_m,z_m\n0,A,1,nan,0\n", "p.csv", 100.0)
            .expect_err("NaN");
        assert!(e.to_string().contains("p.csv: line 2"), "{e}");
        // A finite figure that a 32-bit float cannot hold would be written back as `inf`.
        let head = "frame,label,x_m,y_m,z_m,sigma_mm,residual_3d_mm,cameras,residuals_px\n";
        let e = read_points_take(&format!("{head}0,A,1,0,0,,2e68,,\n"), "p.csv", 100.0)
            .expect_err("residual beyond f32");
        assert!(
            e.to_string()
                .contains("p.csv: line 2: residual_3d_mm 2e68 is out of range"),
            "{e}"
        );
        let e = read_points_take(
            &format!("{head}0,A,1,0,0,,1,#0;#1,0.2;inf\n"),
            "p.csv",
            100.0,
        )
        .expect_err("infinite view residual");
        assert!(
            e.to_string()
                .contains("p.csv: line 2: residuals_px \"inf\""),
            "{e}"
        );
        let ok = read_points_take(
            &format!("{head}0,A,1,0,0,,1,#0;#1,0.2;0.4\n"),
            "p.csv",
            100.0,
        )
        .expect("a plain row");
        assert_eq!(ok.names, vec!["A".to_owned()]);
        let e = read_points_take("x,y\n", "p.csv", 100.0).expect_err("header");
        assert!(e.to_string().contains("no column \"frame\""), "{e}");
    }
}
