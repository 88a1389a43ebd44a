//! `capture-solver c3d …`: inspect, dump, copy and convert C3D files.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Subcommand;

use crate::io::c3d::{self, C3dFile, C3dMarkers, UpAxis};
use crate::io::trc::{self, TrcUnits};
use crate::io::{self as cio, write_text_atomic};

/// C3D subcommands.
#[derive(Debug, Subcommand)]
pub enum C3dCommand {
    /// Prints a summary (processor, points, frames, rate, present samples, how residuals
    /// are read, duplicate columns, groups).
    #[command(
        after_help = "Example:\n  capture-solver c3d info ../shared/data/c3d-samples/sample_01/Eb015pi.c3d"
    )]
    Info {
        /// C3D file.
        file: PathBuf,
    },
    /// Writes the point data as JSON (labels, rate, positions, residuals, camera masks)
    /// into `<stem>.json`.
    #[command(after_help = "Example:\n  capture-solver c3d dump take.c3d --out dump")]
    Dump {
        /// C3D file.
        file: PathBuf,
        /// Output folder (created with its parents).
        #[arg(long)]
        out: PathBuf,
    },
    /// Reads a file and writes it back (Intel, float), keeping every parameter, the header
    /// events, the analog samples and the rotation section (a section that cannot be
    /// written is named in a warning).
    #[command(
        after_help = "Example:\n  capture-solver c3d copy take.c3d --via-markers --out copy"
    )]
    Copy {
        /// Input C3D file.
        file: PathBuf,
        /// Output folder (created with its parents): writes `<stem>.c3d`.
        #[arg(long)]
        out: PathBuf,
        /// Go through the marker model (metres, Z up) and back instead of copying samples.
        #[arg(long)]
        via_markers: bool,
    },
    /// Converts the points to OpenSim TRC (Y up); what else the file holds (analog samples,
    /// rotations, events, force plates, other groups) is named in a warning.
    #[command(after_help = "Example:\n  capture-solver c3d to-trc take.c3d --units mm --out trc")]
    ToTrc {
        /// Input C3D file.
        file: PathBuf,
        /// Output folder (created with its parents): writes `<stem>.trc`.
        #[arg(long)]
        out: PathBuf,
        /// TRC length unit: `mm` or `m`.
        #[arg(long, default_value = "mm")]
        units: String,
        /// The C3D file's up axis: `z`, `y` or `auto` (from `POINT:Y_SCREEN`, else z).
        #[arg(long, default_value = "auto")]
        up: String,
    },
    /// Converts an OpenSim TRC file (Y up) into a C3D file (Z up, millimetres).
    #[command(
        after_help = "Example:\n  capture-solver c3d from-trc ../shared/data/opensim-gait2354/subject01_walk1.trc --out gait"
    )]
    FromTrc {
        /// Input TRC file.
        file: PathBuf,
        /// Output folder (created with its parents): writes `<stem>.c3d`.
        #[arg(long)]
        out: PathBuf,
    },
}

/// `<out>/<input stem>.<ext>`, refused when it is the input.
fn stem_out(out: &Path, input: &Path, ext: &str) -> Result<std::path::PathBuf> {
    let stem = input
        .file_stem()
        .map_or_else(|| "out".to_owned(), |s| s.to_string_lossy().into_owned());
    super::out_file(out, &format!("{stem}.{ext}"), &[input])
}

fn read(path: &Path) -> Result<C3dFile> {
    Ok(c3d::read_c3d(path)?)
}

fn up_axis(arg: &str, file: &C3dFile) -> Result<UpAxis> {
    Ok(match arg {
        "z" => UpAxis::Z,
        "y" => UpAxis::Y,
        "auto" => UpAxis::from_parameters(&file.parameters).unwrap_or(UpAxis::Z),
        other => bail!("--up must be z, y or auto, got {other:?}"),
    })
}

/// Runs a C3D subcommand.
pub fn run(command: C3dCommand) -> Result<()> {
    match command {
        C3dCommand::Info { file } => {
            // The head, then the frames in runs: constant memory at any length.
            let mut reader = c3d::C3dReader::open(&file)?;
            print!("{}", c3d::summary_streamed(&mut reader)?);
            Ok(())
        }
        C3dCommand::Dump { file, out } => {
            let path = stem_out(&out, &file, "json")?;
            let f = read(&file)?;
            let text =
                serde_json::to_string(&c3d::dump_json(&f)).context("serialising the dump")?;
            write_text_atomic(&path, &text)?;
            println!("wrote {}", path.display());
            Ok(())
        }
        C3dCommand::Copy {
            file,
            out,
            via_markers,
        } => {
            let path = stem_out(&out, &file, "c3d")?;
            let dropped = if via_markers {
                let mut f = read(&file)?;
                let up = UpAxis::from_parameters(&f.parameters).unwrap_or(UpAxis::Z);
                let m = f.markers(up)?;
                let mut dropped = f.set_markers(&m, up)?;
                dropped.extend(c3d::drop_rotations_that_do_not_fit(&mut f)?);
                c3d::write_c3d(&path, &f)?;
                dropped
            } else {
                // Frame runs from the reader to the writer: constant memory.
                c3d::copy_c3d(c3d::C3dReader::open(&file)?, &path)?
            };
            for d in &dropped {
                eprintln!("{}", d.warning(&file, &path));
            }
            println!("wrote {}", path.display());
            Ok(())
        }
        C3dCommand::ToTrc {
            file,
            out,
            units,
            up,
        } => {
            let path = stem_out(&out, &file, "trc")?;
            let f = read(&file)?;
            let up = up_axis(&up, &f)?;
            let units = match units.as_str() {
                "mm" => TrcUnits::Mm,
                "m" => TrcUnits::M,
                other => bail!("--units must be mm or m, got {other:?}"),
            };
            let trc = f.markers(up)?.to_trc();
            write_text_atomic(&path, &trc::write_trc(&trc, units))?;
            for d in c3d::beyond_points(&f, "a TRC file holds marker positions only") {
                eprintln!("{}", d.warning(&file, &path));
            }
            println!(
                "{} markers, {} frames; wrote {}",
                trc.num_markers(),
                trc.num_frames(),
                path.display()
            );
            Ok(())
        }
        C3dCommand::FromTrc { file, out } => {
            let path = stem_out(&out, &file, "c3d")?;
            let text = cio::read_text(&file)?;
            let trc = trc::parse_trc(&text, &file.display().to_string())?;
            let m = C3dMarkers::from_trc(&trc);
            let f = C3dFile::from_markers(&m, UpAxis::Z)?;
            c3d::write_c3d(&path, &f)?;
            println!(
                "{} markers, {} frames; wrote {}",
                m.labels.len(),
                m.frames,
                path.display()
            );
            Ok(())
        }
    }
}
