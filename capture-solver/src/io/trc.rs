//! OpenSim TRC marker files: a strict reader and an exact writer.
//!
//! # The format
//!
//! TRC is tab-separated text. Five header lines, then one row per frame (`⇥` is a tab):
//!
//! ```text
//! PathFileType⇥4⇥(X/Y/Z)⇥walk.trc
//! DataRate⇥CameraRate⇥NumFrames⇥NumMarkers⇥Units⇥OrigDataRate⇥OrigDataStartFrame⇥OrigNumFrames
//! 60⇥60⇥2⇥2⇥mm⇥60⇥1⇥2
//! Frame#⇥Time⇥RHip⇥⇥⇥LHip
//! ⇥⇥X1⇥Y1⇥Z1⇥X2⇥Y2⇥Z2
//!
//! 1⇥0⇥617.2⇥1055.3⇥170.8⇥639.6⇥1044.3⇥-88.9
//! 2⇥0.0166667⇥618.0⇥1053.2⇥168.5⇥⇥⇥
//! ```
//!
//! * Line 1 starts with `PathFileType`; the rest (version, `(X/Y/Z)`, a file name) is not
//!   used. Pose2Sim's LSTM output separates it with spaces instead of tabs, so it is only
//!   checked for the keyword.
//! * Lines 2 and 3 are header names and their values. `DataRate`, `NumFrames`,
//!   `NumMarkers` and `Units` are required; the others are read past.
//! * Line 4 holds `Frame#`, `Time` and then every marker name in the first of its three
//!   columns. Line 5 labels the coordinate columns (`X1 Y1 Z1 X2 …`).
//! * Each data row holds the frame number, the time in seconds and three numbers per marker.
//!   Three blank cells are a missing sample. Blank lines between rows (OpenSim writes one
//!   after line 5) are skipped, and trailing blank cells after the last marker (OpenSim ends
//!   rows with a tab) are allowed.
//!
//! # Units and axes
//!
//! `Units` is `mm`, `cm` or `m` (case-insensitive); [`Trc::positions`] are converted to
//! **metres** on reading but keep the **file's axes**. OpenSim (and Pose2Sim, which writes
//! its triangulation in the same Y-up convention) put Y up; [`Trc::at_zup`] converts to our
//! Z-up world through [`crate::io::axes::vec_zup_from_yup`], the only sanctioned mapping.
//!
//! # Strictness
//!
//! The reader never panics. It rejects, with the line (and the column or marker) at fault:
//! a missing or unparsable header value, a marker count on line 4 that differs from
//! `NumMarkers`, duplicate marker names, rows with too few or too many cells, a number that
//! does not parse or is not finite (`NaN`, `inf`), a marker with only some of its three cells
//! blank, a row count that differs from `NumFrames` (a truncated file), and frame numbers
//! that do not count up by one from row to row (descending, repeated or skipping: rows are
//! read as consecutive frames, so a gap would shift every later frame in time; a frame
//! without data is a row with its markers blank).
//!
//! # Writing
//!
//! [`write_trc`] writes OpenSim's layout (including the blank line after line 5, and the tab
//! that ends lines 4, 5 and every data row) with
//! Rust's shortest round-trip number formatting, so `parse_trc(&write_trc(&t, u))` gives `t`
//! back exactly for any `t` with finite numbers that was read from a file in the same unit
//! (or any `t` at all in [`TrcUnits::M`]). Non-finite coordinates are written as missing.
//!
//! The final tab matters: OpenSim's tokenizer (`FileAdapter::tokenize`) drops the empty cell
//! after a line's last tab, so a row whose last marker is missing and that ended in its three
//! blank cells' tabs would count `2 + 3 × markers − 1` cells, and OpenSim refuses it
//! ("Expected = 125. Received = 124"). With the final tab every row has `2 + 3 × markers`
//! cells for OpenSim, and one empty trailing cell more for a plain split on tabs, which
//! [`parse_trc`] accepts.

use std::collections::HashSet;
use std::fmt::Write as _;

use glam::DVec3;

use crate::io::axes::vec_zup_from_yup;
use crate::io::IoError;

/// A TRC file's content: marker trajectories in the file's axes, in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct Trc {
    /// `DataRate`, frames per second.
    pub rate_hz: f64,
    /// Metres per file unit (`0.001` for `mm`, `1` for `m`) of the file this came from.
    pub units_m_per_unit: f64,
    /// Marker names, in column order.
    pub marker_names: Vec<String>,
    /// The `Frame#` column, one per frame.
    pub frame_numbers: Vec<u32>,
    /// The `Time` column in seconds, one per frame.
    pub times_secs: Vec<f64>,
    /// frames × markers, in the FILE's axes (Y up) and METRES; None = missing
    pub positions: Vec<Option<DVec3>>,
}

/// The length unit [`write_trc`] writes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrcUnits {
    /// Millimetres (`mm`), OpenSim's usual unit.
    Mm,
    /// Metres (`m`), Pose2Sim's unit.
    M,
}

impl TrcUnits {
    /// The `Units` header value.
    pub fn label(self) -> &'static str {
        match self {
            Self::Mm => "mm",
            Self::M => "m",
        }
    }

    /// File units per metre (the factor a metre value is multiplied by when written).
    pub fn units_per_m(self) -> f64 {
        match self {
            Self::Mm => 1000.0,
            Self::M => 1.0,
        }
    }
}

impl Trc {
    /// Number of frames (rows).
    pub fn num_frames(&self) -> usize {
        self.frame_numbers.len()
    }

    /// Number of markers.
    pub fn num_markers(&self) -> usize {
        self.marker_names.len()
    }

    /// The index of the marker called `name` (exact, case-sensitive match).
    pub fn marker(&self, name: &str) -> Option<usize> {
        self.marker_names.iter().position(|n| n == name)
    }

    /// The position of `marker` at `frame` in the file's axes, metres; `None` if the sample
    /// is missing or either index is out of range.
    pub fn at(&self, frame: usize, marker: usize) -> Option<DVec3> {
        if marker >= self.marker_names.len() {
            return None;
        }
        let i = frame
            .checked_mul(self.marker_names.len())?
            .checked_add(marker)?;
        self.positions.get(i).copied().flatten()
    }

    /// positions converted to our Z-up world via io::axes
    ///
    /// [`Trc::at`] mapped through [`vec_zup_from_yup`]; valid for Y-up files (OpenSim,
    /// Pose2Sim).
    pub fn at_zup(&self, frame: usize, marker: usize) -> Option<DVec3> {
        self.at(frame, marker).map(vec_zup_from_yup)
    }
}

/// Cells of a tab-separated line, trimmed of surrounding blanks.
fn cells(line: &str) -> Vec<&str> {
    line.split('\t').map(str::trim).collect()
}

fn unit_from_label(label: &str) -> Option<(f64, f64)> {
    // (metres per unit, units per metre): converting by division with the exact integer
    // factor keeps values read from a file exactly reproducible by the writer.
    match label.to_ascii_lowercase().as_str() {
        "mm" => Some((0.001, 1000.0)),
        "cm" => Some((0.01, 100.0)),
        "m" => Some((1.0, 1.0)),
        _ => None,
    }
}

/// Parses the text of a TRC file. `what` names the file in errors.
pub fn parse_trc(text: &str, what: &str) -> Result<Trc, IoError> {
    let err = |line: usize, msg: String| IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    let mut lines = text
        .split('\n')
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .enumerate()
        .map(|(i, l)| (i + 1, l));
    let mut header = |n: usize, expect: &str| {
        lines.next().map(|(_, l)| l).ok_or_else(|| {
            err(
                n,
                format!("the file ends before header line {n} ({expect})"),
            )
        })
    };

    // Line 1.
    let l1 = header(1, "PathFileType")?;
    if l1.split_whitespace().next() != Some("PathFileType") {
        return Err(err(
            1,
            "expected a TRC file starting with 'PathFileType'".into(),
        ));
    }

    // Lines 2 and 3.
    let names = cells(header(2, "header names")?);
    let values = cells(header(3, "header values")?);
    let value_of = |key: &str| header_value(&names, &values, key, what);
    let count_of = |key: &str| {
        let v = value_of(key)?;
        v.parse::<usize>()
            .map_err(|_| err(3, format!("{key} '{v}' is not a whole number")))
    };
    let rate_text = value_of("DataRate")?;
    let rate_hz = rate_text
        .parse::<f64>()
        .ok()
        .filter(|r| r.is_finite() && *r > 0.0)
        .ok_or_else(|| {
            err(
                3,
                format!("DataRate '{rate_text}' is not a positive number"),
            )
        })?;
    let num_frames = count_of("NumFrames")?;
    let num_markers = count_of("NumMarkers")?;
    let units_text = value_of("Units")?;
    let (m_per_unit, units_per_m) = unit_from_label(units_text)
        .ok_or_else(|| err(3, format!("Units '{units_text}' is not mm, cm or m")))?;

    // Line 4: marker names in every third column from column 3.
    let l4 = cells(header(4, "Frame# Time and marker names")?);
    if l4.first() != Some(&"Frame#") || l4.get(1) != Some(&"Time") {
        return Err(err(
            4,
            "expected 'Frame#' and 'Time' in columns 1 and 2".into(),
        ));
    }
    let mut marker_names: Vec<String> = Vec::new();
    for (j, cell) in l4.iter().enumerate().skip(2) {
        let k = j - 2;
        if k % 3 == 0 {
            if !cell.is_empty() {
                if marker_names.len() != k / 3 {
                    return Err(err(
                        4,
                        format!(
                            "marker {} has no name (column {})",
                            marker_names.len() + 1,
                            3 + 3 * marker_names.len()
                        ),
                    ));
                }
                marker_names.push((*cell).to_owned());
            }
        } else if !cell.is_empty() {
            return Err(err(
                4,
                format!(
                    "unexpected '{cell}' in column {} (names sit every third column)",
                    j + 1
                ),
            ));
        }
    }
    if marker_names.len() != num_markers {
        return Err(err(
            4,
            format!(
                "line 3 says NumMarkers = {num_markers} but line 4 names {} markers",
                marker_names.len()
            ),
        ));
    }
    let mut seen = HashSet::new();
    for name in &marker_names {
        if !seen.insert(name.as_str()) {
            return Err(err(4, format!("marker name '{name}' appears twice")));
        }
    }

    // Line 5: coordinate labels, three per marker.
    let l5 = cells(header(5, "coordinate labels")?);
    let labels = l5.iter().skip(2).filter(|c| !c.is_empty()).count();
    if labels != 3 * num_markers {
        return Err(err(
            5,
            format!(
                "{labels} coordinate labels for {num_markers} markers (expected {})",
                3 * num_markers
            ),
        ));
    }

    // Data rows.
    let width = 2 + 3 * num_markers;
    let mut frame_numbers = Vec::new();
    let mut times_secs = Vec::new();
    let mut positions = Vec::new();
    let mut last_line = 5;
    for (n, line) in lines {
        last_line = n;
        if line.trim().is_empty() {
            continue;
        }
        if frame_numbers.len() == num_frames {
            return Err(err(
                n,
                format!("more rows than the header's NumFrames = {num_frames}"),
            ));
        }
        let row = cells(line);
        let used = row.iter().rposition(|c| !c.is_empty()).map_or(0, |i| i + 1);
        if row.len() < width || used > width {
            return Err(err(
                n,
                format!(
                    "row has {} columns, expected {width} (2 + 3 × {num_markers} markers)",
                    if used > width { used } else { row.len() }
                ),
            ));
        }
        let frame_text = row[0];
        let frame = parse_frame_number(frame_text).ok_or_else(|| {
            err(
                n,
                format!("column 1: frame number '{frame_text}' is invalid"),
            )
        })?;
        if let Some(&previous) = frame_numbers.last() {
            if frame <= previous {
                return Err(err(
                    n,
                    format!(
                        "column 1: frame {frame} after frame {previous}: frame numbers must increase (frames in descending order or repeated)"
                    ),
                ));
            }
            if frame != previous + 1 {
                return Err(err(
                    n,
                    format!(
                        "column 1: frame {frame} after frame {previous} skips {} frames: rows are consecutive frames (a frame without data is a row with blank markers)",
                        frame - previous - 1
                    ),
                ));
            }
        }
        let time_text = row[1];
        let time = time_text
            .parse::<f64>()
            .ok()
            .filter(|t| t.is_finite())
            .ok_or_else(|| err(n, format!("column 2: time '{time_text}' is not a number")))?;
        for (m, name) in marker_names.iter().enumerate() {
            let c = 2 + 3 * m;
            let xyz = [row[c], row[c + 1], row[c + 2]];
            let blank = xyz.iter().filter(|s| s.is_empty()).count();
            if blank == 3 {
                positions.push(None);
                continue;
            }
            if blank != 0 {
                return Err(err(
                    n,
                    format!(
                        "columns {}-{} (marker '{name}'): some but not all of X, Y, Z are blank",
                        c + 1,
                        c + 3
                    ),
                ));
            }
            let mut v = [0.0; 3];
            for (axis, (s, out)) in xyz.iter().zip(&mut v).enumerate() {
                *out = s
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        err(
                            n,
                            format!(
                                "column {} (marker '{name}' {}): '{s}' is not a finite number",
                                c + axis + 1,
                                ["X", "Y", "Z"][axis]
                            ),
                        )
                    })?;
            }
            positions.push(Some(DVec3::from_array(v) / units_per_m));
        }
        frame_numbers.push(frame);
        times_secs.push(time);
    }
    if frame_numbers.len() != num_frames {
        return Err(err(
            last_line + 1,
            format!(
                "truncated: the header's NumFrames = {num_frames} but the file has {} rows",
                frame_numbers.len()
            ),
        ));
    }
    Ok(Trc {
        rate_hz,
        units_m_per_unit: m_per_unit,
        marker_names,
        frame_numbers,
        times_secs,
        positions,
    })
}

/// The value under header name `key` (line 2) on line 3.
fn header_value<'a>(
    names: &[&str],
    values: &[&'a str],
    key: &str,
    what: &str,
) -> Result<&'a str, IoError> {
    let err = |line: usize, msg: String| IoError::Line {
        what: what.to_owned(),
        line,
        msg,
    };
    let i = names
        .iter()
        .position(|n| *n == key)
        .ok_or_else(|| err(2, format!("header '{key}' is missing")))?;
    match values.get(i) {
        Some(v) if !v.is_empty() => Ok(v),
        _ => Err(err(3, format!("no value for '{key}' (column {})", i + 1))),
    }
}

/// A frame number: a non-negative integer, also accepted as an integral decimal (`12.0`).
fn parse_frame_number(s: &str) -> Option<u32> {
    if let Ok(f) = s.parse::<u32>() {
        return Some(f);
    }
    let x = s.parse::<f64>().ok()?;
    (x.is_finite() && x.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&x))
        .then_some(x as u32)
}

/// The next representable f64 towards +∞ (`f64::next_up`, which needs Rust 1.86).
fn next_up(x: f64) -> f64 {
    if x.is_nan() || x == f64::INFINITY {
        return x;
    }
    if x == 0.0 {
        return f64::from_bits(1);
    }
    let bits = x.to_bits();
    f64::from_bits(if x > 0.0 { bits + 1 } else { bits - 1 })
}

/// The next representable f64 towards −∞.
fn next_down(x: f64) -> f64 {
    -next_up(-x)
}

/// The file-unit value to print for a metre value `m`: the double `u` nearest `m · k`
/// for which the reader's `u / k` gives `m` back, when one exists within a few ulps.
fn to_file_units(m: f64, units_per_m: f64) -> f64 {
    let u = m * units_per_m;
    if units_per_m == 1.0 || u / units_per_m == m {
        return u;
    }
    let (mut up, mut down) = (u, u);
    for _ in 0..4 {
        up = next_up(up);
        down = next_down(down);
        if up / units_per_m == m {
            return up;
        }
        if down / units_per_m == m {
            return down;
        }
    }
    u
}

/// Marker names with tabs and line breaks (which would break the layout) made spaces.
fn clean_name(name: &str) -> String {
    name.replace(['\t', '\n', '\r'], " ")
}

/// Writes `trc` as TRC text in `units`. See the module docs for the round-trip guarantee.
pub fn write_trc(trc: &Trc, units: TrcUnits) -> String {
    let n_markers = trc.marker_names.len();
    let n_frames = trc.frame_numbers.len();
    let k = units.units_per_m();
    let mut s = String::new();
    // `write!` into a String cannot fail; the results are ignored on that ground.
    let _ = writeln!(s, "PathFileType\t4\t(X/Y/Z)\tcapture-solver.trc");
    let _ = writeln!(
        s,
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
    );
    let start = trc.frame_numbers.first().copied().unwrap_or(1);
    let _ = writeln!(
        s,
        "{r}\t{r}\t{n_frames}\t{n_markers}\t{}\t{r}\t{start}\t{n_frames}",
        units.label(),
        r = trc.rate_hz
    );
    s.push_str("Frame#\tTime");
    for name in &trc.marker_names {
        let _ = write!(s, "\t{}\t\t", clean_name(name));
    }
    // Lines 4 and 5 and every data row end with a tab, as OpenSim writes them (see the
    // module docs: OpenSim does not count the empty cell after a row's last tab).
    s.push_str("\t\n\t");
    for m in 1..=n_markers {
        let _ = write!(s, "\tX{m}\tY{m}\tZ{m}");
    }
    s.push_str("\t\n\n");
    for (f, frame) in trc.frame_numbers.iter().enumerate() {
        let time = trc.times_secs.get(f).copied().unwrap_or(0.0);
        let _ = write!(s, "{frame}\t{time}");
        for m in 0..n_markers {
            match trc.at(f, m).filter(|p| p.is_finite()) {
                Some(p) => {
                    let _ = write!(
                        s,
                        "\t{}\t{}\t{}",
                        to_file_units(p.x, k),
                        to_file_units(p.y, k),
                        to_file_units(p.z, k)
                    );
                }
                None => s.push_str("\t\t\t"),
            }
        }
        s.push_str("\t\n");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn shared(rel: &str) -> PathBuf {
        crate::test_support::shared_data(rel)
    }

    fn read(rel: &str) -> (String, Trc) {
        let p = shared(rel);
        let text = std::fs::read_to_string(&p).unwrap();
        let trc = parse_trc(&text, rel).unwrap_or_else(|e| panic!("{e}"));
        (text, trc)
    }

    const BALANCING: &str =
        "pose2sim-demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial/pose-3d";
    const STATIC: &str = "pose2sim-demo/S00_P00_SingleParticipant/S00_P00_T00_StaticTrial/pose-3d";

    fn line_of(e: &IoError) -> usize {
        match e {
            IoError::Line { line, .. } => *line,
            other => panic!("expected a line error, got {other}"),
        }
    }

    /// A small file's content as read from a millimetre file.
    fn small() -> Trc {
        let mm = |x: f64, y: f64, z: f64| Some(DVec3::new(x, y, z) / 1000.0);
        Trc {
            rate_hz: 100.0,
            units_m_per_unit: 0.001,
            marker_names: vec!["A".into(), "B.knee".into()],
            frame_numbers: vec![1, 2, 3],
            times_secs: vec![0.0, 0.01, 0.02],
            positions: vec![
                mm(100.0, 1200.0, -300.0),
                mm(617.24762, 1055.27502, 170.78198),
                None,
                mm(-0.0, 1e-6, 123456.0),
                mm(300.0, 700.0, 900.0),
                None,
            ],
        }
    }

    #[test]
    fn opensim_walk_parses() {
        let (_, t) = read("opensim-gait2354/subject01_walk1.trc");
        assert_eq!(t.num_markers(), 41);
        assert_eq!(t.num_frames(), 151);
        assert_eq!(t.positions.len(), 41 * 151);
        assert_eq!(t.rate_hz, 60.0);
        assert_eq!(t.units_m_per_unit, 0.001);
        assert_eq!(t.marker_names[0], "R.ASIS");
        assert_eq!(t.marker("V.Sacral"), Some(2));
        assert_eq!(t.frame_numbers[0], 1);
        assert_eq!(t.frame_numbers[150], 151);
        assert_eq!(t.times_secs[1], 0.017);
        assert_eq!(t.times_secs[150], 2.5);
        // Row 1: 617.247620 1055.275020 170.781980 (mm, Y up).
        let p = t.at(0, 0).unwrap();
        assert_eq!(p, DVec3::new(617.24762, 1055.27502, 170.78198) / 1000.0);
        assert!(
            t.positions.iter().all(Option::is_some),
            "the walk has no gaps"
        );
        // Y up in the file: the pelvis is about a metre up; in our world that is Z.
        assert!((t.at_zup(0, 0).unwrap().z - 1.055).abs() < 1e-3);
        assert_eq!(t.at_zup(0, 0).unwrap(), DVec3::new(p.z, p.x, p.y));
        assert_eq!(t.at(0, 41), None);
        assert_eq!(t.at(151, 0), None);
        assert_eq!(t.at(usize::MAX, 1), None);
    }

    #[test]
    fn opensim_static_parses() {
        let (_, t) = read("opensim-gait2354/subject01_static.trc");
        assert_eq!((t.num_markers(), t.num_frames()), (49, 300));
        assert_eq!(t.rate_hz, 60.0);
        assert_eq!(t.marker("R.Knee.Lat"), Some(9));
        assert_eq!(
            t.at(0, 0).unwrap(),
            DVec3::new(608.66431, 1072.71313, 157.44215) / 1000.0
        );
    }

    #[test]
    fn pose2sim_files_parse() {
        for (file, markers, frames) in [
            ("S00_P00_T01_BalancingTrial_0-100.trc", 21, 100),
            (
                "S00_P00_T01_BalancingTrial_0-100_filt_butterworth.trc",
                21,
                100,
            ),
            (
                "S00_P00_T01_BalancingTrial_0-100_filt_butterworth_LSTM.trc",
                64,
                100,
            ),
        ] {
            let (_, t) = read(&format!("{BALANCING}/{file}"));
            assert_eq!(
                (t.num_markers(), t.num_frames()),
                (markers, frames),
                "{file}"
            );
            assert_eq!((t.rate_hz, t.units_m_per_unit), (60.0, 1.0), "{file}");
            assert_eq!(t.marker_names[0], "RHip");
            assert_eq!(t.marker_names[20], "LWrist");
            assert_eq!(t.frame_numbers[0], 1);
            assert_eq!(t.frame_numbers[99], 100);
        }
        let (_, t) = read(&format!("{BALANCING}/S00_P00_T01_BalancingTrial_0-100.trc"));
        assert_eq!(t.times_secs[0], 0.016666666666666666);
        assert_eq!(
            t.at(0, 0).unwrap(),
            DVec3::new(
                -0.06497214796810755,
                0.9015045550714222,
                -1.4005886926185436
            )
        );
        for (file, frames) in [
            ("S00_P00_T00_StaticTrial_0-12.trc", 12),
            ("S00_P00_T00_StaticTrial_0-12_filt_butterworth.trc", 12),
            ("S00_P00_T00_StaticTrial_0-12_filt_butterworth_LSTM.trc", 12),
        ] {
            let (_, t) = read(&format!("{STATIC}/{file}"));
            assert_eq!(t.num_frames(), frames);
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let mut any_metres = small();
        any_metres.positions[1] = Some(DVec3::new(1e-9, 0.1 + 0.2, -1.0 / 3.0));
        for (t, units) in [
            (small(), TrcUnits::Mm),
            (small(), TrcUnits::M),
            (any_metres.clone(), TrcUnits::M),
        ] {
            let text = write_trc(&t, units);
            let back = parse_trc(&text, "small").unwrap_or_else(|e| panic!("{e}\n{text}"));
            assert_eq!(back.positions, t.positions, "{units:?}");
            assert_eq!(
                back.units_m_per_unit,
                if units == TrcUnits::M { 1.0 } else { 0.001 }
            );
            assert_eq!(
                (
                    &back.marker_names,
                    &back.frame_numbers,
                    &back.times_secs,
                    back.rate_hz
                ),
                (&t.marker_names, &t.frame_numbers, &t.times_secs, t.rate_hz)
            );
        }
        // Arbitrary metre values through millimetres: not every double in metres is some
        // double in mm divided by 1000, so the guarantee there is one ulp.
        let back = parse_trc(&write_trc(&any_metres, TrcUnits::Mm), "mm").unwrap();
        for (a, b) in back.positions.iter().zip(&any_metres.positions) {
            if let (Some(a), Some(b)) = (a, b) {
                for (x, y) in a.to_array().into_iter().zip(b.to_array()) {
                    assert!(x == y || x == next_up(y) || x == next_down(y), "{x} vs {y}");
                }
            }
        }
        // Real files, written back in their own unit and in the other one.
        for rel in [
            "opensim-gait2354/subject01_walk1.trc".to_owned(),
            format!("{BALANCING}/S00_P00_T01_BalancingTrial_0-100.trc"),
        ] {
            let (_, t) = read(&rel);
            let own = if t.units_m_per_unit == 1.0 {
                TrcUnits::M
            } else {
                TrcUnits::Mm
            };
            for units in [own, TrcUnits::M] {
                let back = parse_trc(&write_trc(&t, units), &rel).unwrap();
                assert_eq!(back.positions, t.positions, "{rel} {units:?}");
                assert_eq!(back.times_secs, t.times_secs);
                assert_eq!(back.marker_names, t.marker_names);
            }
        }
    }

    /// Cells of a line as OpenSim's `FileAdapter::tokenize` counts them: split on tabs, the
    /// empty cell after a final tab dropped.
    fn opensim_cells(line: &str) -> usize {
        let n = line.split('\t').count();
        if line.ends_with('\t') {
            n - 1
        } else {
            n
        }
    }

    #[test]
    fn issue_14_a_gap_in_the_last_column_keeps_every_cell() {
        let mut t = small();
        t.positions[1] = None; // frame 1, last marker
        t.positions[3] = None; // frame 2, last marker
        t.positions[4] = None; // frame 3: both missing
        t.positions[5] = None;
        let text = write_trc(&t, TrcUnits::Mm);
        let lines: Vec<&str> = text.lines().collect();
        let width = 2 + 3 * t.num_markers();
        // Line 4 (names) and 5 (labels) and every row end with a tab, as OpenSim's own files.
        assert!(lines[3].ends_with("B.knee\t\t\t"), "{:?}", lines[3]);
        assert_eq!(opensim_cells(lines[4]), width, "{:?}", lines[4]);
        for row in &lines[6..] {
            assert!(row.ends_with('\t'), "{row:?}");
            assert_eq!(opensim_cells(row), width, "{row:?}");
        }
        assert_eq!(lines[6], "1\t0\t100\t1200\t-300\t\t\t\t");
        assert_eq!(lines[8], "3\t0.02\t\t\t\t\t\t\t");
        // Our reader takes such rows, and the same rows without the final tab (as this
        // writer wrote them before: complete for a split on tabs, one short for OpenSim).
        let back = parse_trc(&text, "gap.trc").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.positions, t.positions);
        let untabbed: String = text
            .lines()
            .map(|l| l.strip_suffix('\t').unwrap_or(l).to_owned() + "\n")
            .collect();
        let back = parse_trc(&untabbed, "gap.trc").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.positions, t.positions);
    }

    #[test]
    fn writer_handles_inconsistent_structs() {
        let mut t = small();
        t.positions.truncate(2); // fewer samples than frames × markers
        t.positions[0] = Some(DVec3::new(f64::NAN, 0.0, 0.0));
        t.times_secs.clear();
        let back = parse_trc(&write_trc(&t, TrcUnits::Mm), "x").unwrap();
        assert_eq!(back.at(0, 0), None);
        assert_eq!(back.at(0, 1), t.at(0, 1));
        assert_eq!(back.at(2, 1), None);
        assert_eq!(back.times_secs, vec![0.0; 3]);
    }

    fn small_text() -> String {
        write_trc(&small(), TrcUnits::Mm)
    }

    #[test]
    fn malformed_files_name_the_line() {
        let good = small_text();
        let lines: Vec<&str> = good.lines().collect();
        // Layout: 1-5 header, 6 blank, 7-9 rows.
        assert_eq!(lines.len(), 9);
        let with = |n: usize, new: &str| {
            let mut l = lines.clone();
            l[n - 1] = new;
            l.join("\n")
        };
        let check = |text: String, line: usize, needle: &str| {
            let e = parse_trc(&text, "bad.trc").unwrap_err();
            let msg = e.to_string();
            assert_eq!(line_of(&e), line, "{msg}");
            assert!(msg.starts_with("bad.trc: line "), "{msg}");
            assert!(msg.contains(needle), "{msg} lacks {needle}");
        };
        // Ragged row: one coordinate missing from the end.
        let ragged = lines[7]
            .trim_end_matches('\t')
            .rsplit_once('\t')
            .unwrap()
            .0
            .to_owned();
        check(with(8, &ragged), 8, "expected 8");
        // Too many cells.
        check(with(8, &format!("{}\t5", lines[7])), 8, "expected 8");
        // A letter in a number.
        let letter = lines[6].replacen("1200", "12o0", 1);
        assert_ne!(letter, lines[6]);
        check(with(7, &letter), 7, "column 4 (marker 'A' Y)");
        // NaN and infinity are not numbers here.
        check(with(7, &lines[6].replacen("1200", "NaN", 1)), 7, "'NaN'");
        check(with(7, &lines[6].replacen("1200", "inf", 1)), 7, "'inf'");
        // Half a sample.
        check(with(9, "3\t0.02\t300\t\t900\t\t\t"), 9, "marker 'A'");
        // Bad frame number and time.
        check(with(9, &lines[8].replacen('3', "x", 1)), 9, "frame number");
        check(with(9, &lines[8].replacen("0.02", "0.0z", 1)), 9, "time");
        // Header NumMarkers disagrees with the names on line 4.
        check(
            with(3, &lines[2].replacen("\t2\tmm", "\t3\tmm", 1)),
            4,
            "NumMarkers = 3",
        );
        check(
            with(3, &lines[2].replacen("\t2\tmm", "\tx\tmm", 1)),
            3,
            "NumMarkers",
        );
        check(with(3, &lines[2].replacen("mm", "in", 1)), 3, "Units");
        check(with(3, &lines[2].replacen("100", "-1", 1)), 3, "DataRate");
        check(
            with(2, &lines[1].replacen("Units", "Unit", 1)),
            2,
            "'Units'",
        );
        check(with(1, "PathFile 4"), 1, "PathFileType");
        check(with(4, "Frame#\tTime\tA\t\t\tA\t\t"), 4, "twice");
        check(with(4, "Frame#\tTime\tA\tB"), 4, "column 4");
        check(with(4, "Frame#\tTime\t\t\t\tB"), 4, "no name");
        check(with(5, "\t\tX1\tY1\tZ1"), 5, "coordinate labels");
        // Truncated: a row missing, or the file cut inside the header.
        check(lines[..8].join("\n"), 9, "truncated");
        check(lines[..3].join("\n"), 4, "header line 4");
        check(String::new(), 1, "PathFileType");
        // More rows than NumFrames.
        check(format!("{good}{}\n", lines[8]), 10, "more rows");
    }

    #[test]
    fn tolerates_crlf_trailing_tabs_and_blank_lines() {
        let good = small_text();
        let crlf = good.replace('\n', "\r\n");
        assert_eq!(
            parse_trc(&crlf, "x").unwrap(),
            parse_trc(&good, "x").unwrap()
        );
        let tabs: String = good
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i >= 6 {
                    format!("{l}\t\n")
                } else {
                    format!("{l}\n")
                }
            })
            .collect();
        assert_eq!(
            parse_trc(&tabs, "x").unwrap(),
            parse_trc(&good, "x").unwrap()
        );
        let spaced = format!("{}\n\n\n", good.replacen("\n\n", "\n", 1));
        assert_eq!(
            parse_trc(&spaced, "x").unwrap(),
            parse_trc(&good, "x").unwrap()
        );
    }

    #[test]
    fn no_prefix_or_mutation_panics() {
        let texts = [
            small_text(),
            std::fs::read_to_string(shared(&format!(
                "{STATIC}/S00_P00_T00_StaticTrial_0-12.trc"
            )))
            .unwrap(),
        ];
        for text in &texts {
            assert!(parse_trc(text, "full").is_ok());
            // A prefix that cuts into the last row may still be a valid file (a shorter
            // number); any prefix that loses a whole row or part of the header must fail.
            let last_row = text.trim_end().rfind('\n').map_or(0, |i| i + 1);
            for (i, _) in text.char_indices() {
                let r = parse_trc(&text[..i], "prefix");
                if i <= last_row {
                    assert!(r.is_err(), "prefix of {i} bytes parsed");
                }
            }
        }
        // Single-byte mutations of the small file: no panics.
        let text = small_text();
        for i in 0..text.len() {
            for c in ['\t', '\n', 'x', '-', '9', ' '] {
                let mut m = text.clone().into_bytes();
                m[i] = c as u8;
                if let Ok(s) = String::from_utf8(m) {
                    let _ = parse_trc(&s, "mutant");
                }
            }
        }
    }
}
