//! Subject calibration against a synthetic subject whose truth is known: the default
//! skeleton scaled by 1.08 with ±3 % per segment, every marker placed 1–3 cm away from the
//! model's place in a random direction, seen over a range-of-motion trial and a static
//! trial with 0.5 mm noise (seeded). Targets: segment lengths within 5 mm, marker offsets
//! within 3 mm. Run with `--nocapture` for the figures, the old method's beside the new.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use capture_solver::skeleton::calibrate::{
    calibrate, calibrate_by_centroids, scale_skeleton, CalibrationConfig,
};
use capture_solver::skeleton::default::from_motion;
use capture_solver::skeleton::ik::{wahba, MarkerTake};
use capture_solver::skeleton::{JointKind, Skeleton};
use capture_solver::synthetic::body::procedural_walk;
use capture_solver::synthetic::markers::plug_in_gait;
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const SEED: u64 = 14;
const SUBJECT_SCALE: f64 = 1.08;
const PER_SEGMENT: f64 = 0.03;
const NOISE_M: f64 = 0.0005;
const ROM_FRAMES: usize = 240;
const STATIC_FRAMES: usize = 60;

fn nominal() -> Skeleton {
    let motion = procedural_walk(0.1, 120.0);
    let markers = plug_in_gait(&motion).expect("places");
    from_motion(&motion, &markers).expect("builds").skeleton
}

/// The subject: scales and displaced markers.
fn subject(nominal: &Skeleton, rng: &mut ChaCha8Rng) -> Skeleton {
    let scales: Vec<DVec3> = nominal
        .segments
        .iter()
        .map(|_| DVec3::splat(SUBJECT_SCALE * (1.0 + rng.gen_range(-PER_SEGMENT..PER_SEGMENT))))
        .collect();
    let mut truth = scale_skeleton(nominal, &scales);
    for m in &mut truth.markers {
        let dir = loop {
            let v = DVec3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
            );
            if (0.1..=1.0).contains(&v.length()) {
                break v.normalize();
            }
        };
        m.segment_from_marker_m += dir * rng.gen_range(0.01..0.03);
    }
    truth
}

/// Coordinates of a range-of-motion frame (every ball joint turning about all three axes,
/// wrists both ways) or of a static frame (`static_pose`: the rest pose with a little sway).
fn pose(sk: &Skeleton, t: f64, static_pose: bool) -> Vec<f64> {
    let mut q = vec![0.0; sk.dof_count()];
    let amplitude = if static_pose { 0.01 } else { 0.5 };
    for (s, seg) in sk.segments.iter().enumerate() {
        let n = seg.joint.kind.dof_count();
        for k in 0..n {
            let i = seg.dof_start + k;
            let freq = 0.3 + 0.17 * s as f64 + 0.41 * k as f64;
            let phase = 1.3 * s as f64 + 2.1 * k as f64;
            q[i] = match seg.joint.kind {
                JointKind::Free if k < 3 => [0.0, 0.0, 1.0][k] + 0.05 * (freq * t + phase).sin(),
                JointKind::Free => 0.2 * amplitude * (freq * t + phase).sin(),
                _ => amplitude * (freq * t + phase).sin(),
            };
        }
    }
    sk.clamp_to_limits(&mut q);
    q
}

fn take(truth: &Skeleton, rng: &mut ChaCha8Rng) -> MarkerTake {
    let noise = Normal::new(0.0, NOISE_M).expect("normal");
    let mut positions = Vec::new();
    let mut world = Vec::new();
    for f in 0..ROM_FRAMES + STATIC_FRAMES {
        let t = f as f64 / 60.0;
        let q = pose(truth, t, f >= ROM_FRAMES);
        truth.forward(&q, &mut world);
        for p in truth.markers_in_world(&world) {
            let e = DVec3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
            positions.push(Some(p + e));
        }
    }
    MarkerTake::measured(truth.markers.len(), 60.0, positions)
}

fn sub_take(take: &MarkerTake, frames: std::ops::Range<usize>) -> MarkerTake {
    let n = take.marker_count;
    MarkerTake::measured(
        n,
        take.rate_hz,
        take.positions_m[frames.start * n..frames.end * n].to_vec(),
    )
}

/// Whether a segment or one below it carries a marker: only then can data place its joint
/// (the toes of the default skeleton carry none; their joint offset follows the priors).
fn observed(sk: &Skeleton, segment: usize) -> bool {
    sk.markers
        .iter()
        .any(|m| sk.is_ancestor_or_self(segment, m.segment))
}

/// Worst joint-offset length error over the joints data can place, metres.
fn worst_length(est: &Skeleton, truth: &Skeleton) -> (f64, String) {
    est.segments
        .iter()
        .zip(&truth.segments)
        .enumerate()
        .skip(1)
        .filter(|(s, _)| observed(est, *s))
        .map(|(_, pair)| pair)
        .map(|(e, t)| {
            (
                (e.joint.offset_m.length() - t.joint.offset_m.length()).abs(),
                e.name.clone(),
            )
        })
        .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a })
}

/// Marker offset errors, metres: as placed, and after turning each segment's markers about
/// its origin by the rotation that best aligns them with the truth while keeping its child
/// joint centres in place (weighted 100×; those data can place, see [`observed`]). That rotation is what no marker data can see on a
/// segment carried by a ball joint (its spin about its bone, or any turn of a leaf): the
/// segment frame is then a convention, not a measurement. Returns (raw max, aligned max,
/// aligned RMS, worst aligned marker).
fn marker_errors(est: &Skeleton, truth: &Skeleton) -> (f64, f64, f64, String) {
    let mut raw = 0.0_f64;
    let mut aligned = vec![0.0; est.markers.len()];
    for (s, _) in est.segments.iter().enumerate() {
        let mut pairs = Vec::new();
        for (e, t) in est.markers.iter().zip(&truth.markers) {
            if e.segment == s {
                pairs.push((e.segment_from_marker_m, t.segment_from_marker_m, 1.0));
            }
        }
        for (c, (e, t)) in est.segments.iter().zip(&truth.segments).enumerate() {
            if e.parent == Some(s) && observed(est, c) {
                pairs.push((e.joint.offset_m, t.joint.offset_m, 100.0));
            }
        }
        let r = wahba(&pairs);
        for (m, (e, t)) in est.markers.iter().zip(&truth.markers).enumerate() {
            if e.segment == s {
                raw = raw.max((e.segment_from_marker_m - t.segment_from_marker_m).length());
                aligned[m] = (r * e.segment_from_marker_m - t.segment_from_marker_m).length();
            }
        }
    }
    let (worst, name) = aligned
        .iter()
        .enumerate()
        .fold((0.0, String::new()), |a, (m, &e)| {
            if e > a.0 {
                (e, est.markers[m].name.clone())
            } else {
                a
            }
        });
    let rms = (aligned.iter().map(|e| e * e).sum::<f64>() / aligned.len() as f64).sqrt();
    (raw, worst, rms, name)
}

#[test]
fn calibration_finds_a_larger_subject_with_displaced_markers() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let nominal = nominal();
    let truth = subject(&nominal, &mut rng);
    let take = take(&truth, &mut rng);
    let config = CalibrationConfig::default();

    let (est, report) = calibrate(&nominal, &take, &config);
    let (len_err, len_seg) = worst_length(&est, &truth);
    let (raw, worst, rms, worst_name) = marker_errors(&est, &truth);
    eprintln!(
        "joint least squares, range of motion + static ({} frames, {} iterations, {:?}): \
         overall scale {:.4}, worst segment length error {:.2} mm ({len_seg}), marker offsets \
         worst {:.2} mm ({worst_name}) RMS {:.2} mm after the unobservable spin, {:.1} mm as \
         placed; residual {:.3} mm; warnings {:?}",
        report.frames,
        report.iterations,
        report.termination,
        report.overall_scale,
        len_err * 1e3,
        worst * 1e3,
        rms * 1e3,
        raw * 1e3,
        report.rms_m.expect("rms") * 1e3,
        report.warnings
    );

    let static_take = sub_take(&take, ROM_FRAMES..ROM_FRAMES + STATIC_FRAMES);
    let (est_static, _) = calibrate(&nominal, &static_take, &config);
    let (len_static, seg_static) = worst_length(&est_static, &truth);
    let (_, worst_static, _, _) = marker_errors(&est_static, &truth);
    eprintln!(
        "joint least squares, static trial only: worst segment length error {:.2} mm \
         ({seg_static}), worst marker offset {:.2} mm (a static trial cannot see joint centres)",
        len_static * 1e3,
        worst_static * 1e3
    );

    let (old, old_report) = calibrate_by_centroids(&nominal, &take, &config);
    let (len_old, seg_old) = worst_length(&old, &truth);
    let (_, worst_old, rms_old, _) = marker_errors(&old, &truth);
    eprintln!(
        "centroid ratios (the earlier method), same take: worst segment length error {:.2} mm \
         ({seg_old}), marker offsets worst {:.2} mm RMS {:.2} mm, residual {:.3} mm",
        len_old * 1e3,
        worst_old * 1e3,
        rms_old * 1e3,
        old_report.rms_m.expect("rms") * 1e3
    );

    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert!(
        len_err < 0.005,
        "worst segment length error {len_err} m ({len_seg})"
    );
    assert!(
        worst < 0.003,
        "worst marker offset error {worst} m ({worst_name})"
    );
}

#[test]
fn a_segment_far_from_the_subject_scale_is_named() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 1);
    let nominal = nominal();
    let mut truth = subject(&nominal, &mut rng);
    // The left shank 30 % longer than the rest of the subject.
    let knee = truth.segment("LeftAnkle").expect("ankle");
    truth.segments[knee].joint.offset_m *= 1.3;
    let take = take(&truth, &mut rng);
    let (_, report) = calibrate(&nominal, &take, &CalibrationConfig::default());
    eprintln!("{:?}", report.warnings);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("segment LeftKnee") && w.contains('%')),
        "{:?}",
        report.warnings
    );
}

const GAIT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/opensim-gait2354"
);

fn gait(name: &str) -> std::path::PathBuf {
    let p = std::path::Path::new(GAIT).join(name);
    assert!(
        p.exists(),
        "shared data absent: {} (see ../shared/data/README.md)",
        p.display()
    );
    p
}

/// OpenSim's `ScaleSet` file: body → factors.
fn opensim_scale_set(path: &std::path::Path) -> Vec<(String, DVec3)> {
    let text = std::fs::read_to_string(path).expect("reads");
    let doc = roxmltree::Document::parse(&text).expect("parses");
    doc.descendants()
        .filter(|n| n.has_tag_name("Scale"))
        .map(|s| {
            let text_of = |tag: &str| {
                s.children()
                    .find(|c| c.has_tag_name(tag))
                    .and_then(|c| c.text())
                    .unwrap_or("")
                    .trim()
                    .to_owned()
            };
            let v: Vec<f64> = text_of("scales")
                .split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect();
            (text_of("segment"), DVec3::new(v[0], v[1], v[2]))
        })
        .collect()
}

/// `Setup_Scale.xml` on gait2354 side by side with what OpenSim wrote from the same setup
/// (`OutputReference/`): scale factors per body, marker placement, and the walking trial's
/// IK with either scaled model.
#[test]
fn opensim_scale_setup_matches_opensims_result() {
    use capture_solver::io::osim::read_osim;
    use capture_solver::io::osim::scale::{
        read_marker_set, read_scale_setup, scale_model, with_marker_set,
    };
    use capture_solver::io::osim::setup::{coordinate_targets, read_ik_setup, tracked_skeleton};
    use capture_solver::io::trc::parse_trc;
    use capture_solver::skeleton::ik::{solve_take, IkConfig};

    let setup = read_scale_setup(&gait("subject01_Setup_Scale.xml")).expect("setup");
    let generic = read_osim(&gait("gait2354_simbody_generic.osim")).expect("model");
    let set = read_marker_set(&gait("gait2354_Scale_MarkerSet.xml")).expect("marker set");
    let model = with_marker_set(&generic, &set).expect("markers");
    let fixed: Vec<bool> = model
        .skeleton
        .markers
        .iter()
        .map(|m| set.iter().any(|s| s.name == m.name && s.fixed))
        .collect();
    let read_trc = |name: &str| {
        let path = gait(name);
        parse_trc(&std::fs::read_to_string(&path).expect("reads"), name).expect("trc")
    };
    let trc = read_trc("subject01_static.trc");
    let n = trc.num_markers();
    let positions: Vec<_> = (0..trc.num_frames())
        .flat_map(|f| (0..n).map(move |m| (f, m)))
        .map(|(f, m)| trc.at_zup(f, m))
        .collect();
    let result = scale_model(
        &setup,
        &model,
        &fixed,
        &trc.marker_names,
        &trc.times_secs,
        &positions,
    )
    .expect("scales");

    let reference = opensim_scale_set(&gait("OutputReference/subject01_scaleSet_applied.xml"));
    let mut worst = 0.0_f64;
    for (body, factors) in &reference {
        let s = result
            .skeleton
            .segment(body)
            .unwrap_or_else(|| panic!("body {body}"));
        let d = (result.scales[s] - *factors).abs().max_element();
        eprintln!(
            "scale {body:>10}: ours {:.5} {:.5} {:.5}  OpenSim {:.5} {:.5} {:.5}",
            result.scales[s].x,
            result.scales[s].y,
            result.scales[s].z,
            factors.x,
            factors.y,
            factors.z
        );
        worst = worst.max(d);
    }
    eprintln!(
        "scale factors: worst difference from OpenSim's {worst:.2e} over {} bodies; {} markers \
         placed, static pose RMS {:.2} mm before placing",
        reference.len(),
        result.markers_placed,
        result.placement_rms_m.expect("rms") * 1e3
    );

    // The marker placer's static pose and markers against the shipped reference, printed
    // only: that reference was made by an older OpenSim whose marker placer left the
    // coordinate tasks out (its subtalar_angle_l is 14.9° and lumbar_extension −2.9° under
    // weight-1000 tasks holding them at 0; OpenSim 4.6 holds them at 0, as we do). The
    // placement is compared with OpenSim 4.6 run side by side in
    // python-harness/tests/test_opensim_scale.py.
    let mot_path = gait("OutputReference/subject01_static_output.mot");
    let mot = capture_solver::io::mot::parse_mot(
        &std::fs::read_to_string(&mot_path).expect("reads"),
        "static_output.mot",
    )
    .expect("mot");
    let mut worst_pose = (0.0_f64, String::new());
    for c in &model.coordinates {
        let Some(col) = mot.columns.iter().position(|n| *n == c.name) else {
            continue;
        };
        let theirs = mot.rows[0][col];
        let theirs = if mot.in_degrees && c.rotational {
            theirs.to_radians()
        } else {
            theirs
        };
        let d = result.placement_pose[c.dof] - theirs;
        let shown = if c.rotational {
            d.to_degrees()
        } else {
            d * 1e3
        };
        eprintln!(
            "static pose {:>18}: ours − OpenSim's {shown:+.3} {}",
            c.name,
            if c.rotational { "deg" } else { "mm" }
        );
        if c.rotational && d.abs() > worst_pose.0 {
            worst_pose = (d.abs(), c.name.clone());
        }
    }
    eprintln!(
        "static pose: worst angle difference {:.3} deg ({})",
        worst_pose.0.to_degrees(),
        worst_pose.1
    );

    // OpenSim's placed markers (its final model) against ours, in their bodies.
    let opensim = read_osim(&gait("OutputReference/subject01_simbody.osim")).expect("model");
    let mut marker_diffs: Vec<(f64, String)> = opensim
        .skeleton
        .markers
        .iter()
        .filter_map(|m| {
            let ours = result.skeleton.marker(&m.name)?;
            let o = &result.skeleton.markers[ours];
            Some((
                (o.segment_from_marker_m - m.segment_from_marker_m).length(),
                m.name.clone(),
            ))
        })
        .collect();
    marker_diffs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let median_marker = marker_diffs[marker_diffs.len() / 2].0;
    let worst_marker = marker_diffs.last().cloned().expect("markers");
    eprintln!(
        "marker placement vs OpenSim's ({} markers): median {:.2} mm, worst {:.2} mm ({})",
        marker_diffs.len(),
        median_marker * 1e3,
        worst_marker.0 * 1e3,
        worst_marker.1
    );

    // The walking trial's IK with each scaled model.
    let ik_setup = read_ik_setup(&gait("subject01_Setup_IK.xml")).expect("ik setup");
    let walk = read_trc("subject01_walk1.trc");
    let rms_of = |skeleton: capture_solver::skeleton::Skeleton| {
        let m = capture_solver::io::osim::OsimModel {
            skeleton,
            ..opensim.clone()
        };
        let (sk, cols, _) = tracked_skeleton(&m, &ik_setup, &walk.marker_names).expect("tracked");
        let (a, b) = ik_setup.time_range_s.expect("range");
        let frames: Vec<usize> = (0..walk.num_frames())
            .filter(|&f| walk.times_secs[f] >= a - 1e-6 && walk.times_secs[f] <= b + 1e-6)
            .collect();
        let positions = frames
            .iter()
            .flat_map(|&f| cols.iter().map(move |&c| (f, c)))
            .map(|(f, c)| walk.at_zup(f, c))
            .collect();
        let take = MarkerTake::measured(cols.len(), walk.rate_hz, positions);
        let config = IkConfig {
            max_iterations: 100,
            coordinate_tasks: coordinate_targets(&ik_setup, &m).expect("tasks"),
            ..IkConfig::default()
        };
        let solved = solve_take(&sk, &take, &config);
        let mut rms: Vec<f64> = solved.reports.iter().filter_map(|r| r.rms_m).collect();
        rms.sort_by(f64::total_cmp);
        rms[rms.len() / 2]
    };
    let ours = rms_of(result.skeleton.clone());
    let theirs = rms_of(opensim.skeleton.clone());
    eprintln!(
        "walking IK, median per-frame marker RMS: our scaled model {:.2} mm, OpenSim's {:.2} mm",
        ours * 1e3,
        theirs * 1e3
    );
    assert!(
        worst < 1e-4,
        "scale factors differ from OpenSim's by {worst}"
    );
    assert!(
        ours < theirs + 0.0005,
        "walking IK RMS {ours} vs OpenSim's model {theirs}"
    );
}

#[test]
fn calibration_is_the_same_on_any_thread_count() {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED + 2);
    let nominal = nominal();
    let truth = subject(&nominal, &mut rng);
    let take = sub_take(&take(&truth, &mut rng), 0..60);
    let config = CalibrationConfig {
        frames: 12,
        max_iterations: 5,
        ..CalibrationConfig::default()
    };
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| calibrate(&nominal, &take, &config))
    };
    let (a, ra) = run(1);
    let (b, rb) = run(3);
    assert_eq!(a, b);
    assert_eq!(ra, rb);
}

#[test]
fn a_bad_scale_setup_names_the_file_and_field() {
    use capture_solver::io::osim::scale::parse_scale_setup;
    let text = "<OpenSimDocument>\n<ScaleTool name=\"s\">\n<ModelScaler>\n\
                <scaling_order> measurements stretch </scaling_order>\n\
                </ModelScaler>\n</ScaleTool>\n</OpenSimDocument>\n";
    let e = parse_scale_setup(text, "Setup_Scale.xml", std::path::Path::new("."))
        .expect_err("refused")
        .to_string();
    assert!(
        e.contains("Setup_Scale.xml") && e.contains("scaling_order") && e.contains("stretch"),
        "{e}"
    );
    let text = "<ScaleTool><ModelScaler><ScaleSet><objects><Scale>\
                <scales> 1 -2 1 </scales><segment> femur_r </segment>\
                </Scale></objects></ScaleSet></ModelScaler></ScaleTool>";
    let e = parse_scale_setup(text, "Setup_Scale.xml", std::path::Path::new("."))
        .expect_err("refused")
        .to_string();
    assert!(e.contains("femur_r") && e.contains("positive"), "{e}");
    let e = parse_scale_setup(
        "<InverseKinematicsTool/>",
        "x.xml",
        std::path::Path::new("."),
    )
    .expect_err("refused")
    .to_string();
    assert!(e.contains("ScaleTool"), "{e}");
}
