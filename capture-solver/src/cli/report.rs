//! `capture-solver report DIR`: reads what a run left in an output folder and writes
//! `report.html` beside it (see [`crate::io::html`] for the page). Every input is optional;
//! the large CSVs are streamed line by line into summaries.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use glam::DVec3;

use crate::io::html::{
    self, IkFrame, IkFrames, JointAngles, PointsSummary, ReportInputs, SolvedJoints,
};
use crate::skeleton::Skeleton;
use crate::track::take::MarkerTake;

/// Runs `capture-solver report DIR`.
pub fn run(dir: &Path) -> Result<()> {
    if !dir.is_dir() {
        bail!(
            "{}: not a folder; pass the --out folder of `demo` or `process`",
            dir.display()
        );
    }
    write_report(dir)?;
    Ok(())
}

/// Reads the output folder `dir`, writes `dir/report.html` (atomically) and prints its
/// path; returns it.
pub fn write_report(dir: &Path) -> Result<PathBuf> {
    write_report_with(dir, None)
}

/// [`write_report`], with `take` (when given) standing for the folder's cleaned.c3d: a
/// streamed run hands over an evenly thinned copy of a long take instead of the page
/// reading the whole file back.
pub fn write_report_with(
    dir: &Path,
    take: Option<crate::track::take::MarkerTake>,
) -> Result<PathBuf> {
    let inputs = read_inputs(dir, take)?;
    let page = html::render(&inputs);
    let path = dir.join("report.html");
    crate::io::write_text_atomic(&path, &page)?;
    println!(
        "wrote {} ({:.1} kB)",
        path.display(),
        page.len() as f64 / 1000.0
    );
    Ok(path)
}

/// The page's inputs from the files found in `dir`.
fn read_inputs(dir: &Path, take: Option<MarkerTake>) -> Result<ReportInputs> {
    let take_given = take.is_some();
    let title = dir
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| dir.display().to_string());
    let mut inputs = ReportInputs {
        title,
        ..ReportInputs::default()
    };
    let found = |name: &str| Some(dir.join(name)).filter(|p| p.is_file());
    let mut files = Vec::new();
    if let Some(p) = found("settings.toml") {
        inputs.settings = Some(crate::io::read_text(&p)?);
        files.push("settings.toml");
    }
    if let Some(p) = found("report.json") {
        let text = crate::io::read_text(&p)?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{}: not valid JSON", p.display()))?;
        inputs.report = Some(v);
        files.push("report.json");
    }
    // The calibrated rig is what the run reconstructed with; rig.json is the fallback.
    for name in ["rig_calibrated.json", "rig.json"] {
        if let Some(p) = found(name) {
            inputs.rig = Some((super::load_rig(&p)?, name.to_owned()));
            files.push(name);
            break;
        }
    }
    if let Some(p) = found("points.csv") {
        inputs.points = Some(read_points(&p)?);
        files.push("points.csv");
    }
    if found("cleaned.c3d").is_some() && take_given {
        inputs.take = take;
        files.push("cleaned.c3d");
    } else if take_given {
        inputs.take = take;
    } else if let Some(p) = found("cleaned.c3d") {
        inputs.take = Some(super::track::load_take(&p)?.0);
        files.push("cleaned.c3d");
    }
    if let Some(p) = found("ik_frames.csv") {
        inputs.ik = Some(read_ik_frames(&p)?);
        files.push("ik_frames.csv");
    }
    if let Some(p) = found("joint_angles.csv") {
        inputs.angles = Some(read_joint_angles(&p)?);
        files.push("joint_angles.csv");
    }
    if let Some(p) = found("solved_joints.csv") {
        inputs.joints = Some(read_solved_joints(&p, inputs.take.as_ref())?);
        files.push("solved_joints.csv");
    }
    if let Some(p) = found("skeleton.json") {
        let text = crate::io::read_text(&p)?;
        inputs.skeleton =
            Some(Skeleton::from_json(&text).with_context(|| format!("{}", p.display()))?);
        files.push("skeleton.json");
    }
    inputs.files = files.into_iter().map(str::to_owned).collect();
    Ok(inputs)
}

/// A CSV read line by line: the header's column indices by name, then each row's cells.
struct Csv {
    path: PathBuf,
    lines: std::io::Lines<std::io::BufReader<std::fs::File>>,
    header: Vec<String>,
    line: usize,
}

impl Csv {
    fn open(path: &Path) -> Result<Self> {
        let file =
            std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
        let mut lines = std::io::BufReader::new(file).lines();
        let header = lines
            .next()
            .transpose()
            .with_context(|| format!("reading {}", path.display()))?
            .unwrap_or_default();
        Ok(Self {
            path: path.to_owned(),
            lines,
            header: header
                .trim()
                .split(',')
                .map(|c| c.trim().to_owned())
                .collect(),
            line: 1,
        })
    }

    fn column(&self, name: &str) -> Result<usize> {
        self.header.iter().position(|h| h == name).with_context(|| {
            format!(
                "{}: line 1: no column {name:?} (header {:?})",
                self.path.display(),
                self.header.join(",")
            )
        })
    }

    /// The next non-empty row, split at commas.
    fn next_row(&mut self, cells: &mut Vec<String>) -> Result<bool> {
        loop {
            let Some(line) = self.lines.next() else {
                return Ok(false);
            };
            self.line += 1;
            let line = line.with_context(|| format!("reading {}", self.path.display()))?;
            if line.trim().is_empty() {
                continue;
            }
            cells.clear();
            cells.extend(line.split(',').map(|c| c.trim().to_owned()));
            return Ok(true);
        }
    }

    fn cell<'a>(&self, cells: &'a [String], c: usize) -> Result<&'a str> {
        cells.get(c).map(String::as_str).with_context(|| {
            format!(
                "{}: line {}: {} cells, expected {}",
                self.path.display(),
                self.line,
                cells.len(),
                self.header.len()
            )
        })
    }

    /// A number; an empty cell is `None`.
    fn f64_opt(&self, cells: &[String], c: usize, what: &str) -> Result<Option<f64>> {
        let s = self.cell(cells, c)?;
        if s.is_empty() {
            return Ok(None);
        }
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .map(Some)
            .with_context(|| {
                format!(
                    "{}: line {}: {what} {s:?} is not a finite number",
                    self.path.display(),
                    self.line
                )
            })
    }

    fn uint(&self, cells: &[String], c: usize, what: &str) -> Result<u32> {
        let s = self.cell(cells, c)?;
        s.parse::<u32>().with_context(|| {
            format!(
                "{}: line {}: {what} {s:?} is not a frame number",
                self.path.display(),
                self.line
            )
        })
    }
}

fn read_points(path: &Path) -> Result<PointsSummary> {
    let mut csv = Csv::open(path)?;
    let (cf, cl, cs) = (
        csv.column("frame")?,
        csv.column("label")?,
        csv.column("sigma_mm")?,
    );
    let (cc, cr) = (csv.column("cameras")?, csv.column("residuals_px")?);
    let mut summary = PointsSummary::new();
    let mut cells = Vec::new();
    let mut residuals: Vec<Option<f64>> = Vec::new();
    while csv.next_row(&mut cells)? {
        let frame = csv.uint(&cells, cf, "frame")? as usize;
        let sigma = csv.f64_opt(&cells, cs, "sigma_mm")?;
        let cameras: Vec<&str> = csv
            .cell(&cells, cc)?
            .split(';')
            .filter(|c| !c.is_empty())
            .collect();
        residuals.clear();
        residuals.extend(
            csv.cell(&cells, cr)?
                .split(';')
                .map(|r| r.parse::<f64>().ok()),
        );
        summary.add(frame, csv.cell(&cells, cl)?, sigma, &cameras, &residuals);
    }
    Ok(summary)
}

/// Rows of a CSV file that `counts` says count (the row count sets a reduced series' runs
/// before the rows are read for their values).
fn count_rows(path: &Path, counts: impl Fn(&Csv, &[String]) -> Result<bool>) -> Result<usize> {
    let mut csv = Csv::open(path)?;
    let (mut n, mut cells) = (0, Vec::new());
    while csv.next_row(&mut cells)? {
        n += usize::from(counts(&csv, &cells)?);
    }
    Ok(n)
}

/// `ik_frames.csv`, reduced as it is read (two passes: the rows, then their values).
fn read_ik_frames(path: &Path) -> Result<IkFrames> {
    let mut ik = IkFrames::builder(count_rows(path, |_, _| Ok(true))?);
    let mut csv = Csv::open(path)?;
    let (cf, crms, cmax) = (
        csv.column("frame")?,
        csv.column("rms_mm")?,
        csv.column("max_mm")?,
    );
    let (cw, ci, ct) = (
        csv.column("worst_marker")?,
        csv.column("iterations")?,
        csv.column("termination")?,
    );
    let mut cells = Vec::new();
    while csv.next_row(&mut cells)? {
        let worst = csv.cell(&cells, cw)?;
        ik.push(&IkFrame {
            frame: csv.uint(&cells, cf, "frame")?,
            rms_mm: csv.f64_opt(&cells, crms, "rms_mm")?,
            max_mm: csv.f64_opt(&cells, cmax, "max_mm")?,
            worst_marker: (!worst.is_empty()).then(|| worst.to_owned()),
            iterations: csv.cell(&cells, ci)?.parse().ok(),
            termination: csv.cell(&cells, ct)?.to_owned(),
        });
    }
    Ok(ik.finish())
}

/// The chosen columns of `joint_angles.csv`, reduced as they are read (two passes).
fn read_joint_angles(path: &Path) -> Result<JointAngles> {
    let timed = |csv: &Csv, cells: &[String]| -> Result<bool> {
        let ct = csv.column("time_s")?;
        Ok(csv.f64_opt(cells, ct, "time_s")?.is_some())
    };
    let rows = count_rows(path, timed)?;
    let mut csv = Csv::open(path)?;
    let ct = csv.column("time_s")?;
    let header: Vec<&str> = csv.header.iter().map(String::as_str).collect();
    let chosen = html::chosen_angle_columns(&header);
    let mut angles = JointAngles::builder(
        rows,
        chosen.iter().map(|c| csv.header[*c].clone()).collect(),
    );
    let mut cells = Vec::new();
    let mut values = Vec::with_capacity(chosen.len());
    while csv.next_row(&mut cells)? {
        let Some(t) = csv.f64_opt(&cells, ct, "time_s")? else {
            continue;
        };
        values.clear();
        for c in &chosen {
            values.push(csv.f64_opt(&cells, *c, "angle")?);
        }
        angles.push(t, values.iter().copied());
    }
    Ok(angles.finish())
}

/// `solved_joints.csv`, holding the positions of the frames the 3D view shows: those of
/// `take` when it is given, else of the file's own frames (two passes: the frame numbers,
/// then the positions).
fn read_solved_joints(path: &Path, take: Option<&MarkerTake>) -> Result<SolvedJoints> {
    let numbers: Vec<u32> = if let Some(t) = take.filter(|t| t.frames > 0) {
        (0..t.frames).map(|f| t.first_frame + f as u32).collect()
    } else {
        let mut csv = Csv::open(path)?;
        let cf = csv.column("frame")?;
        let (mut numbers, mut cells) = (Vec::new(), Vec::new());
        while csv.next_row(&mut cells)? {
            let frame = csv.uint(&cells, cf, "frame")?;
            if numbers.last() != Some(&frame) {
                numbers.push(frame);
            }
        }
        numbers
    };
    let shown: std::collections::BTreeSet<u32> =
        html::view_frames(&numbers).0.into_iter().collect();
    drop(numbers);
    let mut csv = Csv::open(path)?;
    let (cf, cj) = (csv.column("frame")?, csv.column("joint")?);
    let (cx, cy, cz) = (csv.column("x_m")?, csv.column("y_m")?, csv.column("z_m")?);
    let mut joints = SolvedJoints::default();
    let mut cells = Vec::new();
    while csv.next_row(&mut cells)? {
        let frame = csv.uint(&cells, cf, "frame")?;
        let p = (
            csv.f64_opt(&cells, cx, "x_m")?,
            csv.f64_opt(&cells, cy, "y_m")?,
            csv.f64_opt(&cells, cz, "z_m")?,
        );
        if let (Some(x), Some(y), Some(z)) = p {
            let hold = shown.contains(&frame);
            joints.push_if(frame, csv.cell(&cells, cj)?, DVec3::new(x, y, z), hold);
        }
    }
    Ok(joints)
}
