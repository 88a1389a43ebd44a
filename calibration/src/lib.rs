//! # calibration
//!
//! The camera model and camera rig of capture-solver, and the rig's import/export.
//!
//! Entry points: [`Camera`] (intrinsics, distortion, pose) and its [`Projector`] for fast
//! projection with analytic Jacobians and iterative unprojection; [`CameraRig`] and its
//! versioned file `rig.json`; [`pose2sim`] for Pose2Sim's calibration TOML; [`wand`] for
//! calibration from a wand wave and an L-frame, with [`bundle`] adjustment.
//!
//! Layers, each using only those before it: [`camera`] and [`rig`]; [`triangulate`];
//! [`bundle`] (which knows the wand only as its markers' positions along its axis); [`wand`],
//! which identifies the wand, initialises the rig and feeds the bundle adjustment.
//!
//! ## Conventions
//! - Units: metres and radians inside; pixels for image quantities.
//! - Frames: `world` is right-handed, Z up. `camera` is OpenCV's optical frame (x right,
//!   y down, z forward). `image` is pixels, origin at the centre of the top-left pixel.
//! - Poses: a [`Camera`] stores `world_from_camera`; OpenCV's `rvec`/`tvec` are
//!   `camera_from_world` and are converted in [`Camera::from_opencv`] and
//!   [`Camera::to_opencv_rvec_tvec`] only.
//! - Distortion: Brown–Conrady with OpenCV's coefficient order (k1, k2, p1, p2, k3), so
//!   projection equals `cv2.projectPoints`.
//! - Precision: f64 throughout; glam for geometry, nalgebra for Jacobians ([`convert`]).

pub mod bundle;
pub mod camera;
pub mod convert;
pub mod error;
pub mod pose2sim;
pub mod rig;
pub mod triangulate;
pub mod wand;

pub use camera::{Camera, Distortion, Intrinsics, NotVisible, Projector, RigidTransform};
pub use error::RigError;
pub use rig::{CameraRig, RIG_SCHEMA};
