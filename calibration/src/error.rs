//! Errors of the calibration crate.

/// What can be wrong with a camera rig or its files.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The text is not valid JSON / TOML for a rig.
    #[error("line {line}, column {column}: {what}")]
    Parse {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What the parser expected.
        what: String,
    },
    /// A rig file of another schema or version.
    #[error("schema is {found:?}, expected {expected:?}")]
    Schema {
        /// The schema tag found.
        found: String,
        /// The schema tag this build reads.
        expected: &'static str,
    },
    /// The rig has no cameras.
    #[error("the rig has no cameras")]
    NoCameras,
    /// A field of one camera is invalid.
    #[error("camera {camera}: field {field} {what}")]
    Invalid {
        /// Camera name (or `#index` when it has none).
        camera: String,
        /// The field at fault, as it is named in the file.
        field: &'static str,
        /// What is wrong with it.
        what: String,
    },
}
