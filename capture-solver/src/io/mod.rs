//! File formats and the only library code that touches paths.
//!
//! Formats: centroid takes ([`centroids`]), BVH ([`bvh`]), Acclaim ASF/AMC skeletons and
//! motions ([`acclaim`]), NumPy arrays ([`npy`]) for
//! ground truth, `report.json` ([`report`]), reconstructed points ([`points`]), exports of
//! an animated skeleton to BVH ([`bvh_export`]) and glTF binary ([`gltf`], skinned with a
//! preview mesh by [`gltf_skin`], markers as animated points by [`gltf_markers`]), rigs for retargeting read from GLB or BVH and a character
//! GLB written back with an animation added ([`gltf_retarget`]), OpenSim motion
//! files ([`mot`]), and the take report page ([`html`]).
//! Every writer goes through [`write_atomic`]: the file is written under a temporary name
//! beside the target and renamed, so a failed run never leaves a half-written output.
//! Axis conversions between our Z-up world and Y-up formats live in [`axes`].

pub mod acclaim;
pub mod axes;
pub mod bvh;
pub mod bvh_export;
pub mod c3d;
pub mod centroids;
pub mod face;
pub mod gltf;
pub mod gltf_append;
pub mod gltf_face;
pub mod gltf_markers;
pub mod gltf_props;
pub mod gltf_retarget;
pub mod gltf_skin;
pub mod html;
pub mod live;
pub mod mot;
pub mod npy;
pub mod openpose;
pub mod osim;
pub mod points;
pub mod report;
pub mod rigid;
pub mod temp;
pub mod trc;

use std::io::Write;
use std::path::Path;

/// Errors of the io module family.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// A binary file is malformed at a byte offset.
    #[error("{what}: byte {offset}: {msg}")]
    Format {
        /// The file (or stream) name.
        what: String,
        /// Byte offset of the fault.
        offset: usize,
        /// What is wrong.
        msg: String,
    },
    /// A text file is malformed at a line.
    #[error("{what}: line {line}: {msg}")]
    Line {
        /// The file name.
        what: String,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// The operating system refused a read or write.
    // The OS error is part of the message, not a `source`: a source would be printed a
    // second time by the CLI's error chain.
    #[error("{path}: {error}")]
    Os {
        /// The path.
        path: String,
        /// The OS error.
        error: std::io::Error,
    },
}

impl IoError {
    /// Wraps an OS error with its path.
    pub fn os(path: &Path, source: std::io::Error) -> Self {
        Self::Os {
            path: path.display().to_string(),
            error: source,
        }
    }
}

/// Writes text made by `f` (through [`std::fmt::Write`]) to `w` as it is made, with no copy
/// of the whole text in memory; the first I/O error is the result.
pub fn write_text_to(
    w: &mut impl std::io::Write,
    f: impl FnOnce(&mut dyn std::fmt::Write) -> std::fmt::Result,
) -> std::io::Result<()> {
    struct Sink<'a, W: std::io::Write> {
        w: &'a mut W,
        error: Option<std::io::Error>,
    }
    impl<W: std::io::Write> std::fmt::Write for Sink<'_, W> {
        fn write_str(&mut self, s: &str) -> std::fmt::Result {
            self.w.write_all(s.as_bytes()).map_err(|e| {
                self.error = Some(e);
                std::fmt::Error
            })
        }
    }
    let mut sink = Sink { w, error: None };
    match f(&mut sink) {
        Ok(()) => Ok(()),
        Err(std::fmt::Error) => Err(sink
            .error
            .unwrap_or_else(|| std::io::Error::other("formatting failed"))),
    }
}

/// Writes a file under a temporary name in the same folder (`.NAME.tmp-PID`, see
/// [`temp`]), then renames it into place. `fill` writes the content; on any error, a panic
/// or SIGINT/SIGTERM the temporary file is removed.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> Result<(), IoError> {
    let (tmp, file) = temp::TempFile::create(path, "tmp").map_err(|e| IoError::os(path, e))?;
    let result = (|| {
        let mut w = std::io::BufWriter::new(file);
        fill(&mut w)?;
        w.flush()?;
        w.into_inner()
            .map_err(std::io::IntoInnerError::into_error)?
            .sync_all()
    })();
    // On error `tmp` is dropped here, which removes it.
    result
        .and_then(|()| tmp.commit(path))
        .map_err(|e| IoError::os(path, e))
}

/// Writes text atomically (see [`write_atomic`]).
pub fn write_text_atomic(path: &Path, text: &str) -> Result<(), IoError> {
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// Reads a text file, naming the path on failure.
pub fn read_text(path: &Path) -> Result<String, IoError> {
    std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))
}
