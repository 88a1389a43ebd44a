//! Faces solved to blend-shape weights on the synthetic head of
//! `datasets-synthetic/prop-and-face` (40 markers, 12 shapes, 0.2 mm noise): weights against
//! the truth and their Cramér–Rao bound, and the markers' residual against the noise.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use capture_solver::face::{FaceConfig, FaceModel, FaceSolver};
use capture_solver::io::face::{FaceMarkerSpec, FaceSpec, FACE_SCHEMA};
use capture_solver::io::gltf_face::{head_glb, read_morph_mesh};
use capture_solver::synthetic::face::FaceTruth;
use capture_solver::synthetic::{self, SceneConfig};
use glam::DVec3;
use nalgebra::DMatrix;

const SCENE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../datasets-synthetic/prop-and-face/scene.json"
);

/// The scene's face over its whole take (the body's motion only: the face's markers are 3D
/// points of their own, so no centroids are needed).
fn face_truth() -> (SceneConfig, FaceTruth) {
    let cfg: SceneConfig =
        serde_json::from_str(&std::fs::read_to_string(SCENE).expect("scene.json")).expect("parses");
    let motion = synthetic::body::procedural_walk(cfg.duration_secs, cfg.rate_hz);
    let face = synthetic::face::generate(
        cfg.face.as_ref().expect("the scene has a face"),
        &motion,
        cfg.seed,
        cfg.frame_count(),
        cfg.rate_hz,
    )
    .expect("generates");
    (cfg, face)
}

/// The model as `process` builds it: through the head GLB and a vertex map.
fn model_through_the_glb(face: &FaceTruth) -> FaceModel {
    let glb = head_glb(&face.mesh).expect("writes");
    let mesh = read_morph_mesh(&glb, "head.glb", None, 0).expect("reads");
    let spec = FaceSpec {
        schema: FACE_SCHEMA.into(),
        name: "head".into(),
        head_glb: Some("head.glb".into()),
        mesh: None,
        primitive: 0,
        markers: face
            .markers
            .iter()
            .map(|(name, vertex, stabilising)| FaceMarkerSpec {
                name: name.clone(),
                stabilising: *stabilising,
                vertex: Some(*vertex),
                triangle: None,
                barycentric: None,
            })
            .collect(),
        table: None,
    };
    spec.model(Some(&mesh), "face.json").expect("model")
}

/// Per frame, the unconstrained Cramér–Rao bound of the weights: `σ² (JᵀJ)⁻¹` over the 3N
/// marker coordinates, `J = [−[R mₖ]×, I, R Dₖ]` at the true head motion and weights, and
/// the mean of its weight block's diagonal.
fn weights_crlb_variance(model: &FaceModel, face: &FaceTruth, frame: usize, sigma_m: f64) -> f64 {
    let n = model.markers.len();
    let s = model.shapes.len();
    let w = &face.weights[frame * s..(frame + 1) * s];
    let at = model.markers_at(w);
    let world_from_head = face.world_from_head[frame];
    let r = world_from_head.matrix3;
    let mut j = DMatrix::<f64>::zeros(3 * n, 6 + s);
    for k in 0..n {
        let m = r * at[k];
        // d(x)/dθ for x = exp([θ]×) R m + t: −[R m]×.
        let skew = [[0.0, m.z, -m.y], [-m.z, 0.0, m.x], [m.y, -m.x, 0.0]];
        for a in 0..3 {
            for b in 0..3 {
                j[(3 * k + a, b)] = skew[a][b];
            }
            j[(3 * k + a, 3 + a)] = 1.0;
        }
        for sh in 0..s {
            let d: DVec3 = r * model.delta_m[sh * n + k];
            for a in 0..3 {
                j[(3 * k + a, 6 + sh)] = d[a];
            }
        }
    }
    let f = j.transpose() * &j / (sigma_m * sigma_m);
    let cov = f.try_inverse().expect("information is full rank");
    (6..6 + s).map(|i| cov[(i, i)]).sum::<f64>() / s as f64
}

#[test]
fn synthetic_face_weights_are_within_0_02_and_markers_fit_to_the_noise() {
    let (cfg, face) = face_truth();
    let model = model_through_the_glb(&face);
    assert_eq!(model.shapes.len(), 12);
    assert_eq!(model.markers.len(), 40);
    let n = model.markers.len();
    let s = model.shapes.len();
    let mut solver = FaceSolver::new(model.clone(), FaceConfig::default()).expect("solver");
    let (mut w2, mut r2, mut residuals, mut crlb2) = (0.0, 0.0, 0usize, 0.0);
    let frames = face.world_from_head.len();
    for f in 0..frames {
        let obs: Vec<Option<DVec3>> = face.measured_m[f * n..(f + 1) * n]
            .iter()
            .copied()
            .map(Some)
            .collect();
        let out = solver.push(&obs);
        assert_eq!(out.weights.len(), s, "frame {f} solved");
        for (a, b) in out.weights.iter().zip(&face.weights[f * s..(f + 1) * s]) {
            assert!((0.0..=1.0).contains(a));
            w2 += (a - b) * (a - b);
        }
        for r in out.residual_m.iter().flatten() {
            r2 += r * r;
            residuals += 1;
        }
        if f % 10 == 0 {
            crlb2 +=
                weights_crlb_variance(&model, &face, f, cfg.face.as_ref().unwrap().noise_mm * 1e-3);
        }
    }
    let rmse = (w2 / (frames * s) as f64).sqrt();
    let crlb = (crlb2 / frames.div_ceil(10) as f64).sqrt();
    let rms_mm = (r2 / residuals as f64).sqrt() * 1e3;
    let sigma_mm = cfg.face.as_ref().unwrap().noise_mm;
    // The 3D residual of a marker with σ per axis has RMS σ√3; the fit takes 6 + 12 of the
    // 3N = 120 coordinates' degrees of freedom, leaving σ√3·sqrt((3N − 18)/3N).
    let plain_mm = sigma_mm * 3f64.sqrt();
    let expected_mm = plain_mm * ((3 * n - 6 - s) as f64 / (3 * n) as f64).sqrt();
    println!(
        "weights RMSE {rmse:.4} (per-frame unconstrained CRLB {crlb:.4}); marker RMS {rms_mm:.4} mm \
         = {:.3}× σ√3 ({plain_mm:.4} mm), {:.3}× σ√3·sqrt((3N−dof)/3N) ({expected_mm:.4} mm)",
        rms_mm / plain_mm,
        rms_mm / expected_mm
    );
    assert!(rmse <= 0.02, "weights RMSE {rmse}");
    assert!(rms_mm <= 1.1 * expected_mm, "marker RMS {rms_mm} mm");
    // A fit that absorbed the noise (overfitting) would be well under the expected residual.
    assert!(rms_mm >= 0.9 * expected_mm, "marker RMS {rms_mm} mm");
    let report = solver.report();
    assert_eq!(report.solved, frames);
    assert_eq!(report.iteration_cap, 0);
}

#[test]
fn missing_markers_and_a_lost_stabiliser_leave_the_weights_close() {
    let (_, face) = face_truth();
    let model = model_through_the_glb(&face);
    let n = model.markers.len();
    let s = model.shapes.len();
    let mut solver = FaceSolver::new(model.clone(), FaceConfig::default()).expect("solver");
    let mut w2 = 0.0;
    let frames = 240;
    for f in 0..frames {
        let mut obs: Vec<Option<DVec3>> = face.measured_m[f * n..(f + 1) * n]
            .iter()
            .copied()
            .map(Some)
            .collect();
        // A stabilising marker (the forehead's centre) and two mouth markers are lost.
        for name in ["forehead_c", "mouth_l", "lip_lo_c"] {
            let k = model
                .markers
                .iter()
                .position(|m| m == name)
                .expect("marker");
            obs[k] = None;
        }
        let out = solver.push(&obs);
        for (a, b) in out.weights.iter().zip(&face.weights[f * s..(f + 1) * s]) {
            w2 += (a - b) * (a - b);
        }
    }
    let rmse = (w2 / (frames * s) as f64).sqrt();
    println!("weights RMSE with 3 markers lost: {rmse:.4}");
    assert!(rmse <= 0.03, "{rmse}");
}
