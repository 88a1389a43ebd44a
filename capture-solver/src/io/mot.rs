//! OpenSim motion files (`.mot`, the "Storage" text format, header version 1) and the
//! `joint_angles.csv` table: a skeleton's coordinates over a take.
//!
//! A `.mot` file as OpenSim writes it (e.g. Gait2354's `subject01_walk1_ik.mot`):
//!
//! ```text
//! <name>
//! version=1
//! nRows=<rows>
//! nColumns=<columns, time included>
//! inDegrees=yes
//! <free comment lines>
//! endheader
//! time<TAB>pelvis_tilt<TAB>…
//! 0.4<TAB>4.84<TAB>…
//! ```
//!
//! Rotational coordinates are in degrees when `inDegrees=yes`, translations in metres, time
//! in seconds. We write `inDegrees=yes` and read either.
//!
//! Coordinate names ([`coordinate_names`]): `<segment>_<dof>`, one per skeleton coordinate,
//! from the joint kind: a free joint gives `_tx _ty _tz` (metres, parent frame) and
//! `_rx _ry _rz`, a ball joint `_rx _ry _rz` — for both the components of the rotation
//! vector (axis × angle, the skeleton's own coordinates; not Euler angles); a hinge or one
//! axis of a universal joint along +X/+Y/+Z is `_rx`/`_ry`/`_rz`, otherwise `_angle` (hinge)
//! or `_r0`/`_r1` (universal); a slider along +X/+Y/+Z is `_tx`/`_ty`/`_tz`, otherwise `_t`.
//! Characters other than ASCII letters, digits and `_` in a segment name become `_`.
//! A joint imported from an OpenSim model (a spatial joint) names its coordinates itself:
//! `knee_angle_r`, as OpenSim's own `.mot` files do.
//! The values are the skeleton's coordinates as they are: the root's translation and
//! rotation are in our Z-up world frame (no conversion to OpenSim's Y-up ground), and a
//! skeleton that is not an OpenSim model's has no OpenSim coordinates to match by name.
//!
//! `joint_angles.csv` holds the same values with the unit in each column name:
//! `time_s,frame,Hips_tx_m,…,LeftHip_rx_deg,…`.

use glam::DVec3;

use super::IoError;
use crate::skeleton::ik::SkeletonTake;
use crate::skeleton::{JointKind, Skeleton};

/// A table of coordinates over time, as a `.mot` file holds it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MotTable {
    /// The file's first line (OpenSim's name of the storage).
    pub name: String,
    /// Whether rotational values are in degrees (`inDegrees=yes`) rather than radians.
    pub in_degrees: bool,
    /// Column labels after `time`.
    pub columns: Vec<String>,
    /// Time of each row, seconds.
    pub time_s: Vec<f64>,
    /// Rows × columns values (rotations in degrees or radians as `in_degrees` says,
    /// translations in metres).
    pub rows: Vec<Vec<f64>>,
}

fn axis_letter(axis: DVec3) -> Option<&'static str> {
    const TOL: f64 = 1e-9;
    [(DVec3::X, "x"), (DVec3::Y, "y"), (DVec3::Z, "z")]
        .into_iter()
        .find(|(a, _)| (axis - *a).length() < TOL)
        .map(|(_, n)| n)
}

/// The suffix of coordinate `k` of a joint kind (see the module doc).
pub fn dof_suffix(kind: &JointKind, k: usize) -> String {
    match kind {
        JointKind::Free | JointKind::Ball => kind.dof_name(k).to_owned(),
        JointKind::Universal { axes } => match axes.get(k).copied().and_then(axis_letter) {
            Some(a) if axes.first() != axes.get(1) => format!("r{a}"),
            _ => format!("r{k}"),
        },
        JointKind::Hinge { axis } => {
            axis_letter(*axis).map_or_else(|| "angle".to_owned(), |a| format!("r{a}"))
        }
        JointKind::Slider { axis } => {
            axis_letter(*axis).map_or_else(|| "t".to_owned(), |a| format!("t{a}"))
        }
        JointKind::Fixed => format!("q{k}"),
        JointKind::Spatial(j) => j
            .coordinates
            .get(k)
            .map_or_else(|| format!("q{k}"), |c| sanitize(&c.name)),
    }
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// One unique name per skeleton coordinate, in coordinate order (see the module doc); a
/// name that sanitizing made equal to an earlier one gets `_<index>` appended.
pub fn coordinate_names(skeleton: &Skeleton) -> Vec<String> {
    let mut names: Vec<String> = Vec::with_capacity(skeleton.dof_count());
    for (s, k) in skeleton.dof_owners() {
        let Some(seg) = skeleton.segments.get(s) else {
            continue;
        };
        // An OpenSim joint's coordinates carry their own (model-wide unique) names.
        let mut name = match &seg.joint.kind {
            JointKind::Spatial(_) => dof_suffix(&seg.joint.kind, k),
            kind => format!("{}_{}", sanitize(&seg.name), dof_suffix(kind, k)),
        };
        if names.contains(&name) {
            name = format!("{name}_{}", names.len());
        }
        names.push(name);
    }
    names
}

/// Whether each skeleton coordinate is an angle, in coordinate order.
pub fn coordinate_is_rotation(skeleton: &Skeleton) -> Vec<bool> {
    skeleton
        .dof_owners()
        .into_iter()
        .map(|(s, k)| {
            skeleton
                .segments
                .get(s)
                .is_some_and(|seg| seg.joint.kind.is_rotation(k))
        })
        .collect()
}

/// The solution as a `.mot` table named `name`: time `f / rate_hz`, rotations in degrees.
pub fn mot_from_solution(
    skeleton: &Skeleton,
    solved: &SkeletonTake,
    rate_hz: f64,
    name: &str,
) -> MotTable {
    let rotation = coordinate_is_rotation(skeleton);
    let frames = solved.frame_count();
    MotTable {
        name: name.to_owned(),
        in_degrees: true,
        columns: coordinate_names(skeleton),
        time_s: (0..frames).map(|f| f as f64 / rate_hz).collect(),
        rows: (0..frames)
            .map(|f| mot_row(solved.frame(f), &rotation))
            .collect(),
    }
}

/// One frame's coordinates (radians, metres) as a row of [`mot_from_solution`] and of
/// `joint_angles.csv`: the coordinates `rotation` marks (see [`coordinate_is_rotation`]) in
/// degrees, the others as they are.
pub fn mot_row(coordinates: &[f64], rotation: &[bool]) -> Vec<f64> {
    coordinates
        .iter()
        .zip(rotation)
        .map(|(&q, &rot)| if rot { q.to_degrees() } else { q })
        .collect()
}

/// The skeleton's coordinates (radians, metres), frames × `skeleton.dof_count()`, from a
/// table whose columns are named as [`coordinate_names`] names them (any order; extra
/// columns are ignored). `what` names the table in errors.
pub fn coordinates_from_mot(
    skeleton: &Skeleton,
    table: &MotTable,
    what: &str,
) -> Result<Vec<f64>, IoError> {
    let names = coordinate_names(skeleton);
    let rotation = coordinate_is_rotation(skeleton);
    let mut columns = Vec::with_capacity(names.len());
    for n in &names {
        let c = table
            .columns
            .iter()
            .position(|c| c == n)
            .ok_or_else(|| IoError::Line {
                what: what.to_owned(),
                line: 1,
                msg: format!("no column {n:?} for the skeleton's coordinate"),
            })?;
        columns.push(c);
    }
    let mut out = Vec::with_capacity(table.rows.len() * names.len());
    for (r, row) in table.rows.iter().enumerate() {
        for (&c, &rot) in columns.iter().zip(&rotation) {
            let v = row.get(c).copied().ok_or_else(|| IoError::Line {
                what: what.to_owned(),
                line: 1,
                msg: format!("row {r} has no column {c}"),
            })?;
            out.push(if rot && table.in_degrees {
                v.to_radians()
            } else {
                v
            });
        }
    }
    Ok(out)
}

/// `.mot` text (header version 1, tab-separated, `inDegrees` as the table says).
pub fn write_mot(table: &MotTable) -> String {
    let mut s = String::new();
    let _ = write_mot_into(&mut s, table);
    s
}

/// [`write_mot`] into any text sink (a file's writer: no copy of the text in memory).
pub fn write_mot_into(s: &mut dyn std::fmt::Write, table: &MotTable) -> std::fmt::Result {
    write_mot_head(s, table, table.rows.len())?;
    for (t, row) in table.time_s.iter().zip(&table.rows) {
        write_mot_row(s, *t, row)?;
    }
    Ok(())
}

/// The header [`write_mot_into`] writes for `table` with `rows` rows (`table.rows` is not
/// read), through the column labels' line: with [`write_mot_row`], a file written a row at
/// a time.
pub fn write_mot_head(
    s: &mut dyn std::fmt::Write,
    table: &MotTable,
    rows: usize,
) -> std::fmt::Result {
    let name = if table.name.trim().is_empty() {
        "Coordinates"
    } else {
        table.name.lines().next().unwrap_or("Coordinates")
    };
    writeln!(s, "{name}")?;
    writeln!(s, "version=1")?;
    writeln!(s, "nRows={rows}")?;
    writeln!(s, "nColumns={}", table.columns.len() + 1)?;
    writeln!(
        s,
        "inDegrees={}",
        if table.in_degrees { "yes" } else { "no" }
    )?;
    s.write_char('\n')?;
    s.write_str("Units are S.I. units (second, meters, Newtons, ...)\n")?;
    if table.in_degrees {
        s.write_str("Angles are in degrees.\n")?;
    } else {
        s.write_str("Angles are in radians.\n")?;
    }
    s.write_char('\n')?;
    s.write_str("endheader\ntime")?;
    for c in &table.columns {
        s.write_char('\t')?;
        s.write_str(c)?;
    }
    s.write_char('\n')
}

/// One row of a `.mot` table: the time, then each value after a tab.
pub fn write_mot_row(s: &mut dyn std::fmt::Write, time_s: f64, row: &[f64]) -> std::fmt::Result {
    write!(s, "{time_s}")?;
    for v in row {
        write!(s, "\t{v}")?;
    }
    s.write_char('\n')
}

/// Parses `.mot`/`.sto` text (header version 1, as OpenSim writes it). `what` names the
/// file in errors. `nRows` and `nColumns`, when present, must match the data.
pub fn parse_mot(text: &str, what: &str) -> Result<MotTable, IoError> {
    let err = |line: usize, msg: String| IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let mut table = MotTable {
        in_degrees: false,
        ..MotTable::default()
    };
    let mut n_rows: Option<usize> = None;
    let mut n_columns: Option<usize> = None;
    let mut first = true;
    let mut ended = false;
    for (no, line) in lines.by_ref() {
        let l = line.trim();
        if l == "endheader" {
            ended = true;
            break;
        }
        if first {
            first = false;
            if !l.contains('=') {
                l.clone_into(&mut table.name);
                continue;
            }
        }
        let Some((key, value)) = l.split_once('=') else {
            continue;
        };
        let count = || {
            value
                .trim()
                .parse::<usize>()
                .map_err(|_| err(no, format!("{key}={value:?} is not a count")))
        };
        match key.trim() {
            "nRows" => n_rows = Some(count()?),
            "nColumns" => n_columns = Some(count()?),
            "inDegrees" => {
                table.in_degrees = match value.trim() {
                    "yes" => true,
                    "no" => false,
                    v => return Err(err(no, format!("inDegrees={v:?}: expected yes or no"))),
                }
            }
            _ => {}
        }
    }
    if !ended {
        return Err(err(text.lines().count(), "no endheader line".into()));
    }
    let (label_line, labels) = loop {
        let Some((no, line)) = lines.next() else {
            return Err(err(text.lines().count(), "no column labels".into()));
        };
        if !line.trim().is_empty() {
            break (no, line);
        }
    };
    let mut labels = labels.split('\t').map(str::trim);
    match labels.next() {
        Some(t) if t.eq_ignore_ascii_case("time") => {}
        other => {
            return Err(err(
                label_line,
                format!("first column is {other:?}, expected \"time\""),
            ))
        }
    }
    table.columns = labels.map(str::to_owned).collect();
    if let Some(n) = n_columns {
        if n != table.columns.len() + 1 {
            return Err(err(
                label_line,
                format!(
                    "nColumns={n} but the labels name {} columns",
                    table.columns.len() + 1
                ),
            ));
        }
    }
    for (no, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let mut values = Vec::with_capacity(table.columns.len() + 1);
        for (c, field) in line.split_whitespace().enumerate() {
            let v = field.parse::<f64>().ok().filter(|v| v.is_finite());
            let label = if c == 0 {
                "time"
            } else {
                table.columns.get(c - 1).map_or("?", String::as_str)
            };
            values.push(
                v.ok_or_else(|| err(no, format!("{label}: {field:?} is not a finite number")))?,
            );
        }
        if values.len() != table.columns.len() + 1 {
            return Err(err(
                no,
                format!(
                    "{} values, expected {}",
                    values.len(),
                    table.columns.len() + 1
                ),
            ));
        }
        table
            .time_s
            .push(values.first().copied().unwrap_or_default());
        table.rows.push(values.get(1..).unwrap_or(&[]).to_vec());
    }
    if let Some(n) = n_rows {
        if n != table.rows.len() {
            return Err(err(
                text.lines().count(),
                format!("nRows={n} but the file has {} rows", table.rows.len()),
            ));
        }
    }
    Ok(table)
}

/// `joint_angles.csv` text: `time_s,frame,<coordinate>_m|_deg,…`, one row per frame,
/// rotations in degrees, translations in metres.
pub fn write_joint_angles_csv(skeleton: &Skeleton, solved: &SkeletonTake, rate_hz: f64) -> String {
    let mut s = String::new();
    let _ = write_joint_angles_csv_into(&mut s, skeleton, solved, rate_hz);
    s
}

/// [`write_joint_angles_csv`] into any text sink.
pub fn write_joint_angles_csv_into(
    s: &mut dyn std::fmt::Write,
    skeleton: &Skeleton,
    solved: &SkeletonTake,
    rate_hz: f64,
) -> std::fmt::Result {
    let table = mot_from_solution(skeleton, solved, rate_hz, "");
    write_joint_angles_head(s, skeleton)?;
    for (f, (t, row)) in table.time_s.iter().zip(&table.rows).enumerate() {
        write_joint_angles_row(s, *t, f, row)?;
    }
    Ok(())
}

/// The column line of [`write_joint_angles_csv_into`].
pub fn write_joint_angles_head(
    s: &mut dyn std::fmt::Write,
    skeleton: &Skeleton,
) -> std::fmt::Result {
    s.write_str("time_s,frame")?;
    for (c, rot) in coordinate_names(skeleton)
        .iter()
        .zip(coordinate_is_rotation(skeleton))
    {
        write!(s, ",{c}_{}", if rot { "deg" } else { "m" })?;
    }
    s.write_char('\n')
}

/// One row of [`write_joint_angles_csv_into`]: time, frame, then the values (degrees and
/// metres, as in a [`mot_from_solution`] row).
pub fn write_joint_angles_row(
    s: &mut dyn std::fmt::Write,
    time_s: f64,
    frame: usize,
    row: &[f64],
) -> std::fmt::Result {
    write!(s, "{time_s},{frame}")?;
    for v in row {
        write!(s, ",{v}")?;
    }
    s.write_char('\n')
}

/// Parses `joint_angles.csv` as a table in degrees: column names lose their `_deg`/`_m`
/// unit suffix. `what` names the file in errors.
pub fn parse_joint_angles_csv(text: &str, what: &str) -> Result<MotTable, IoError> {
    let err = |line: usize, msg: String| IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let header = lines
        .next()
        .map(|(_, l)| l)
        .ok_or_else(|| err(1, "empty file".into()))?;
    let mut labels = header.split(',').map(str::trim);
    if labels.next() != Some("time_s") || labels.next() != Some("frame") {
        return Err(err(
            1,
            "expected the header to start with time_s,frame".into(),
        ));
    }
    let mut table = MotTable {
        in_degrees: true,
        ..MotTable::default()
    };
    for l in labels {
        let name = l
            .strip_suffix("_deg")
            .or_else(|| l.strip_suffix("_m"))
            .ok_or_else(|| err(1, format!("column {l:?} has no unit suffix _deg or _m")))?;
        table.columns.push(name.to_owned());
    }
    for (no, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != table.columns.len() + 2 {
            return Err(err(
                no,
                format!(
                    "{} fields, expected {}",
                    fields.len(),
                    table.columns.len() + 2
                ),
            ));
        }
        let num = |i: usize, label: &str| -> Result<f64, IoError> {
            let f = fields.get(i).copied().unwrap_or_default();
            f.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(no, format!("{label}: {f:?} is not a finite number")))
        };
        table.time_s.push(num(0, "time_s")?);
        if fields
            .get(1)
            .and_then(|f| f.parse::<usize>().ok())
            .is_none()
        {
            return Err(err(no, "frame is not a frame number".into()));
        }
        let mut row = Vec::with_capacity(table.columns.len());
        for (c, label) in table.columns.iter().enumerate() {
            row.push(num(c + 2, label)?);
        }
        table.rows.push(row);
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::ik::{FrameReport, Termination};
    use crate::skeleton::model::tests::chain_file;

    fn solution(skeleton: &Skeleton, frames: usize) -> SkeletonTake {
        let n = skeleton.dof_count();
        SkeletonTake {
            dof_count: n,
            coordinates: (0..frames * n)
                .map(|i| 0.7 * ((i as f64) * 0.37 + 0.1).sin())
                .collect(),
            reports: vec![
                FrameReport {
                    frame: 0,
                    markers_used: 0,
                    rms_m: None,
                    max_m: None,
                    worst_marker: None,
                    iterations: 0,
                    termination: Termination::TooFewMarkers,
                    final_cost: 0.0,
                    cold_start: true,
                };
                frames
            ],
        }
    }

    #[test]
    fn names_follow_the_joint_kinds() {
        let sk = Skeleton::new(&chain_file()).expect("valid");
        let names = coordinate_names(&sk);
        assert_eq!(
            names,
            [
                "root_tx", "root_ty", "root_tz", "root_rx", "root_ry", "root_rz", "a_rx", "a_ry",
                "a_rz", "b_ry", "b_r1", "c_rx", "d_tz"
            ]
        );
    }

    #[test]
    fn mot_and_csv_round_trip_to_the_solution_in_radians() {
        let sk = Skeleton::new(&chain_file()).expect("valid");
        let solved = solution(&sk, 7);
        let table = mot_from_solution(&sk, &solved, 60.0, "solved");
        // Rotations are written in degrees, translations as they are.
        let names = coordinate_names(&sk);
        let rx = names.iter().position(|n| n == "a_rx").expect("a_rx");
        let tx = names.iter().position(|n| n == "root_tx").expect("root_tx");
        assert!((table.rows[3][rx] - solved.frame(3)[rx].to_degrees()).abs() < 1e-12);
        assert_eq!(table.rows[3][tx], solved.frame(3)[tx]);
        let text = write_mot(&table);
        assert!(text.starts_with("solved\nversion=1\nnRows=7\nnColumns=14\ninDegrees=yes\n"));
        assert!(text.contains("endheader\ntime\troot_tx\t"));
        let back = parse_mot(&text, "solved.mot").expect("parses");
        assert_eq!(back, table);
        let q = coordinates_from_mot(&sk, &back, "solved.mot").expect("maps");
        assert_eq!(q.len(), solved.coordinates.len());
        for (a, b) in q.iter().zip(&solved.coordinates) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let csv = write_joint_angles_csv(&sk, &solved, 60.0);
        assert!(csv.starts_with("time_s,frame,root_tx_m,"), "{csv}");
        assert!(csv.contains(",a_rx_deg,"), "{csv}");
        let back = parse_joint_angles_csv(&csv, "joint_angles.csv").expect("parses");
        assert_eq!(back.columns, table.columns);
        let q = coordinates_from_mot(&sk, &back, "joint_angles.csv").expect("maps");
        for (a, b) in q.iter().zip(&solved.coordinates) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn malformed_mot_files_name_the_line() {
        let e = parse_mot("x\nversion=1\nnRows=2\nendheader\ntime\ta\n0\t1\n", "m.mot")
            .expect_err("one row")
            .to_string();
        assert!(e.contains("m.mot") && e.contains("nRows=2"), "{e}");
        let e = parse_mot("x\nendheader\ntime\ta\n0\tz\n", "m.mot")
            .expect_err("bad number")
            .to_string();
        assert!(e.contains("line 4") && e.contains("a:"), "{e}");
        let e = parse_mot("x\nnRows=1\n", "m.mot")
            .expect_err("no endheader")
            .to_string();
        assert!(e.contains("endheader"), "{e}");
    }

    #[test]
    fn reads_opensims_gait2354_ik_result() {
        let path = crate::test_support::shared_data(
            "opensim-gait2354/OutputReference/subject01_walk1_ik.mot",
        );
        let text = std::fs::read_to_string(&path).expect("reads");
        let t = parse_mot(&text, &path.display().to_string()).expect("parses");
        assert_eq!(t.name, "Coordinates");
        assert!(t.in_degrees);
        assert_eq!(t.rows.len(), 73);
        assert_eq!(t.columns.len(), 23);
        assert_eq!(t.columns[0], "pelvis_tilt");
        assert!((t.time_s[0] - 0.4).abs() < 1e-12);
        assert!((t.rows[0][0] - 4.84455933).abs() < 1e-12);
        // Our writer's output parses to the same table.
        assert_eq!(parse_mot(&write_mot(&t), "again").expect("parses"), t);
    }
}
