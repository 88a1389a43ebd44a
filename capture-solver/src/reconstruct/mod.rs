//! Reconstruction: 3D marker positions from calibrated 2D centroids.
//!
//! Entry points: [`triangulate::triangulate_dlt`] for one point from its observations,
//! [`triangulate::triangulate_robust`] for one point with outlier views (a χ² residual gate
//! scaled by the centroid noise σ), [`pipeline::reconstruct_stream`] for a streamed take in
//! either mode (σ given, or estimated from the take's leading frames by [`sigma`]),
//! [`labelled::reconstruct_labelled`] for a whole take whose centroids carry labels, and
//! [`crlb`] for the Cramér–Rao bound that accuracy is measured against.
//!
//! ## Conventions
//! Metres in the world frame (Z up); pixels for image residuals; σ is the centroid noise per
//! image axis, pixels; every reconstructed point carries its provenance (cameras used,
//! per-camera residuals).

pub mod crlb;
pub mod labelled;
pub mod metrics;
pub mod pipeline;
pub mod sigma;
pub mod triangulate;
pub mod unlabelled;

/// Errors of the reconstruct module family (per-frame failures are data, not errors).
#[derive(Debug, thiserror::Error)]
pub enum ReconstructError {
    /// The take names a camera that the rig does not have.
    #[error("the take's camera {name:?} is not in the rig")]
    UnknownCamera {
        /// Camera name from the take.
        name: String,
    },
    /// A config value is out of range.
    #[error("reconstruction config field {field}: {what}")]
    Config {
        /// Field name.
        field: &'static str,
        /// What is wrong.
        what: String,
    },
}
