//! Props end to end: the synthetic prop take made, processed with the config `synth` wrote,
//! the prop's figures in report.json, its markers in cleaned.c3d, a definition made back
//! from them with `rigid define`, and bad definitions refused naming the file and the reason.
// Test code: a failed expectation is the test failing.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::Path;

use capture_solver_e2e::{repo, run, scratch};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails_with(args: &[&str], needles: &[&str]) {
    let o = run(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: {n:?} not in {stderr}");
    }
}

fn pair_distances(def: &serde_json::Value) -> Vec<f64> {
    let p: Vec<[f64; 3]> = def["marker_in_body_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            let a = v.as_array().unwrap();
            [0, 1, 2].map(|i| a[i].as_f64().unwrap())
        })
        .collect();
    let mut out = Vec::new();
    for i in 0..p.len() {
        for j in 0..i {
            let d: f64 = (0..3).map(|k| (p[i][k] - p[j][k]).powi(2)).sum();
            out.push(d.sqrt());
        }
    }
    out
}

#[test]
fn synthetic_prop_take_is_processed_from_its_config_and_defined_back() {
    let dir = scratch("props");
    let take = dir.join("take");
    let scene = repo().join("datasets-synthetic/prop-and-face/scene.json");
    ok(&["synth", "--config", s(&scene), "--out", s(&take)]);
    let runs = dir.join("run");
    let out = ok(&[
        "process",
        "--config",
        s(&take.join("process.toml")),
        "--out",
        s(&runs),
    ]);
    assert!(
        out.contains("prop_poses.csv") && out.contains("props.glb"),
        "{out}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(runs.join("report.json")).unwrap()).unwrap();
    let prop = &report["rigid_bodies"][0];
    assert_eq!(prop["name"], "prop");
    assert_eq!(prop["frames_tracked"], 1200);
    let ratio = |a: &str, b: &str| prop[a].as_f64().unwrap() / prop[b].as_f64().unwrap();
    assert!(
        ratio("rotation_rmse_deg", "rotation_crlb_deg") <= 1.1,
        "{prop}"
    );
    assert!(
        ratio("position_rmse_mm", "position_crlb_mm") <= 1.1,
        "{prop}"
    );
    // The face synth wrote beside the prop is solved too.
    assert!(
        out.contains("face_weights.csv") && out.contains("head.glb"),
        "{out}"
    );
    let face = &report["face"];
    assert_eq!(face["shapes"], 12);
    assert_eq!(face["frames_solved"], 1200);
    assert!(face["weights_rmse"].as_f64().unwrap() <= 0.02, "{face}");
    // The settings it wrote run again from elsewhere (their paths are absolute).
    let again = dir.join("again");
    ok(&[
        "process",
        "--config",
        s(&runs.join("settings.toml")),
        "--out",
        s(&again),
    ]);
    assert_eq!(
        std::fs::read_to_string(again.join("prop_poses.csv")).unwrap(),
        std::fs::read_to_string(runs.join("prop_poses.csv")).unwrap()
    );
    assert_eq!(
        std::fs::read(again.join("head.glb")).unwrap(),
        std::fs::read(runs.join("head.glb")).unwrap()
    );
    let csv = std::fs::read_to_string(runs.join("prop_poses.csv")).unwrap();
    assert!(csv.starts_with("frame,time_s,markers,x_m,y_m,z_m,qx,qy,qz,qw,rx_deg"));
    assert_eq!(csv.lines().count(), 1201);

    // The prop's markers are in cleaned.c3d under their own names: define it back from them.
    let defined = dir.join("defined.json");
    let out = ok(&[
        "rigid",
        "define",
        s(&runs.join("cleaned.c3d")),
        "--markers",
        "grip,tip,left,top,low",
        "--frames",
        "0:120",
        "--out",
        s(&defined),
    ]);
    assert!(out.contains("defined.json"), "{out}");
    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(take.join("prop.json")).unwrap()).unwrap();
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&defined).unwrap()).unwrap();
    for (a, b) in pair_distances(&got).iter().zip(pair_distances(&want)) {
        assert!((a - b).abs() < 5e-4, "{a} vs {b}");
    }

    // A marker the take lacks, a bad range, a symmetric pattern and NaN are refused.
    fails_with(
        &[
            "rigid",
            "define",
            s(&runs.join("cleaned.c3d")),
            "--markers",
            "grip,tip,nose",
            "--out",
            s(&dir.join("x.json")),
        ],
        &["cleaned.c3d", "no marker nose"],
    );
    fails_with(
        &[
            "rigid",
            "define",
            s(&runs.join("cleaned.c3d")),
            "--markers",
            "grip,tip,left",
            "--frames",
            "50:10",
            "--out",
            s(&dir.join("x.json")),
        ],
        &["--frames", "50:10"],
    );
    let square = dir.join("square.json");
    std::fs::write(
        &square,
        r#"{"schema": "capture-solver/rigid/v1", "name": "plate", "markers": ["a", "b", "c", "d"],
            "marker_in_body_m": [[0.1, 0, 0], [0, 0.1, 0], [-0.1, 0, 0], [0, -0.1, 0]]}"#,
    )
    .unwrap();
    let config = dir.join("square.toml");
    std::fs::write(
        &config,
        "[input]\ncentroids = \"take/centroids.cst\"\nrig = \"take/rig.json\"\n[rigid]\ndefinitions = [\"square.json\"]\n",
    )
    .unwrap();
    fails_with(
        &[
            "process",
            "--config",
            s(&config),
            "--out",
            s(&dir.join("sq")),
        ],
        &["square.json", "symmetric", "b↔d"],
    );
    let nan = dir.join("nan.json");
    std::fs::write(
        &nan,
        std::fs::read_to_string(take.join("prop.json"))
            .unwrap()
            .replacen("0.04", "1e999", 1),
    )
    .unwrap();
    std::fs::write(
        &config,
        "[input]\ncentroids = \"take/centroids.cst\"\nrig = \"take/rig.json\"\n[rigid]\ndefinitions = [\"nan.json\"]\n",
    )
    .unwrap();
    fails_with(
        &[
            "process",
            "--config",
            s(&config),
            "--out",
            s(&dir.join("sq")),
        ],
        &["nan.json"],
    );
}
