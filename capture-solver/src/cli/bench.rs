//! `capture-solver bench --json`: throughput of each pipeline stage on seeded synthetic
//! scenes, printed as JSON. Times are per frame per core (one-thread pool) plus the speed-up
//! of a two-thread pool; the machine is shared, so each figure is the best of `repeats`.
//!
//! `pipeline_tracking` is the whole pipeline of tracking mode on one take (12 cameras, the
//! default 39-marker set, 5 % ghosts, occlusion): unlabelled reconstruction, linking and
//! labelling with the distance model (seeds found from the model), IK of the default
//! skeleton; its figure also has the parts and the cost of cold frames (a frame put through
//! with no state from earlier frames: a first frame, or one after the track was lost).
//!
//! **Memory.** Each figure carries the peak resident memory of the process while its stage
//! ran (`peak_rss_mib`) and the resident memory just before (`rss_before_mib`): on Linux the
//! peak is reset by writing `5` to `/proc/self/clear_refs` before the stage and read as
//! `VmHWM` from `/proc/self/status` after it. Limits: the figure is the whole process's,
//! so it includes what the bench holds for the stage (the generated scene, its input
//! frames); the difference of the two is what the stage itself added, at a resolution of
//! pages; memory the allocator freed earlier but kept counts in both; the peak is over every
//! repeat with both thread pools. Elsewhere (no `/proc`) both are `null`.

use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use super::live::Percentiles;
use crate::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use crate::synthetic::{self, SceneConfig};

/// Camera counts measured.
pub const CAMERA_COUNTS: [usize; 4] = [8, 12, 16, 32];
/// Frames per measured scene.
pub const FRAMES: usize = 480;

#[derive(Debug, Serialize)]
struct StageFigure {
    stage: &'static str,
    cameras: usize,
    markers: usize,
    frames: usize,
    us_per_frame_1_thread: f64,
    us_per_frame_2_threads: f64,
    speedup_1_to_2_threads: f64,
    points_per_frame: f64,
    /// The two-thread time per frame times the two cores.
    us_per_frame_per_core_2_threads: f64,
    /// Resident memory of the process when the stage started, MiB.
    rss_before_mib: Option<f64>,
    /// Peak resident memory of the process while the stage ran, MiB.
    peak_rss_mib: Option<f64>,
    /// The parts of a whole-pipeline figure.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    parts: Vec<PartFigure>,
    /// Cold frames of a whole-pipeline figure.
    #[serde(skip_serializing_if = "Option::is_none")]
    cold_frames: Option<ColdFigure>,
}

/// One part of a whole-pipeline figure.
#[derive(Debug, Serialize)]
struct PartFigure {
    stage: &'static str,
    us_per_frame_1_thread: f64,
    us_per_frame_2_threads: f64,
}

/// Frames put through the pipeline with no earlier state, one thread, microseconds.
#[derive(Debug, Serialize)]
struct ColdFigure {
    /// Frames measured (spread over the take).
    samples: usize,
    /// Of those, frames the labelling named points in (seeds found on the frame alone).
    labelled: usize,
    /// The whole frame.
    total_us: Percentiles,
    reconstruct_us: Percentiles,
    track_label_us: Percentiles,
    ik_us: Percentiles,
}

impl StageFigure {
    /// A figure from the best wall times with one and two threads, seconds, and the points
    /// (or observations) handled in all `frames`.
    fn from_times(
        stage: &'static str,
        cameras: usize,
        markers: usize,
        frames: usize,
        (t1, t2): (f64, f64),
        points: usize,
    ) -> Self {
        let n = frames as f64;
        Self {
            stage,
            cameras,
            markers,
            frames,
            us_per_frame_1_thread: t1 / n * 1e6,
            us_per_frame_2_threads: t2 / n * 1e6,
            speedup_1_to_2_threads: t1 / t2,
            points_per_frame: points as f64 / n,
            us_per_frame_per_core_2_threads: 2.0 * t2 / n * 1e6,
            rss_before_mib: None,
            peak_rss_mib: None,
            parts: Vec::new(),
            cold_frames: None,
        }
    }

    /// The figure with the memory `watch` saw since it started.
    fn with_memory(mut self, watch: &MemoryWatch) -> Self {
        self.rss_before_mib = watch.before_kib.map(mib);
        self.peak_rss_mib = watch.before_kib.and(peak_kib()).map(mib);
        self
    }
}

fn mib(kib: u64) -> f64 {
    kib as f64 / 1024.0
}

/// A field of `/proc/self/status` in kB (`VmRSS`, `VmHWM`); `None` where there is none.
fn status_kib(field: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    text.lines().find_map(|l| {
        let rest = l.strip_prefix(field)?.strip_prefix(':')?;
        rest.trim().strip_suffix("kB")?.trim().parse().ok()
    })
}

/// The process's peak resident memory since the last reset, kB.
fn peak_kib() -> Option<u64> {
    status_kib("VmHWM")
}

/// The peak resident memory reset at the start of a stage, and the resident memory then.
struct MemoryWatch {
    before_kib: Option<u64>,
}

impl MemoryWatch {
    /// Resets the peak (Linux: `5` to `/proc/self/clear_refs`); `before_kib` is `None` when
    /// the peak cannot be reset, so that no figure claims a peak of this stage alone.
    fn start() -> Self {
        let reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
        Self {
            before_kib: if reset { status_kib("VmRSS") } else { None },
        }
    }
}

#[derive(Debug, Serialize)]
struct BenchReport {
    schema: &'static str,
    repeats: usize,
    figures: Vec<StageFigure>,
}

/// Best wall times of reconstructing `scene` with one and with two threads, seconds, and
/// the points reconstructed. The one- and two-thread runs alternate, so that both are taken
/// over the same stretch of time on a shared machine.
fn time_reconstruct(
    scene: &synthetic::Scene,
    mode: Mode,
    repeats: usize,
) -> Result<((f64, f64), usize)> {
    let pools = [1, 2].map(|threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .context("building the thread pool")
    });
    let [one, two] = pools;
    let (one, two) = (one?, two?);
    let config = ReconstructConfig {
        mode,
        ..ReconstructConfig::default()
    }
    .with_sigma(scene.config.noise.centroid_sigma_px);
    let mut best = [f64::INFINITY; 2];
    let mut points = 0;
    for _ in 0..repeats {
        for (k, pool) in [&one, &two].into_iter().enumerate() {
            // The input frames are copied before the clock starts: the stream takes them by
            // value, and making them is the reader's work, not reconstruction's.
            let mut frames = scene.frames.clone().into_iter();
            let t = Instant::now();
            let mut count = 0usize;
            pool.install(|| {
                reconstruct_stream(
                    &scene.rig,
                    &scene.info,
                    || Ok::<_, std::convert::Infallible>(frames.next()),
                    &config,
                    |_, p| {
                        count += p.len();
                        Ok(())
                    },
                )
            })
            .map_err(|e| anyhow::anyhow!("{e}"))?;
            best[k] = best[k].min(t.elapsed().as_secs_f64());
            points = count;
        }
    }
    Ok(((best[0], best[1]), points))
}

/// The `pipeline_tracking` figure: the whole pipeline of tracking mode at 12 cameras, with
/// one and two threads (alternating), its parts, and [`COLD_SAMPLES`] cold frames.
fn pipeline_figure(repeats: usize) -> Result<StageFigure> {
    let was_quiet = super::progress::quiet();
    // The labelling prints a summary per run; the JSON is the output here.
    super::progress::set_quiet(true);
    let r = (|| -> Result<StageFigure> {
        let bench = super::track::PipelineBench::new(12, FRAMES)?;
        let watch = MemoryWatch::start();
        let mut best: [Option<super::track::PipelineTimes>; 2] = [None, None];
        for _ in 0..repeats {
            for (k, threads) in [1, 2].into_iter().enumerate() {
                let t = bench.time(threads, 1)?;
                if best[k].is_none_or(|b| t.total_secs < b.total_secs) {
                    best[k] = Some(t);
                }
            }
        }
        let [Some(one), Some(two)] = best else {
            anyhow::bail!("pipeline_tracking: no run");
        };
        let cold = bench.cold_frames(COLD_SAMPLES)?;
        let n = bench.frames() as f64;
        let us = |secs: f64| secs / n * 1e6;
        let part = |stage, f: fn(&super::track::PipelineTimes) -> f64| PartFigure {
            stage,
            us_per_frame_1_thread: us(f(&one)),
            us_per_frame_2_threads: us(f(&two)),
        };
        let mut figure = StageFigure::from_times(
            "pipeline_tracking",
            12,
            bench.markers(),
            bench.frames(),
            (one.total_secs, two.total_secs),
            one.points,
        )
        .with_memory(&watch);
        figure.parts = vec![
            part("reconstruct_unlabelled", |t| t.reconstruct_secs),
            part("track_label", |t| t.track_label_secs),
            part("ik", |t| t.ik_secs),
        ];
        let of = |f: fn(&super::track::ColdFrame) -> f64| {
            Percentiles::of(&cold.iter().map(f).collect::<Vec<_>>())
        };
        figure.cold_frames = Some(ColdFigure {
            samples: cold.len(),
            labelled: cold.iter().filter(|c| c.labelled).count(),
            total_us: of(|c| c.reconstruct_us + c.track_label_us + c.ik_us),
            reconstruct_us: of(|c| c.reconstruct_us),
            track_label_us: of(|c| c.track_label_us),
            ik_us: of(|c| c.ik_us),
        });
        Ok(figure)
    })();
    super::progress::set_quiet(was_quiet);
    r
}

/// Cold frames measured by `pipeline_tracking`.
pub const COLD_SAMPLES: usize = 24;

/// The stages measured.
pub const STAGES: [&str; 10] = [
    "reconstruct_labelled",
    "reconstruct_unlabelled",
    "track_label",
    "track_label_skeleton",
    "ik",
    "calibrate",
    "rigid_pose",
    "rigid_search",
    "face_weights",
    "pipeline_tracking",
];

/// Runs the benchmark and prints JSON (or a table).
pub fn run(
    json: bool,
    repeats: usize,
    only: Option<&str>,
    cameras_only: Option<usize>,
) -> Result<()> {
    if let Some(stage) = only.filter(|o| !STAGES.contains(o)) {
        anyhow::bail!(
            "--stage {stage:?} is not a stage; the stages are {}",
            STAGES.join(", ")
        );
    }
    let repeats = repeats.max(1);
    let mut figures = Vec::new();
    for cameras in CAMERA_COUNTS
        .into_iter()
        .filter(|c| cameras_only.is_none_or(|o| o == *c))
    {
        let mut cfg = SceneConfig {
            duration_secs: FRAMES as f64 / 120.0,
            ..SceneConfig::default()
        };
        cfg.rig.cameras = cameras;
        let scene = synthetic::generate(&cfg, None).context("generating the benchmark scene")?;
        for (stage, mode) in [
            ("reconstruct_labelled", Mode::Labelled),
            ("reconstruct_unlabelled", Mode::Unlabelled),
        ] {
            if only.is_some_and(|o| o != stage) {
                continue;
            }
            let watch = MemoryWatch::start();
            let (times, points) = time_reconstruct(&scene, mode, repeats)?;
            figures.push(
                StageFigure::from_times(
                    stage,
                    cameras,
                    scene.markers.len(),
                    scene.frames.len(),
                    times,
                    points,
                )
                .with_memory(&watch),
            );
        }
    }
    // Linking + labelling one take (12 cameras, 5 % ghosts, 30 % of markers gapped), with the
    // distance model and by fitting the subject's skeleton.
    for (stage, by_skeleton) in [("track_label", false), ("track_label_skeleton", true)] {
        if only.is_some_and(|o| o != stage) || cameras_only.is_some_and(|c| c != 12) {
            continue;
        }
        let watch = MemoryWatch::start();
        let (t1, markers, points) =
            super::track::bench_track_label(FRAMES, 1, repeats, by_skeleton)?;
        let (t2, _, _) = super::track::bench_track_label(FRAMES, 2, repeats, by_skeleton)?;
        figures.push(
            StageFigure::from_times(stage, 12, markers, FRAMES, (t1, t2), points)
                .with_memory(&watch),
        );
    }
    if only.is_none_or(|o| o == "ik") && cameras_only.is_none() {
        let watch = MemoryWatch::start();
        let (t1, markers, _) = super::solve::bench_ik(FRAMES, 1, repeats)?;
        let (t2, _, _) = super::solve::bench_ik(FRAMES, 2, repeats)?;
        figures.push(
            StageFigure::from_times("ik", 0, markers, FRAMES, (t1, t2), markers * FRAMES)
                .with_memory(&watch),
        );
    }
    if only.is_none_or(|o| o == "calibrate") && cameras_only.is_none_or(|c| c == 12) {
        // Full wand calibration of 12 cameras from 2000 frames; per frame = total / frames.
        let watch = MemoryWatch::start();
        let (t1, frames, observations) = super::calibrate::bench_calibration(1, repeats)?;
        let (t2, _, _) = super::calibrate::bench_calibration(2, repeats)?;
        figures.push(
            StageFigure::from_times("calibrate", 12, 3, frames, (t1, t2), observations)
                .with_memory(&watch),
        );
    }
    // One prop of 5 markers among a walker's 39 (12 cameras): the pose solve per frame while
    // tracking, and the pattern search from scratch. A prop is solved frame after frame on
    // one thread (props and takes are the parallel units), so both columns are one thread.
    for (stage, search) in [("rigid_pose", false), ("rigid_search", true)] {
        if only.is_some_and(|o| o != stage) || cameras_only.is_some_and(|c| c != 12) {
            continue;
        }
        let watch = MemoryWatch::start();
        let (t, frames, points) = super::rigid::bench_rigid(FRAMES, repeats, search)?;
        figures.push(
            StageFigure::from_times(stage, 12, 5, frames, (t, t), points).with_memory(&watch),
        );
    }
    // The synthetic face (40 markers, 12 shapes, 0.2 mm noise) solved frame after frame on
    // one thread (the smoothness term chains the frames), so both columns are one thread.
    if only.is_none_or(|o| o == "face_weights") && cameras_only.is_none() {
        let watch = MemoryWatch::start();
        let (t, frames) = super::face::bench_face(FRAMES, repeats)?;
        figures.push(
            StageFigure::from_times("face_weights", 0, 40, frames, (t, t), frames * 40)
                .with_memory(&watch),
        );
    }
    if only.is_none_or(|o| o == "pipeline_tracking") && cameras_only.is_none_or(|c| c == 12) {
        figures.push(pipeline_figure(repeats)?);
    }
    if figures.is_empty() {
        anyhow::bail!(
            "nothing measures {} at --cameras {}: reconstruction runs at {:?} cameras, tracking, \
             calibration and pipeline_tracking at 12, ik without --cameras",
            only.unwrap_or("any stage"),
            cameras_only.map_or("-".to_owned(), |c| c.to_string()),
            CAMERA_COUNTS
        );
    }
    let report = BenchReport {
        schema: "capture-solver/bench/v1",
        repeats,
        figures,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{:<24} {:>7} {:>12} {:>12} {:>8}",
            "stage", "cameras", "µs/frame 1t", "µs/frame 2t", "speed-up"
        );
        for f in &report.figures {
            println!(
                "{:<24} {:>7} {:>12.1} {:>12.1} {:>8.2}",
                f.stage,
                f.cameras,
                f.us_per_frame_1_thread,
                f.us_per_frame_2_threads,
                f.speedup_1_to_2_threads
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_of_a_stage_counts_what_it_touched() {
        let watch = MemoryWatch::start();
        let Some(before) = watch.before_kib else {
            eprintln!("no /proc/self/clear_refs here: the peak is not measured");
            return;
        };
        // 64 MiB written page by page, so that it is resident.
        let block = vec![1u8; 64 << 20];
        std::hint::black_box(&block);
        let figure = StageFigure::from_times("x", 0, 0, 1, (1.0, 1.0), 0).with_memory(&watch);
        let peak = figure.peak_rss_mib.expect("a peak with a reset");
        assert!(
            peak - mib(before) >= 60.0,
            "peak {peak} MiB, before {before} kB"
        );
        drop(block);
        // After a reset the old peak is gone.
        let again = MemoryWatch::start();
        let figure = StageFigure::from_times("x", 0, 0, 1, (1.0, 1.0), 0).with_memory(&again);
        assert!(figure.peak_rss_mib.expect("a peak") < peak - 30.0);
    }

    #[test]
    fn the_whole_pipeline_labels_and_solves_warm_and_cold_frames() {
        let bench = super::super::track::PipelineBench::new(12, 48).expect("builds");
        let t = bench.time(1, 1).expect("runs");
        assert!(t.points > 48 * 30, "{} points", t.points);
        assert!(t.reconstruct_secs > 0.0 && t.track_label_secs > 0.0 && t.ik_secs > 0.0);
        let cold = bench.cold_frames(3).expect("runs");
        assert_eq!(cold.len(), 3);
        assert!(
            cold.iter().all(|c| c.labelled),
            "a cold frame was not labelled"
        );
    }

    #[test]
    fn an_unknown_stage_or_a_camera_count_nothing_runs_at_is_an_error() {
        let e = super::run(false, 1, Some("reconstruct"), None).expect_err("unknown stage");
        assert!(e.to_string().contains("reconstruct_labelled"), "{e}");
        let e = super::run(false, 1, Some("reconstruct_labelled"), Some(7)).expect_err("7");
        assert!(e.to_string().contains("--cameras 7"), "{e}");
        assert!(super::run(false, 1, Some("ik"), Some(12)).is_err());
    }
}
