//! Skeleton solving: the skeleton model and `skeleton.json` ([`model`]), the body a default
//! skeleton is built from ([`body`]), the Plug-in-Gait-like marker set ([`markers`]), the
//! default full-body skeleton built from the two ([`default`]), per-frame inverse
//! kinematics ([`ik`]) and subject calibration ([`calibrate`]).
//!
//! Entry points: [`Skeleton::from_json`] / [`default::from_motion`] build a skeleton,
//! [`ik::solve_take`] fits it to a marker take frame by frame, [`calibrate::calibrate`]
//! scales it to a subject from a static trial.
//!
//! Conventions: SI units (metres, radians); world Z up; rotational coordinates of ball and
//! free joints are rotation vectors (exponential map) in the parent frame; `b_from_a` names.

pub mod animation;
pub mod body;
pub mod calibrate;
pub mod default;
pub mod ik;
pub mod markers;
pub mod model;
pub mod spatial;

pub use model::{Joint, JointKind, JointModel, Limit, Marker, Segment, Skeleton, SkeletonFile};

/// Errors of the skeleton module family.
#[derive(Debug, thiserror::Error)]
pub enum SkeletonError {
    /// `skeleton.json` is not valid JSON of the expected shape.
    #[error("skeleton.json: line {line}, column {column}: {what}")]
    Parse {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong.
        what: String,
    },
    /// A segment or marker is invalid.
    #[error("skeleton: {item}: {field}: {what}")]
    Invalid {
        /// `segment NAME`, `marker NAME` or `file`.
        item: String,
        /// The offending field.
        field: String,
        /// What is wrong.
        what: String,
    },
    /// A marker take does not match the marker set.
    #[error("marker take: {what}")]
    Markers {
        /// What is wrong.
        what: String,
    },
    /// A body motion lacks what the default skeleton needs.
    #[error("body {joint}: {what}")]
    Body {
        /// The joint.
        joint: String,
        /// What is wrong.
        what: String,
    },
}
