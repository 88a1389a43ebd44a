//! `capture-solver solve`: fits a skeleton to a labelled marker take and writes
//! `solved.bvh`, `solved.glb`, the per-frame report `ik_frames.csv` (marker RMS and max in
//! mm, worst marker, iterations, termination) and `solved_joints.csv` (world joint
//! positions, metres, Z up); the demo's IK stage; the IK benchmark figure.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use glam::DVec3;

use crate::io::{self, report::Report, write_atomic, write_text_atomic};
use crate::skeleton::animation::{AnimJoint, Animation};
use crate::skeleton::calibrate::{self, CalibrationConfig};
use crate::skeleton::default::{self, BodySkeleton};
use crate::skeleton::ik::{self, IkConfig, MarkerTake, SkeletonTake};
use crate::skeleton::Skeleton;
use crate::synthetic::{self, Motion, Scene};
use crate::track::fill;
use crate::track::take::{FillMethod, MarkerTake as TrackTake};

/// Labelled marker samples by name, as read from a file.
#[derive(Debug)]
struct NamedTake {
    rate_hz: Option<f64>,
    names: Vec<String>,
    frames: usize,
    /// frames × names.
    positions_m: Vec<Option<DVec3>>,
}

/// Reads `points.csv` (as `reconstruct` writes it; unlabelled rows are skipped).
fn read_points_csv(path: &Path) -> Result<NamedTake> {
    let text = io::read_text(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .with_context(|| format!("{}: empty file", path.display()))?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .with_context(|| format!("{}: line 1: no column {name:?}", path.display()))
    };
    let (cf, cl, cx, cy, cz) = (
        col("frame")?,
        col("label")?,
        col("x_m")?,
        col("y_m")?,
        col("z_m")?,
    );
    let mut rows: Vec<(usize, String, DVec3)> = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        let get = |c: usize, what: &str| {
            fields
                .get(c)
                .copied()
                .with_context(|| format!("{}: line {}: missing {what}", path.display(), i + 2))
        };
        let label = get(cl, "label")?.trim();
        if label.is_empty() {
            continue;
        }
        let num = |c: usize, what: &str| -> Result<f64> {
            let s = get(c, what)?;
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| {
                    format!(
                        "{}: line {}: {what} {s:?} is not a finite number",
                        path.display(),
                        i + 2
                    )
                })
        };
        let frame = get(cf, "frame")?
            .trim()
            .parse::<usize>()
            .with_context(|| format!("{}: line {}: bad frame number", path.display(), i + 2))?;
        rows.push((
            frame,
            label.to_owned(),
            DVec3::new(num(cx, "x_m")?, num(cy, "y_m")?, num(cz, "z_m")?),
        ));
    }
    let mut names: Vec<String> = rows.iter().map(|r| r.1.clone()).collect();
    names.sort();
    names.dedup();
    let frames = rows.iter().map(|r| r.0 + 1).max().unwrap_or(0);
    let mut positions_m = vec![None; frames * names.len()];
    for (f, label, p) in rows {
        if let Ok(m) = names.binary_search(&label) {
            if let Some(slot) = positions_m.get_mut(f * names.len() + m) {
                *slot = Some(p);
            }
        }
    }
    Ok(NamedTake {
        rate_hz: None,
        names,
        frames,
        positions_m,
    })
}

fn read_trc(path: &Path) -> Result<NamedTake> {
    let text = io::read_text(path)?;
    let trc = io::trc::parse_trc(&text, &path.display().to_string())?;
    let frames = trc.num_frames();
    let mut positions_m = Vec::with_capacity(frames * trc.num_markers());
    for f in 0..frames {
        for m in 0..trc.num_markers() {
            positions_m.push(trc.at_zup(f, m));
        }
    }
    Ok(NamedTake {
        rate_hz: Some(trc.rate_hz),
        names: trc.marker_names.clone(),
        frames,
        positions_m,
    })
}

/// Maps a named take onto the skeleton's marker order. Names the skeleton lacks are an
/// error (they are a different marker set); skeleton markers absent from the file are missing.
fn to_marker_take(
    skeleton: &Skeleton,
    named: &NamedTake,
    rate_hz: f64,
    what: &str,
) -> Result<MarkerTake> {
    let unknown: Vec<&str> = named
        .names
        .iter()
        .filter(|n| skeleton.marker(n).is_none())
        .map(String::as_str)
        .collect();
    if !unknown.is_empty() {
        bail!(
            "{what}: markers not in the skeleton's marker set: {} (the skeleton has {})",
            unknown.join(", "),
            skeleton.marker_names().join(", ")
        );
    }
    let count = skeleton.markers.len();
    let mut positions = vec![None; named.frames * count];
    for (i, name) in named.names.iter().enumerate() {
        let Some(m) = skeleton.marker(name) else {
            continue;
        };
        for f in 0..named.frames {
            if let (Some(slot), Some(p)) = (
                positions.get_mut(f * count + m),
                named.positions_m.get(f * named.names.len() + i),
            ) {
                *slot = *p;
            }
        }
    }
    Ok(MarkerTake::measured(count, rate_hz, positions))
}

/// Writes `solved.bvh`, `solved.glb`, `ik_frames.csv` and `solved_joints.csv` into `out`.
pub fn write_outputs(
    out: &Path,
    skeleton: &Skeleton,
    solved: &SkeletonTake,
    rate_hz: f64,
) -> Result<()> {
    let anim = Animation::from_solution(skeleton, solved, rate_hz);
    let bvh = io::bvh_export::bvh_from_animation(&anim);
    write_text_atomic(&out.join("solved.bvh"), &io::bvh::write_bvh(&bvh))?;
    let glb = io::gltf::glb_from_animation(&anim, "solved")?;
    write_atomic(&out.join("solved.glb"), |w| {
        std::io::Write::write_all(w, &glb)
    })?;
    let mut csv = String::from(
        "frame,markers_used,rms_mm,max_mm,worst_marker,iterations,termination,final_cost,cold_start\n",
    );
    let mm = |v: Option<f64>| v.map(|x| (x * 1e3).to_string()).unwrap_or_default();
    for r in &solved.reports {
        let worst = r
            .worst_marker
            .and_then(|m| skeleton.markers.get(m))
            .map_or("", |m| m.name.as_str());
        let term = serde_json::to_value(r.termination)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        let _ = writeln!(
            csv,
            "{},{},{},{},{worst},{},{term},{},{}",
            r.frame,
            r.markers_used,
            mm(r.rms_m),
            mm(r.max_m),
            r.iterations,
            r.final_cost,
            r.cold_start
        );
    }
    write_text_atomic(&out.join("ik_frames.csv"), &csv)?;
    let mut joints = String::from("frame,joint,x_m,y_m,z_m\n");
    for f in 0..anim.frame_count() {
        for (j, w) in anim.world_from_joints(f).iter().enumerate() {
            let name = anim.joints.get(j).map_or("", |x| x.name.as_str());
            let _ = writeln!(
                joints,
                "{f},{name},{},{},{}",
                w.translation.x, w.translation.y, w.translation.z
            );
        }
    }
    write_text_atomic(&out.join("solved_joints.csv"), &joints)?;
    Ok(())
}

/// `capture-solver solve`.
pub fn run(
    markers: &Path,
    skeleton_path: &Path,
    out: &Path,
    rate_hz: f64,
    threads: Option<usize>,
    calibrate_frames: Option<usize>,
) -> Result<()> {
    let mut skeleton = Skeleton::from_json(&io::read_text(skeleton_path)?)
        .with_context(|| format!("{}", skeleton_path.display()))?;
    let is_trc = markers
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("trc"));
    let named = if is_trc {
        read_trc(markers)?
    } else {
        read_points_csv(markers)?
    };
    if named.frames == 0 || named.names.is_empty() {
        bail!(
            "{}: no labelled markers (reconstruct with --mode labelled, or label the take first)",
            markers.display()
        );
    }
    let rate = named.rate_hz.unwrap_or(rate_hz);
    if !(rate.is_finite() && rate > 0.0) {
        bail!("--rate-hz must be positive, got {rate}");
    }
    let take = to_marker_take(&skeleton, &named, rate, &markers.display().to_string())?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if let Some(n) = calibrate_frames {
        let n = n.min(take.frame_count()).max(1);
        let first = MarkerTake::measured(
            take.marker_count,
            rate,
            take.positions_m
                .get(..n * take.marker_count)
                .unwrap_or(&[])
                .to_vec(),
        );
        let (calibrated, report) =
            calibrate::calibrate(&skeleton, &first, &CalibrationConfig::default());
        write_text_atomic(&out.join("skeleton_calibrated.json"), &calibrated.to_json())?;
        println!(
            "calibrated on {n} frames: {} markers placed, residual {} mm; wrote skeleton_calibrated.json",
            report.markers_placed,
            report.rms_m.map_or_else(|| "-".to_owned(), |r| format!("{:.3}", r * 1e3))
        );
        skeleton = calibrated;
    }
    let bar = super::spinner("solving the skeleton");
    let t = Instant::now();
    let config = IkConfig::default();
    let solved = match threads {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .context("building the thread pool")?
            .install(|| ik::solve_take(&skeleton, &take, &config)),
        None => ik::solve_take(&skeleton, &take, &config),
    };
    let secs = t.elapsed().as_secs_f64();
    bar.finish_and_clear();
    write_outputs(out, &skeleton, &solved, rate)?;
    let (rms, max) = solved.marker_rms_max_m();
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{:.3}", v * 1e3));
    println!(
        "solved {} frames ({} coordinates) in {secs:.2} s: marker RMS {} mm, max {} mm; wrote solved.bvh solved.glb ik_frames.csv in {}",
        solved.frame_count(),
        skeleton.dof_count(),
        fmt(rms),
        fmt(max),
        out.display()
    );
    Ok(())
}

/// The default skeleton of a synthetic scene's body and marker set.
pub fn scene_skeleton(motion: &Motion, markers: &[synthetic::MarkerDef]) -> Result<BodySkeleton> {
    default::from_motion(motion, markers).context("building the default skeleton")
}

/// A body motion as an [`Animation`] (for exporting the ground truth).
pub fn animation_from_motion(motion: &Motion) -> Animation {
    let joints = motion
        .joints
        .iter()
        .map(|j| AnimJoint {
            name: j.name.clone(),
            parent: j.parent,
            offset_m: j.offset_m,
            end_site_m: j.end_site_m,
        })
        .collect();
    let mut local_translations_m = Vec::with_capacity(motion.local_rotations.len());
    for f in 0..motion.frame_count() {
        for j in &motion.joints {
            local_translations_m.push(match j.parent {
                None => motion
                    .root_translation_m
                    .get(f)
                    .copied()
                    .unwrap_or_default(),
                Some(_) => j.offset_m,
            });
        }
    }
    Animation {
        joints,
        rate_hz: motion.rate_hz,
        local_rotations: motion.local_rotations.clone(),
        local_translations_m,
    }
}

/// The demo's IK stage on the take the demo's tracking, labelling and gap filling made
/// (`take`, named by the scene's labels; its filled samples weigh
/// [`IkConfig::filled_weight`]): IK of the default skeleton, `skeleton.json`,
/// `solved.bvh`, `solved.glb`, `ik_frames.csv` in `out` and `report.ik`; then the gaps
/// left are filled from the solution ([`FillMethod::Skeleton`]) and `report.gap_fill` is
/// measured again over every filled sample. Returns the IK and the skeleton-fill summary
/// lines and the fill's seconds.
pub fn demo_stage(
    out: &Path,
    scene: &Scene,
    take: &TrackTake,
    report: &mut Report,
) -> Result<(String, String, f64)> {
    let body = scene_skeleton(&scene.motion, &scene.markers)?;
    let skeleton = &body.skeleton;
    write_text_atomic(&out.join("skeleton.json"), &skeleton.to_json())?;
    let ik_config = IkConfig::default();
    let ik_input = fill::ik_take(skeleton, take, 0..take.frames);
    let t = Instant::now();
    let solved = ik::solve_take(skeleton, &ik_input, &ik_config);
    let secs = t.elapsed().as_secs_f64();
    write_outputs(out, skeleton, &solved, scene.config.rate_hz)?;
    let truth: Vec<f64> = (0..solved.frame_count())
        .flat_map(|f| default::truth_coordinates(&body, &scene.motion, f))
        .collect();
    let (rmse, _) = ik::joint_angle_errors(skeleton, &solved, &truth);
    let (rms, max) = solved.marker_rms_max_m();
    let fps = solved.frame_count() as f64 / secs.max(1e-9);
    report.ik.joint_angle_rmse_deg = Some(rmse.to_degrees());
    report.ik.marker_rms_mm = rms.map(|r| r * 1e3);
    report.ik.marker_max_mm = max.map(|r| r * 1e3);
    report.ik.frames_per_second = Some(fps);
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{:.2}", v * 1e3));
    let ik_line = format!(
        "{} DOF: angles {:.2}° RMSE, markers {} mm RMS ({} max), {fps:.0} frames/s",
        skeleton.dof_count(),
        rmse.to_degrees(),
        fmt(rms),
        fmt(max)
    );
    let t = Instant::now();
    let solution = fill::SkeletonSolution {
        skeleton: skeleton.clone(),
        solution: solved,
        first_frame: 0,
        ik: ik_config,
    };
    let mut filled = take.clone();
    let fr = fill::fill_gaps_with(
        &mut filled,
        &fill::FillConfig {
            methods: vec![FillMethod::Skeleton],
            ..fill::FillConfig::default()
        },
        Some(&solution),
    )?;
    let fill_secs = t.elapsed().as_secs_f64();
    let (n, rmse_mm) = super::track::filled_rmse_mm(&filled, scene, None);
    report.gap_fill.filled_samples = Some(n);
    report.gap_fill.rmse_mm = rmse_mm;
    let skeleton_rmse = super::track::filled_rmse_mm(&filled, scene, Some(FillMethod::Skeleton));
    let fill_line = format!(
        "{} gaps left, {} filled from the solution ({} samples, RMS {} mm), {} still open",
        fr.gaps,
        fr.gaps - fr.gaps_unfilled,
        fr.filled_samples(),
        skeleton_rmse
            .1
            .map_or("-".to_owned(), |r| format!("{r:.2}")),
        fr.gaps_unfilled
    );
    Ok((ik_line, fill_line, fill_secs))
}

/// Seconds to solve `frames` frames of the walk (0.5 mm marker noise, warm-started) on
/// `threads` threads, best of `repeats`, and the marker and coordinate counts.
pub fn bench_ik(frames: usize, threads: usize, repeats: usize) -> Result<(f64, usize, usize)> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let motion = synthetic::body::procedural_walk(frames as f64 / 120.0, 120.0);
    let markers = synthetic::markers::plug_in_gait(&motion)?;
    let body = scene_skeleton(&motion, &markers)?;
    let normal = rand_distr::Normal::new(0.0, 0.5e-3)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut positions = Vec::with_capacity(frames * markers.len());
    for f in 0..motion.frame_count() {
        let w = motion.world_from_joints(f);
        for m in &markers {
            let noise = DVec3::new(
                normal.sample(&mut rng),
                normal.sample(&mut rng),
                normal.sample(&mut rng),
            );
            positions.push(
                w.get(m.joint)
                    .map(|w| w.transform_point3(m.joint_from_marker_m) + noise),
            );
        }
    }
    let take = MarkerTake::measured(markers.len(), 120.0, positions);
    let config = IkConfig {
        chunk_frames: frames.div_ceil(threads.max(1)).max(1),
        ..IkConfig::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("building the thread pool")?;
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let solved = pool.install(|| ik::solve_take(&body.skeleton, &take, &config));
        best = best.min(t.elapsed().as_secs_f64());
        std::hint::black_box(solved);
    }
    Ok((best, markers.len(), body.skeleton.dof_count()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::body::procedural_walk;

    #[test]
    fn marker_files_that_do_not_match_the_marker_set_are_clear_errors() {
        let motion = procedural_walk(0.1, 60.0);
        let markers = synthetic::markers::plug_in_gait(&motion).expect("places");
        let body = scene_skeleton(&motion, &markers).expect("builds");
        let dir = std::env::temp_dir().join(format!("skel-solve-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("points.csv");
        std::fs::write(
            &path,
            "frame,label,x_m,y_m,z_m\n0,LASI,1,2,3\n0,HAT,1,2,3\n",
        )
        .expect("write");
        let named = read_points_csv(&path).expect("parses");
        let e = to_marker_take(&body.skeleton, &named, 120.0, "points.csv")
            .expect_err("HAT is not in the set")
            .to_string();
        assert!(
            e.contains("HAT") && e.contains("not in the skeleton"),
            "{e}"
        );
        std::fs::write(&path, "frame,label,x_m,y_m,z_m\n0,LASI,1,nan,3\n").expect("write");
        let e = read_points_csv(&path).expect_err("nan").to_string();
        assert!(e.contains("line 2") && e.contains("y_m"), "{e}");
        std::fs::write(&path, "frame,label,x_m,y_m\n").expect("write");
        let e = read_points_csv(&path).expect_err("no z").to_string();
        assert!(e.contains("z_m"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn demo_solves_the_tracked_take_and_fills_what_is_left_from_the_solution() {
        let cfg = synthetic::SceneConfig {
            duration_secs: 2.0,
            ..synthetic::SceneConfig::default()
        };
        let scene = synthetic::generate(&cfg, None).expect("generates");
        let config = crate::reconstruct::pipeline::ReconstructConfig::default()
            .with_sigma(cfg.noise.centroid_sigma_px);
        let mut points = Vec::new();
        let mut frames = scene.frames.iter();
        crate::reconstruct::pipeline::reconstruct_stream(
            &scene.rig,
            &scene.info,
            || Ok::<_, std::convert::Infallible>(frames.next().cloned()),
            &config,
            |_, p| {
                points.push(p);
                Ok(())
            },
        )
        .expect("reconstructs");
        let mut report = Report::new();
        let (mut take, _) =
            super::super::track::demo_stage(&scene, &points, &mut report).expect("labels");
        // A 0.8 s occlusion of a knee: too long for pattern and spline, one rigid partner.
        let knee = take.marker("LKNE").expect("LKNE");
        let before = take.counts().filled();
        for f in 60..156 {
            take.clear(knee, f);
        }
        let dir = std::env::temp_dir().join(format!("skel-demo-stage-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let (ik_line, fill_line, _) = demo_stage(&dir, &scene, &take, &mut report).expect("solves");
        std::fs::remove_dir_all(&dir).ok();
        assert!(ik_line.contains("DOF"), "{ik_line}");
        assert!(report.ik.joint_angle_rmse_deg.is_some_and(|d| d < 1.0));
        assert_eq!(
            report.gap_fill.filled_samples,
            Some(before + 96),
            "{fill_line}"
        );
        let rmse = report.gap_fill.rmse_mm.expect("filled");
        println!("{fill_line}; gap_fill.rmse_mm {rmse}");
        assert!(rmse < 3.0, "{rmse} mm");
    }

    #[test]
    fn ground_truth_bvh_round_trips_through_the_reader() {
        let motion = procedural_walk(1.0, 60.0);
        let anim = animation_from_motion(&motion);
        let text = io::bvh::write_bvh(&io::bvh_export::bvh_from_animation(&anim));
        let bvh = io::bvh::parse_bvh(&text).expect("parses");
        let back = Motion::from_bvh(&bvh, 1.0, 0, usize::MAX, false).expect("converts");
        assert_eq!(back.frame_count(), motion.frame_count());
        assert!((back.rate_hz - motion.rate_hz).abs() < 1e-9);
        for f in 0..motion.frame_count() {
            let (a, b) = (motion.world_from_joints(f), back.world_from_joints(f));
            for (x, y) in a.iter().zip(&b) {
                assert!((x.translation - y.translation).length() < 1e-9);
                assert!(x.matrix3.abs_diff_eq(y.matrix3, 1e-9));
            }
        }
    }

    fn visit(n: &gltf::Node, parent: glam::Mat4, local: &[glam::Mat4], world: &mut [glam::Mat4]) {
        world[n.index()] = parent * local[n.index()];
        for c in n.children() {
            visit(&c, world[n.index()], local, world);
        }
    }

    #[test]
    fn solved_glb_reads_back_with_the_joint_positions() {
        let motion = procedural_walk(0.5, 60.0);
        let markers = synthetic::markers::plug_in_gait(&motion).expect("places");
        let body = scene_skeleton(&motion, &markers).expect("builds");
        let truth: Vec<f64> = (0..motion.frame_count())
            .flat_map(|f| default::truth_coordinates(&body, &motion, f))
            .collect();
        let take = SkeletonTake {
            dof_count: body.skeleton.dof_count(),
            coordinates: truth,
            reports: vec![
                ik::FrameReport {
                    frame: 0,
                    markers_used: 0,
                    rms_m: None,
                    max_m: None,
                    worst_marker: None,
                    iterations: 0,
                    termination: ik::Termination::TooFewMarkers,
                    final_cost: 0.0,
                    cold_start: true
                };
                motion.frame_count()
            ],
        };
        let anim = Animation::from_solution(&body.skeleton, &take, 60.0);
        let glb = io::gltf::glb_from_animation(&anim, "t").expect("writes");
        let doc = gltf::Gltf::from_slice(&glb).expect("valid glb");
        let bin = doc.blob.as_ref().expect("bin");
        assert_eq!(doc.animations().count(), 1);
        let segments = body.skeleton.segments.len();
        let names: Vec<String> = doc
            .nodes()
            .take(segments)
            .map(|n| n.name().unwrap_or("").to_owned())
            .collect();
        assert_eq!(names[0], "Hips");
        // Sample the animation at the last frame and compare world joint positions (Y up).
        let last = motion.frame_count() - 1;
        let mut local = vec![glam::Mat4::IDENTITY; doc.nodes().count()];
        for n in doc.nodes() {
            let (t, r, _) = n.transform().decomposed();
            local[n.index()] = glam::Mat4::from_rotation_translation(
                glam::Quat::from_array(r),
                glam::Vec3::from_array(t),
            );
        }
        let anim_doc = doc.animations().next().expect("animation");
        for ch in anim_doc.channels() {
            let reader = ch.reader(|_| Some(&bin[..]));
            let node = ch.target().node().index();
            let (_, mut r, mut t) = local[node].to_scale_rotation_translation();
            match reader.read_outputs().expect("outputs") {
                gltf::animation::util::ReadOutputs::Rotations(rs) => {
                    r = glam::Quat::from_array(rs.into_f32().nth(last).expect("frame"));
                }
                gltf::animation::util::ReadOutputs::Translations(ts) => {
                    t = glam::Vec3::from_array(ts.clone().nth(last).expect("frame"));
                }
                _ => {}
            }
            local[node] = glam::Mat4::from_rotation_translation(r, t);
        }
        let mut world = vec![glam::Mat4::IDENTITY; local.len()];
        for n in doc.default_scene().expect("scene").nodes() {
            visit(&n, glam::Mat4::IDENTITY, &local, &mut world);
        }
        let truth_world = motion.world_from_joints(last);
        for (s, &j) in body.body_joint.iter().enumerate() {
            let ours = io::axes::vec_yup_from_zup(truth_world[j].translation);
            let theirs = world[s].w_axis.truncate().as_dvec3();
            assert!(
                (ours - theirs).length() < 1e-5,
                "{}: {ours} vs {theirs}",
                names[s]
            );
        }
    }
}
