//! capture-solver: optical marker motion capture, from the 2D centroids infrared cameras
//! report to labelled 3D trajectories and a solved skeleton, with every stage's accuracy
//! measured against ground truth.
//!
//! Entry points, in pipeline order: [`reconstruct`] (triangulation, multi-view
//! correspondence), [`track`] (trajectories, labelling, gap filling, filtering), [`skeleton`]
//! (IK, subject calibration), [`retarget`] (a solved motion onto another character's
//! skeleton), [`io`] (C3D, TRC, points.csv, BVH, glTF, OpenSim .mot,
//! report.json), [`pipeline`] (stages as processors that take frames in and hand frames on),
//! [`synthetic`] (seeded captures with ground truth) and [`cli`] (the command line).
//!
//! ## Conventions
//! SI units inside (metres, seconds, radians), millimetres and degrees only at the io/cli
//! boundary; world frame right-handed, Z up; camera frame OpenCV's; transforms named
//! `b_from_a`; a missing sample is `None`, never NaN; the same input gives bitwise the same
//! output with any thread count.
pub mod cli;
pub mod face;
#[doc(hidden)]
pub mod fuzzing;
pub mod io;
pub mod pipeline;
pub mod progress;
pub mod reconstruct;
pub mod retarget;
pub mod rigid;
pub mod skeleton;
pub mod synthetic;
pub mod take;
#[cfg(test)]
mod test_support;
pub mod track;
