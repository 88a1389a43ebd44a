//! Props as rigid bodies on the synthetic prop scene (`datasets-synthetic/prop-and-face`):
//! accuracy against the truth and the Cramér–Rao bound, tracking through an occlusion, and
//! the body's labelling kept apart from the prop.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use capture_solver::reconstruct::labelled::PointFrame;
use capture_solver::reconstruct::pipeline::Mode;
use capture_solver::rigid::{
    crlb_pivot_blocks, pose_crlb, rotation_error_rad, PropStage, RigidBodyDef, RigidConfig,
};
use capture_solver::synthetic::{self, Scene, SceneConfig};
use capture_solver::track::cloud::PointCloudTake;
use capture_solver::track::metrics::truth_by_distance;
use glam::DVec3;

const SCENE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../datasets-synthetic/prop-and-face/scene.json"
);

fn scene_config() -> SceneConfig {
    let text = std::fs::read_to_string(SCENE).expect("scene.json");
    serde_json::from_str(&text).expect("parses")
}

fn prop_def(scene: &Scene) -> RigidBodyDef {
    let p = scene.prop.as_ref().expect("a prop");
    RigidBodyDef::new(
        &p.config.name,
        p.config.markers.iter().map(|m| m.name.clone()).collect(),
        &p.marker_in_prop_m(),
        RigidConfig::default().distance_tolerance_m,
    )
    .expect("valid")
}

/// Per frame: how many of the prop's true markers were reconstructed (a point within 3 mm).
fn reconstructed_prop_markers(scene: &Scene, frames: &[PointFrame]) -> Vec<usize> {
    let p = scene.prop.as_ref().expect("prop");
    frames
        .iter()
        .map(|fr| {
            p.markers_at(fr.frame as usize)
                .iter()
                .filter(|m| fr.positions_m.iter().any(|x| x.distance(**m) < 0.003))
                .count()
        })
        .collect()
}

#[test]
fn prop_pose_meets_its_bound_tracks_through_an_occlusion_and_never_takes_a_body_point() {
    let cfg = scene_config();
    let scene = synthetic::generate(&cfg, None).expect("generates");
    let truth = scene.prop.clone().expect("prop");
    let frames = common::reconstruct(&scene, Mode::Unlabelled);
    let counts = reconstructed_prop_markers(&scene, &frames);
    let def = prop_def(&scene);
    let mut stage = PropStage::new(vec![def.clone()], &RigidConfig::default()).expect("stage");
    let t = std::time::Instant::now();
    let rest: Vec<PointFrame> = frames.iter().cloned().map(|f| stage.push(f)).collect();
    let secs = t.elapsed().as_secs_f64();
    let track = stage.finish().pop().expect("one prop");

    // The prop passes within 5 cm of the body's markers (its grip is in the hand).
    let mut closest = f64::INFINITY;
    for f in 0..scene.frames.len() {
        for m in truth.markers_at(f) {
            for b in scene.truth_at(f) {
                closest = closest.min(m.distance(*b));
            }
        }
    }
    assert!(closest < 0.05, "closest body marker {closest} m");

    let (mut eligible, mut tracked) = (0usize, 0usize);
    let (mut rot2, mut rot_bound, mut pos2, mut pos_bound, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
    let (mut occ_rot2, mut occ_bound, mut occ_n) = (0.0, 0.0, 0usize);
    let mut wrong_points = 0usize;
    let occluded = truth.lost[3].clone();
    assert_eq!(occluded.len(), 1, "the scene occludes `top` once");
    for (i, (fr, pose)) in frames.iter().zip(&track.poses).enumerate() {
        let f = fr.frame as usize;
        let true_markers = truth.markers_at(f);
        if counts[i] >= 3 {
            eligible += 1;
            tracked += usize::from(pose.is_some());
        }
        let Some(pose) = pose else { continue };
        // Every point it took is its own marker, never a body marker.
        for (k, j) in pose.point_of_marker.iter().enumerate() {
            if let Some(j) = j {
                if fr.positions_m[*j].distance(true_markers[k]) > 0.003 {
                    wrong_points += 1;
                }
            }
        }
        let w = truth.world_from_prop[f];
        let (_, q_true, t_true) = w.to_scale_rotation_translation();
        let used: Vec<(usize, [f64; 6])> = pose
            .point_of_marker
            .iter()
            .enumerate()
            .filter_map(|(k, j)| j.map(|j| (k, fr.covariance_m2[j])))
            .collect();
        let bound = pose_crlb(&def, q_true, &used).expect("bound");
        let (rb, pb) = crlb_pivot_blocks(&def, q_true, &bound);
        let (q, x) = pose.world_from_pivot(&def);
        let e_rot = rotation_error_rad(q, q_true);
        let e_pos = x.distance(t_true + q_true * def.pivot());
        rot2 += e_rot * e_rot;
        rot_bound += rb.trace();
        pos2 += e_pos * e_pos;
        pos_bound += pb.trace();
        n += 1;
        if occluded[0].contains(&f) {
            occ_rot2 += e_rot * e_rot;
            occ_bound += rb.trace();
            occ_n += 1;
        }
    }
    let rot_rmse = (rot2 / n as f64).sqrt().to_degrees();
    let rot_crlb = (rot_bound / n as f64).sqrt().to_degrees();
    let pos_rmse = (pos2 / n as f64).sqrt() * 1e3;
    let pos_crlb = (pos_bound / n as f64).sqrt() * 1e3;
    let occ_rmse = (occ_rot2 / occ_n as f64).sqrt().to_degrees();
    let occ_crlb = (occ_bound / occ_n as f64).sqrt().to_degrees();
    let full_crlb = rot_crlb;
    println!(
        "prop: tracked {tracked}/{eligible} frames with ≥ 3 markers reconstructed ({:.3} %), \
         {} searched; rotation RMSE {rot_rmse:.4}° vs CRLB {rot_crlb:.4}° ({:.3}×); position \
         RMSE {pos_rmse:.4} mm vs CRLB {pos_crlb:.4} mm ({:.3}×); occlusion of `top` ({occ_n} \
         frames): rotation RMSE {occ_rmse:.4}° vs its CRLB {occ_crlb:.4}° ({:.3}×; all-marker \
         CRLB {full_crlb:.4}°); {wrong_points} wrong points; {:.2} µs per frame",
        100.0 * tracked as f64 / eligible as f64,
        track.report.searched,
        rot_rmse / rot_crlb,
        pos_rmse / pos_crlb,
        occ_rmse / occ_crlb,
        secs * 1e6 / frames.len() as f64
    );
    assert_eq!(wrong_points, 0);
    assert!(
        tracked as f64 >= 0.999 * eligible as f64,
        "{tracked}/{eligible}"
    );
    assert!(rot_rmse <= 1.1 * rot_crlb, "{rot_rmse} vs {rot_crlb}");
    assert!(pos_rmse <= 1.1 * pos_crlb, "{pos_rmse} vs {pos_crlb}");
    assert!(occ_n >= 100, "{occ_n} occluded frames tracked");
    // Against the bound of the markers left, and against the whole pattern's bound.
    assert!(occ_rmse <= 2.0 * occ_crlb, "{occ_rmse} vs {occ_crlb}");
    assert!(occ_rmse <= 2.0 * full_crlb, "{occ_rmse} vs {full_crlb}");

    // The body's labelling is the same with the prop taken out as in the same scene with no
    // prop at all (its body centroids are bitwise the same).
    let mut bare = cfg.clone();
    bare.prop = None;
    let bare_scene = synthetic::generate(&bare, None).expect("generates");
    let model = common::trained_model(2.0);
    let body_score = |scene: &Scene, frames: &[PointFrame]| {
        let mut cloud = PointCloudTake::from_point_frames(frames, scene.config.rate_hz);
        let truth = truth_by_distance(&cloud, |f| scene.truth_at(f), 0.01);
        let seeds = cloud.frame(0).end;
        for (i, (label, t)) in cloud.labels.iter_mut().zip(&truth).enumerate() {
            *label = if i < seeds { *t } else { None };
        }
        let (labelling, _) = common::link_and_label(&cloud, &model);
        common::score_from(&cloud, &truth, &labelling.point_labels, 1)
    };
    let bare_frames = common::reconstruct(&bare_scene, Mode::Unlabelled);
    let with_prop = body_score(&scene, &rest);
    let without = body_score(&bare_scene, &bare_frames);
    // Where there is no prop, none is found among the body's points.
    let mut absent = PropStage::new(vec![def.clone()], &RigidConfig::default()).expect("stage");
    for f in bare_frames {
        absent.push(f);
    }
    let phantom = absent.finish().pop().expect("one prop").frames_tracked();
    println!("prop searched for in the scene without it: found in {phantom} frames");
    assert_eq!(phantom, 0);
    println!(
        "body labelling: with the prop taken out accuracy {:?}, F1 {:?}; scene without a prop \
         accuracy {:?}, F1 {:?}",
        with_prop.accuracy, with_prop.macro_f1, without.accuracy, without.macro_f1
    );
    let (a, b) = (with_prop.accuracy.unwrap(), without.accuracy.unwrap());
    assert!(a >= b - 1e-4, "{a} vs {b}");
    common::assert_labelled_well(&with_prop);
}

#[test]
fn defining_the_prop_from_a_static_stretch_gives_its_pattern() {
    let cfg = scene_config();
    let mut short = cfg.clone();
    short.duration_secs = 1.0;
    let scene = synthetic::generate(&short, None).expect("generates");
    let truth = scene.prop.clone().expect("prop");
    let frames = common::reconstruct(&scene, Mode::Unlabelled);
    // The prop's reconstructed points, named by the truth, over the first second (it moves:
    // a static stretch is the special case).
    let stretch: Vec<Vec<Option<DVec3>>> = frames
        .iter()
        .map(|fr| {
            truth
                .markers_at(fr.frame as usize)
                .iter()
                .map(|m| {
                    fr.positions_m
                        .iter()
                        .copied()
                        .find(|x| x.distance(*m) < 0.003)
                })
                .collect()
        })
        .collect();
    let names: Vec<String> = truth
        .config
        .markers
        .iter()
        .map(|m| m.name.clone())
        .collect();
    let def = RigidBodyDef::from_static("prop", names, &stretch, 0.004).expect("defines");
    let want = truth.marker_in_prop_m();
    let got = def.points();
    let mut worst = 0.0_f64;
    for i in 0..want.len() {
        for j in 0..i {
            worst = worst.max((got[i].distance(got[j]) - want[i].distance(want[j])).abs());
        }
    }
    println!(
        "defined from 1 s: worst pairwise distance error {:.3} mm",
        worst * 1e3
    );
    assert!(worst < 0.0005, "{worst}");
}
