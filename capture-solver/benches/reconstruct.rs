//! Criterion benchmarks of reconstruction per frame, on seeded synthetic scenes
//! (`CAMERAS` cameras, the 39-marker Plug-in-Gait set, `FRAMES` frames), single-threaded.

#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, Throughput};

use capture_solver::reconstruct::labelled::camera_map;
use capture_solver::reconstruct::pipeline::{reconstruct_stream, Mode, ReconstructConfig};
use capture_solver::synthetic::{generate, SceneConfig};

const CAMERAS: [usize; 4] = [8, 12, 16, 32];
const FRAMES: usize = 120;

fn reconstruct(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().ok();
    for mode in [Mode::Labelled, Mode::Unlabelled] {
        let mut group = c.benchmark_group(format!("reconstruct_{mode:?}").to_lowercase());
        group.throughput(Throughput::Elements(FRAMES as u64));
        group.sample_size(20);
        for cameras in CAMERAS {
            let mut cfg = SceneConfig {
                duration_secs: FRAMES as f64 / 120.0,
                ..SceneConfig::default()
            };
            cfg.rig.cameras = cameras;
            let Ok(scene) = generate(&cfg, None) else {
                continue;
            };
            if camera_map(&scene.rig, &scene.info).is_err() {
                continue;
            }
            let config = ReconstructConfig {
                mode,
                ..ReconstructConfig::default()
            };
            group.bench_with_input(BenchmarkId::from_parameter(cameras), &scene, |b, scene| {
                // The input frames are copied outside the timed routine (the stream takes
                // them by value; making them is the reader's work).
                b.iter_batched(
                    || scene.frames.clone(),
                    |input| {
                        let run = || {
                            let mut frames = input.into_iter();
                            let mut points = 0usize;
                            let _ = reconstruct_stream(
                                &scene.rig,
                                &scene.info,
                                || Ok::<_, std::convert::Infallible>(frames.next()),
                                &config,
                                |_, p| {
                                    points += p.len();
                                    Ok(())
                                },
                            );
                            points
                        };
                        match &pool {
                            Some(pool) => pool.install(run),
                            None => run(),
                        }
                    },
                    BatchSize::LargeInput,
                );
            });
        }
        group.finish();
    }
}

criterion_group!(benches, reconstruct);
criterion_main!(benches);
