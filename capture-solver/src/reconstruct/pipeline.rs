//! The frame loop over a whole take: streaming (a batch of frames in memory at a time) and
//! parallel over chunks of frames (each chunk starts afresh; later frames of a chunk start
//! from predictions), with output in frame order and identical for any thread count.

use calibration::{CameraRig, Projector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::labelled::{self, camera_map, LabelledReport, PointFrame};
use super::triangulate::TriangulationConfig;
use super::unlabelled::{self, RigGeometry, UnlabelledConfig, UnlabelledReport};
use super::ReconstructError;
use crate::take::{CentroidFrame, TakeInfo};

/// Which reconstruction to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Centroids carry marker labels: one point per label.
    Labelled,
    /// Anonymous centroids: multi-view correspondence, then triangulation.
    Unlabelled,
}

/// Options of the frame loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReconstructConfig {
    /// Labelled or unlabelled.
    pub mode: Mode,
    /// Options of labelled triangulation.
    pub triangulation: TriangulationConfig,
    /// Options of unlabelled reconstruction.
    pub unlabelled: UnlabelledConfig,
    /// Frames held in memory at once (rounded up to whole chunks).
    pub batch_frames: usize,
    /// Labelled mode: frames one worker reconstructs in a row with the same buffers (see
    /// [`labelled::reconstruct_chunk`]). Chunks are independent (so the output does not
    /// depend on the thread count); within one, each label's point starts from its
    /// prediction from the previous two frames, which normally changes the output only within
    /// the 1e-6 m convergence tolerance of triangulation (a view at the residual gate may be
    /// decided differently).
    pub labelled_chunk_frames: usize,
    /// Run batches in parallel (the serial path exists to check they agree).
    pub parallel: bool,
}

impl Default for ReconstructConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Unlabelled,
            triangulation: TriangulationConfig::default(),
            unlabelled: UnlabelledConfig::default(),
            batch_frames: 1024,
            labelled_chunk_frames: labelled::CHUNK_FRAMES,
            parallel: true,
        }
    }
}

impl ReconstructConfig {
    /// The same config with one centroid noise level for both modes.
    pub fn with_sigma(mut self, sigma_px: f64) -> Self {
        self.triangulation.centroid_sigma_px = sigma_px;
        self.unlabelled.triangulation.centroid_sigma_px = sigma_px;
        self
    }
}

/// Counts of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReconstructReport {
    /// Frames processed.
    pub frames: usize,
    /// Labelled-mode counts.
    pub labelled: Option<LabelledReport>,
    /// Unlabelled-mode counts.
    pub unlabelled: Option<UnlabelledReport>,
}

impl ReconstructReport {
    /// Points reconstructed.
    pub fn points(&self) -> usize {
        self.labelled.as_ref().map_or(0, |r| r.points)
            + self.unlabelled.as_ref().map_or(0, UnlabelledReport::points)
    }

    /// Mean reprojection residual, pixels.
    pub fn mean_residual_px(&self) -> Option<f64> {
        self.labelled
            .as_ref()
            .and_then(LabelledReport::mean_residual_px)
            .or_else(|| {
                self.unlabelled
                    .as_ref()
                    .and_then(UnlabelledReport::mean_residual_px)
            })
    }
}

/// Error of a streamed run: the source or sink failed, or the config or rig is unusable.
#[derive(Debug, thiserror::Error)]
pub enum StreamError<E> {
    /// Reconstruction could not start.
    #[error(transparent)]
    Reconstruct(#[from] ReconstructError),
    /// Reading frames or writing points failed.
    #[error("{0}")]
    Io(E),
}

/// Reconstructs a take read frame by frame from `source`, handing each frame and its
/// points to `sink` in frame order. At most `batch_frames` frames are held in memory.
pub fn reconstruct_stream<E>(
    rig: &CameraRig,
    info: &TakeInfo,
    mut source: impl FnMut() -> Result<Option<CentroidFrame>, E>,
    config: &ReconstructConfig,
    mut sink: impl FnMut(&CentroidFrame, PointFrame) -> Result<(), E>,
) -> Result<ReconstructReport, StreamError<E>> {
    config.triangulation.validate()?;
    config.unlabelled.validate()?;
    let camera_of = camera_map(rig, info)?;
    let projectors: Vec<Projector> = rig
        .cameras
        .iter()
        .map(calibration::Camera::projector)
        .collect();
    let geo = RigGeometry::new(projectors.clone());
    let chunk = match config.mode {
        Mode::Labelled => config.labelled_chunk_frames.max(1),
        Mode::Unlabelled => config.unlabelled.chunk_frames,
    };
    let batch = config.batch_frames.max(1).div_ceil(chunk) * chunk;
    let mut report = ReconstructReport::default();
    let mut lab = LabelledReport::default();
    let mut unl = UnlabelledReport::default();
    let mut frames: Vec<CentroidFrame> = Vec::with_capacity(batch);
    loop {
        frames.clear();
        while frames.len() < batch {
            match source().map_err(StreamError::Io)? {
                Some(f) => frames.push(f),
                None => break,
            }
        }
        if frames.is_empty() {
            break;
        }
        let run_chunk =
            |c: &[CentroidFrame]| -> (Vec<PointFrame>, LabelledReport, UnlabelledReport) {
                match config.mode {
                    Mode::Labelled => {
                        let (pts, r) = labelled::reconstruct_chunk(
                            &projectors,
                            &camera_of,
                            c,
                            &config.triangulation,
                        );
                        (pts, r, UnlabelledReport::default())
                    }
                    Mode::Unlabelled => {
                        let (p, r) =
                            unlabelled::reconstruct_chunk(&geo, &camera_of, c, &config.unlabelled);
                        (p, LabelledReport::default(), r)
                    }
                }
            };
        let results: Vec<_> = if config.parallel {
            frames.par_chunks(chunk).map(run_chunk).collect()
        } else {
            frames.chunks(chunk).map(run_chunk).collect()
        };
        let mut it = frames.iter();
        for (pts, r_lab, r_unl) in results {
            lab = lab.merge(r_lab);
            unl = unl.merge(&r_unl);
            for p in pts {
                if let Some(f) = it.next() {
                    sink(f, p).map_err(StreamError::Io)?;
                }
            }
        }
        report.frames += frames.len();
    }
    match config.mode {
        Mode::Labelled => report.labelled = Some(lab),
        Mode::Unlabelled => report.unlabelled = Some(unl),
    }
    Ok(report)
}
