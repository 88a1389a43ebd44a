//! The frame loop over a whole take: streaming (a batch of frames in memory at a time) and
//! parallel over chunks of frames (each chunk starts afresh; later frames of a chunk start
//! from predictions), with output in frame order and identical for any thread count.
//!
//! When the centroid noise σ is not given, it is estimated first from the take's leading
//! frames (see [`super::sigma`] and [`reconstruct_stream`]) and then fixed for the whole take.

use calibration::{CameraRig, Projector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::labelled::{self, camera_map, LabelledReport, PointFrame};
use super::sigma::{self, SigmaEstimate, SigmaEstimateConfig};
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
    /// Centroid noise σ per axis, pixels, for both modes: [`reconstruct_stream`] sets
    /// `triangulation.centroid_sigma_px` and `unlabelled.triangulation.centroid_sigma_px` to
    /// it. `None` (the default): estimated from the take's leading frames (see
    /// `sigma_estimate`) and reported in [`ReconstructReport::sigma_estimate`].
    pub centroid_sigma_px: Option<f64>,
    /// How σ is estimated when `centroid_sigma_px` is not given.
    pub sigma_estimate: SigmaEstimateConfig,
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
            centroid_sigma_px: None,
            sigma_estimate: SigmaEstimateConfig::default(),
            triangulation: TriangulationConfig::default(),
            unlabelled: UnlabelledConfig::default(),
            batch_frames: 1024,
            labelled_chunk_frames: labelled::CHUNK_FRAMES,
            parallel: true,
        }
    }
}

impl ReconstructConfig {
    /// The same config with one given centroid noise level for both modes (no estimate).
    pub fn with_sigma(mut self, sigma_px: f64) -> Self {
        self.centroid_sigma_px = Some(sigma_px);
        self.at_sigma(sigma_px)
    }

    /// The same config with both modes' triangulation at `sigma_px` (`centroid_sigma_px` as
    /// it was).
    fn at_sigma(mut self, sigma_px: f64) -> Self {
        self.triangulation.centroid_sigma_px = sigma_px;
        self.unlabelled.triangulation.centroid_sigma_px = sigma_px;
        self
    }

    /// Checks ranges, naming the field at fault.
    pub fn validate(&self) -> Result<(), ReconstructError> {
        self.triangulation.validate()?;
        self.unlabelled.validate()?;
        self.sigma_estimate.validate()?;
        if let Some(s) = self.centroid_sigma_px {
            if !(s.is_finite() && s > 0.0) {
                return Err(ReconstructError::Config {
                    field: "centroid_sigma_px",
                    what: format!("must be positive, got {s}"),
                });
            }
        }
        Ok(())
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
    /// Centroid noise σ the take was reconstructed with (given, estimated or the estimate's
    /// fallback), pixels.
    pub sigma_px: f64,
    /// The estimate of σ, when it was not given.
    pub sigma_estimate: Option<SigmaEstimate>,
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

    /// σ as estimated from the take, pixels (`None` when it was given, or when the estimate
    /// failed and the fallback was used).
    pub fn sigma_px_estimated(&self) -> Option<f64> {
        self.sigma_estimate.and_then(|e| e.sigma_px)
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

/// What every batch of a run shares: the rig's projectors and geometry, the camera map and
/// the chunking.
struct Context {
    projectors: Vec<Projector>,
    geo: RigGeometry,
    camera_of: Vec<usize>,
    chunk: usize,
}

type ChunkResult = (Vec<PointFrame>, LabelledReport, UnlabelledReport);

/// Reconstructs `frames` in chunks of `ctx.chunk` (in parallel when the config says so), the
/// results in frame order.
fn run_batch(
    ctx: &Context,
    frames: &[CentroidFrame],
    config: &ReconstructConfig,
) -> Vec<ChunkResult> {
    let run_chunk = |c: &[CentroidFrame]| -> ChunkResult {
        match config.mode {
            Mode::Labelled => {
                let (pts, r) = labelled::reconstruct_chunk(
                    &ctx.projectors,
                    &ctx.camera_of,
                    c,
                    &config.triangulation,
                );
                (pts, r, UnlabelledReport::default())
            }
            Mode::Unlabelled => {
                let (p, r) =
                    unlabelled::reconstruct_chunk(&ctx.geo, &ctx.camera_of, c, &config.unlabelled);
                (p, LabelledReport::default(), r)
            }
        }
    };
    if config.parallel {
        frames.par_chunks(ctx.chunk).map(run_chunk).collect()
    } else {
        frames.chunks(ctx.chunk).map(run_chunk).collect()
    }
}

/// Estimates σ on `frames` (see [`super::sigma`]): rounds of reconstruction, each at the
/// last round's estimate, from `sigma_estimate.initial_sigma_px`. Once a round's estimate is
/// within `tolerance` of the σ it ran at, that σ is the estimate, and the round's results are
/// returned with it: they are the window's output at that σ. Without settling, the last
/// round's estimate is returned, without results.
fn estimate_sigma(
    ctx: &Context,
    frames: &[CentroidFrame],
    config: &ReconstructConfig,
) -> (SigmaEstimate, Option<Vec<ChunkResult>>) {
    let est = &config.sigma_estimate;
    let mut out = SigmaEstimate {
        frames: frames.len(),
        ..SigmaEstimate::default()
    };
    let mut sigma_px = est.initial_sigma_px;
    let mut d2 = Vec::new();
    for round in 1..=est.max_iterations {
        let results = run_batch(ctx, frames, &config.at_sigma(sigma_px));
        d2.clear();
        let points = results.iter().flat_map(|r| r.0.iter());
        for (f, p) in frames.iter().zip(points) {
            sigma::leverage_corrected_residuals(&ctx.projectors, &ctx.camera_of, f, p, &mut d2);
        }
        out.iterations = round;
        out.residuals = d2.len();
        let next = (d2.len() >= est.min_residuals)
            .then(|| sigma::sigma_from_residuals(&mut d2))
            .flatten();
        let Some(next) = next else {
            out.sigma_px = None;
            return (out, None);
        };
        if (next - sigma_px).abs() <= est.tolerance * sigma_px {
            out.sigma_px = Some(sigma_px);
            return (out, Some(results));
        }
        sigma_px = next;
        out.sigma_px = Some(sigma_px);
    }
    (out, None)
}

/// Reconstructs a take read frame by frame from `source`, handing each frame and its
/// points to `sink` in frame order. At most `batch_frames` frames are held in memory, plus,
/// while σ is estimated, the estimate's window.
///
/// σ: `config.centroid_sigma_px` when given. Otherwise it is estimated before any point is
/// handed on, from the leading `sigma_estimate.window_secs` of the take, rounded up to whole
/// chunks (128 frames for 1 s at 120 Hz; doubled up to `max_window_secs` while it holds fewer
/// than `min_residuals` residuals): the window is reconstructed in rounds, each at the last
/// estimate (see [`super::sigma`]), until the estimate settles; it is then fixed for the
/// whole take, the window's frames included (the last round's points are theirs), and
/// reported.
/// The output is therefore that of a run given the estimate as σ: the same for any batch
/// size and thread count. When no estimate can be made, `fallback_sigma_px` is used and
/// the report says so (`sigma_estimate.sigma_px` is `None`).
pub fn reconstruct_stream<E>(
    rig: &CameraRig,
    info: &TakeInfo,
    mut source: impl FnMut() -> Result<Option<CentroidFrame>, E>,
    config: &ReconstructConfig,
    mut sink: impl FnMut(&CentroidFrame, PointFrame) -> Result<(), E>,
) -> Result<ReconstructReport, StreamError<E>> {
    config.validate()?;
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
    let ctx = Context {
        projectors,
        geo,
        camera_of,
        chunk,
    };
    let batch = config.batch_frames.max(1).div_ceil(chunk) * chunk;
    let mut report = ReconstructReport::default();
    // Frames read for the estimate, handed to the frame loop first (with their results when the
    // estimate's last round made them at the final σ); whether the source ended.
    let mut ahead: Vec<CentroidFrame> = Vec::new();
    let mut ahead_done: Option<Vec<ChunkResult>> = None;
    let mut ended = false;
    let config = if let Some(s) = config.centroid_sigma_px {
        report.sigma_px = s;
        config.at_sigma(s)
    } else {
        let est = &config.sigma_estimate;
        // Whole chunks, so that the window's chunks are those of the run that follows.
        let whole =
            |secs: f64| SigmaEstimateConfig::frames(secs, info.rate_hz).div_ceil(chunk) * chunk;
        let mut want = whole(est.window_secs);
        let most = whole(est.max_window_secs);
        let (estimate, results) = loop {
            while ahead.len() < want && !ended {
                match source().map_err(StreamError::Io)? {
                    Some(f) => ahead.push(f),
                    None => ended = true,
                }
            }
            let (e, results) = estimate_sigma(&ctx, &ahead, config);
            if e.sigma_px.is_some() || ended || want >= most {
                break (e, results);
            }
            want = (want * 2).min(most);
        };
        // The last round ran at the estimate: its results are the window's output (the
        // window is whole chunks, or the whole take, so its chunks are the run's).
        if let Some(results) = results.filter(|_| ended || ahead.len() % chunk == 0) {
            ahead_done = Some(results);
        }
        let s = estimate.sigma_px.unwrap_or(est.fallback_sigma_px);
        report.sigma_px = s;
        report.sigma_estimate = Some(estimate);
        config.at_sigma(s)
    };
    let mut lab = LabelledReport::default();
    let mut unl = UnlabelledReport::default();
    if let Some(results) = ahead_done {
        emit(&ahead, results, &mut lab, &mut unl, &mut sink)?;
        report.frames += ahead.len();
        ahead.clear();
    }
    let mut ahead = ahead.into_iter();
    let mut frames: Vec<CentroidFrame> = Vec::with_capacity(batch);
    loop {
        frames.clear();
        while frames.len() < batch {
            let next = match ahead.next() {
                Some(f) => Some(f),
                None if !ended => source().map_err(StreamError::Io)?,
                None => None,
            };
            if let Some(f) = next {
                frames.push(f);
            } else {
                ended = true;
                break;
            }
        }
        if frames.is_empty() {
            break;
        }
        let results = run_batch(&ctx, &frames, &config);
        emit(&frames, results, &mut lab, &mut unl, &mut sink)?;
        report.frames += frames.len();
    }
    match config.mode {
        Mode::Labelled => report.labelled = Some(lab),
        Mode::Unlabelled => report.unlabelled = Some(unl),
    }
    Ok(report)
}

/// Hands the results of `frames` to `sink` in frame order, adding their counts.
fn emit<E>(
    frames: &[CentroidFrame],
    results: Vec<ChunkResult>,
    lab: &mut LabelledReport,
    unl: &mut UnlabelledReport,
    sink: &mut impl FnMut(&CentroidFrame, PointFrame) -> Result<(), E>,
) -> Result<(), StreamError<E>> {
    let mut it = frames.iter();
    for (pts, r_lab, r_unl) in results {
        *lab = std::mem::take(lab).merge(r_lab);
        *unl = std::mem::take(unl).merge(&r_unl);
        for p in pts {
            if let Some(f) = it.next() {
                sink(f, p).map_err(StreamError::Io)?;
            }
        }
    }
    Ok(())
}

/// State a frame-by-frame run carries from one frame to the next: the chunk's tracks
/// (unlabelled) or buffers and predictions (labelled).
enum FrameState {
    Labelled(Box<labelled::FrameBuffers>),
    Unlabelled(Option<Vec<unlabelled::Track>>),
}

/// Reconstructs frames one at a time as they arrive (a live feed), with the same chunking
/// as [`reconstruct_stream`]: the state is dropped every chunk of frames, counted from the
/// first frame pushed, so a take pushed frame by frame gives the points
/// [`reconstruct_stream`] gives with the same σ (tested). σ must be given
/// (`centroid_sigma_px`): there is no look-ahead to estimate it from. Memory: one frame.
pub struct FrameReconstructor {
    ctx: Context,
    config: ReconstructConfig,
    state: FrameState,
    pushed: usize,
    lab: LabelledReport,
    unl: UnlabelledReport,
}

impl FrameReconstructor {
    /// A reconstructor for frames of a take described by `info` seen by `rig`. Errors when
    /// the config is invalid, σ is not given, or the take names a camera the rig lacks.
    pub fn new(
        rig: &CameraRig,
        info: &TakeInfo,
        config: &ReconstructConfig,
    ) -> Result<Self, ReconstructError> {
        config.validate()?;
        let Some(sigma_px) = config.centroid_sigma_px else {
            return Err(ReconstructError::Config {
                field: "centroid_sigma_px",
                what: "must be given when frames are reconstructed as they arrive".into(),
            });
        };
        let config = config.at_sigma(sigma_px);
        let camera_of = camera_map(rig, info)?;
        let projectors: Vec<Projector> = rig
            .cameras
            .iter()
            .map(calibration::Camera::projector)
            .collect();
        let geo = RigGeometry::new(projectors.clone());
        let chunk = match config.mode {
            Mode::Labelled => config.labelled_chunk_frames.max(1),
            Mode::Unlabelled => config.unlabelled.chunk_frames.max(1),
        };
        let state = match config.mode {
            Mode::Labelled => FrameState::Labelled(Box::default()),
            Mode::Unlabelled => FrameState::Unlabelled(None),
        };
        Ok(Self {
            ctx: Context {
                projectors,
                geo,
                camera_of,
                chunk,
            },
            config,
            state,
            pushed: 0,
            lab: LabelledReport::default(),
            unl: UnlabelledReport::default(),
        })
    }

    /// Reconstructs the next frame.
    pub fn push(&mut self, frame: &CentroidFrame) -> PointFrame {
        let fresh = self.pushed % self.ctx.chunk == 0;
        self.pushed += 1;
        match &mut self.state {
            FrameState::Labelled(buffers) => {
                if fresh {
                    **buffers = labelled::FrameBuffers::default();
                }
                let (p, r) = labelled::reconstruct_frame_with(
                    &self.ctx.projectors,
                    &self.ctx.camera_of,
                    frame,
                    &self.config.triangulation,
                    buffers,
                );
                self.lab = std::mem::take(&mut self.lab).merge(r);
                p
            }
            FrameState::Unlabelled(tracks) => {
                if fresh {
                    *tracks = None;
                }
                let (p, next, r) = unlabelled::reconstruct_frame(
                    &self.ctx.geo,
                    &self.ctx.camera_of,
                    frame,
                    tracks.as_deref(),
                    &self.config.unlabelled,
                );
                self.unl = std::mem::take(&mut self.unl).merge(&r);
                *tracks = Some(next);
                p
            }
        }
    }

    /// The counts so far.
    pub fn report(&self) -> ReconstructReport {
        let mut report = ReconstructReport {
            frames: self.pushed,
            sigma_px: self.config.triangulation.centroid_sigma_px,
            ..ReconstructReport::default()
        };
        match self.config.mode {
            Mode::Labelled => report.labelled = Some(self.lab.clone()),
            Mode::Unlabelled => report.unlabelled = Some(self.unl.clone()),
        }
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_pushed_one_by_one_give_the_streamed_points_in_both_modes() {
        let cfg = crate::synthetic::SceneConfig {
            duration_secs: 1.2,
            ..crate::synthetic::SceneConfig::default()
        };
        let s = crate::synthetic::generate(&cfg, None).expect("scene");
        for mode in [Mode::Labelled, Mode::Unlabelled] {
            let config = ReconstructConfig {
                mode,
                ..ReconstructConfig::default()
            }
            .with_sigma(0.2);
            let mut streamed = Vec::new();
            let mut frames = s.frames.iter();
            let r = reconstruct_stream(
                &s.rig,
                &s.info,
                || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
                &config,
                |_, p| {
                    streamed.push(p);
                    Ok(())
                },
            )
            .expect("streams");
            let mut live = FrameReconstructor::new(&s.rig, &s.info, &config).expect("config");
            let pushed: Vec<PointFrame> = s.frames.iter().map(|f| live.push(f)).collect();
            assert!(streamed.iter().map(|p| p.positions_m.len()).sum::<usize>() > 0);
            assert!(pushed == streamed, "{mode:?}: points differ");
            // Counts agree; the residual sum only to rounding (it is added up in another order).
            let ours = live.report();
            assert_eq!(
                (ours.frames, ours.points()),
                (r.frames, r.points()),
                "{mode:?}"
            );
            let (a, b) = (ours.mean_residual_px(), r.mean_residual_px());
            assert!(
                a.zip(b).is_some_and(|(a, b)| (a - b).abs() < 1e-12),
                "{mode:?}: {a:?} {b:?}"
            );
        }
    }

    #[test]
    fn a_frame_reconstructor_needs_sigma() {
        let cfg = crate::synthetic::SceneConfig {
            duration_secs: 0.1,
            ..crate::synthetic::SceneConfig::default()
        };
        let s = crate::synthetic::generate(&cfg, None).expect("scene");
        let e = FrameReconstructor::new(&s.rig, &s.info, &ReconstructConfig::default());
        assert!(e.is_err());
    }
}
