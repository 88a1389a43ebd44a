//! Committed synthetic datasets regenerate bit for bit and reconstruct at the bound.

use capture_solver_e2e::{repo, run, scratch, shared_data};

#[test]
fn small_walk_regenerates_bitwise_identically() {
    let dir = repo().join("datasets-synthetic/small-walk");
    let out = scratch("small-walk-regen");
    let o = run(&[
        "synth",
        "--config",
        dir.join("scene.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for file in [
        "rig.json",
        "centroids.cst",
        "truth.json",
        "truth_markers.npy",
        "truth_root_m.npy",
        "truth_joints.npy",
    ] {
        let committed = std::fs::read(dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let fresh = std::fs::read(out.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(committed == fresh, "{file} differs from the committed copy");
    }
}

#[test]
fn cmu_driven_scene_reconstructs() {
    assert!(
        shared_data().is_some(),
        "shared data is absent: ../shared/data/cmu-bvh is needed for this test"
    );
    let out = scratch("cmu-walk");
    let config = repo().join("datasets-synthetic/cmu-walk/scene.json");
    let o = run(&[
        "demo",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let rec = &report["reconstruction"];
    let (rmse, crlb) = (
        rec["rmse_mm"].as_f64().unwrap(),
        rec["crlb_mm"].as_f64().unwrap(),
    );
    assert!(rec["recall"].as_f64().unwrap() > 0.999);
    // Linear DLT is not efficient, but on this rig it is within 10 % of the bound.
    assert!(rmse < 1.10 * crlb, "rmse {rmse} mm vs crlb {crlb} mm");
}
