//! In-memory data of a take: the 2D centroids each camera reported in one frame.
//!
//! Frames are structure-of-arrays with offsets: the centroids of all cameras in one `Vec`,
//! camera `c`'s slice at `camera_start[c]..camera_start[c + 1]`.

use serde::{Deserialize, Serialize};

/// One 2D blob centroid reported by a camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Centroid {
    /// Column, pixels (OpenCV convention).
    pub x_px: f64,
    /// Row, pixels.
    pub y_px: f64,
    /// Blob radius when the source reports it, pixels.
    pub radius_px: Option<f32>,
    /// Marker id when the source knows which marker this is (an index into the take's
    /// `labels`); `None` for anonymous centroids.
    pub label: Option<u32>,
}

/// The centroids of every camera in one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CentroidFrame {
    /// Frame index within the take.
    pub frame: u32,
    /// `camera_start[c]..camera_start[c + 1]` indexes camera `c`'s centroids; length is the
    /// number of cameras plus one.
    pub camera_start: Vec<u32>,
    /// All centroids, camera by camera.
    pub centroids: Vec<Centroid>,
}

impl CentroidFrame {
    /// An empty frame for `cameras` cameras.
    pub fn empty(frame: u32, cameras: usize) -> Self {
        Self {
            frame,
            camera_start: vec![0; cameras + 1],
            centroids: Vec::new(),
        }
    }

    /// Builds a frame from per-camera lists.
    pub fn from_cameras(frame: u32, per_camera: Vec<Vec<Centroid>>) -> Self {
        let mut camera_start = Vec::with_capacity(per_camera.len() + 1);
        let mut centroids = Vec::with_capacity(per_camera.iter().map(Vec::len).sum());
        camera_start.push(0);
        for list in per_camera {
            centroids.extend(list);
            camera_start.push(centroids.len() as u32);
        }
        Self {
            frame,
            camera_start,
            centroids,
        }
    }

    /// Number of cameras this frame has slots for.
    pub fn camera_count(&self) -> usize {
        self.camera_start.len().saturating_sub(1)
    }

    /// Centroids of one camera (empty for an unknown camera).
    pub fn camera(&self, camera: usize) -> &[Centroid] {
        let (Some(&a), Some(&b)) = (
            self.camera_start.get(camera),
            self.camera_start.get(camera + 1),
        ) else {
            return &[];
        };
        self.centroids.get(a as usize..b as usize).unwrap_or(&[])
    }
}

/// What a take holds besides its frames (the header of a centroid file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TakeInfo {
    /// Schema tag, `capture-solver/centroids/v1`.
    pub schema: String,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Camera names; a centroid's camera id indexes this list.
    pub cameras: Vec<String>,
    /// Marker names; a centroid's label id indexes this list.
    #[serde(default)]
    pub labels: Vec<String>,
    /// Number of frames, when known when the file was started.
    #[serde(default)]
    pub frame_count: Option<u32>,
}
