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
    /// Prints a summary (processor, points, frames, rate, groups).
    Info {
        /// C3D file.
        file: PathBuf,
    },
    /// Writes the point data as JSON (labels, rate, positions, residuals, camera masks).
    Dump {
        /// C3D file.
        file: PathBuf,
        /// Output JSON.
        #[arg(long)]
        json: PathBuf,
    },
    /// Reads a file and writes it back (Intel, float), keeping every parameter.
    Copy {
        /// Input C3D file.
        file: PathBuf,
        /// Output C3D file.
        #[arg(long)]
        out: PathBuf,
        /// Go through the marker model (metres, Z up) and back instead of copying samples.
        #[arg(long)]
        via_markers: bool,
    },
    /// Converts the points to OpenSim TRC (Y up).
    ToTrc {
        /// Input C3D file.
        file: PathBuf,
        /// Output TRC file.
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
    FromTrc {
        /// Input TRC file.
        file: PathBuf,
        /// Output C3D file.
        #[arg(long)]
        out: PathBuf,
    },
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
            print!("{}", c3d::summary(&read(&file)?));
            Ok(())
        }
        C3dCommand::Dump { file, json } => {
            let f = read(&file)?;
            let text =
                serde_json::to_string(&c3d::dump_json(&f)).context("serialising the dump")?;
            write_text_atomic(&json, &text)?;
            Ok(())
        }
        C3dCommand::Copy {
            file,
            out,
            via_markers,
        } => {
            let mut f = read(&file)?;
            if via_markers {
                let up = UpAxis::from_parameters(&f.parameters).unwrap_or(UpAxis::Z);
                let m = f.markers(up)?;
                f.set_markers(&m, up)?;
            }
            c3d::write_c3d(&out, &f)?;
            Ok(())
        }
        C3dCommand::ToTrc {
            file,
            out,
            units,
            up,
        } => {
            let f = read(&file)?;
            let up = up_axis(&up, &f)?;
            let units = match units.as_str() {
                "mm" => TrcUnits::Mm,
                "m" => TrcUnits::M,
                other => bail!("--units must be mm or m, got {other:?}"),
            };
            let trc = f.markers(up)?.to_trc();
            write_text_atomic(&out, &trc::write_trc(&trc, units))?;
            Ok(())
        }
        C3dCommand::FromTrc { file, out } => {
            let text = cio::read_text(&file)?;
            let trc = trc::parse_trc(&text, &file.display().to_string())?;
            let m = C3dMarkers::from_trc(&trc);
            let f = C3dFile::from_markers(&m, UpAxis::Z)?;
            c3d::write_c3d(&out, &f)?;
            Ok(())
        }
    }
}
