//! A wand spec of the wrong length: `calibrate` fails (exit 1) naming the wand spec file
//! and the wand's measured length, not the L-frame.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::Path;
use std::time::{Duration, Instant};

use capture_solver_e2e::{run, scratch};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_wand_spec_ten_percent_off_is_named_with_the_measured_length() {
    let dir = scratch("wand_spec_length");
    let config = dir.join("scene.json");
    std::fs::write(&config, r#"{"frames": 400, "lframe_frames": 10}"#).unwrap();
    let wand = dir.join("wand");
    let o = run(&["synth-wand", "--config", s(&config), "--out", s(&wand)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(wand.join("wand.json")).unwrap()).unwrap();
    let markers: Vec<f64> = spec["markers_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let true_mm = (markers[markers.len() - 1] - markers[0]) * 1e3;
    for (k, ratio) in [(1.1, "0.909×"), (0.9, "1.111×"), (1.0, "")] {
        let mut wrong = spec.clone();
        wrong["markers_m"] = markers.iter().map(|m| m * k).collect();
        let spec_path = dir.join(format!("wand-{k}.json"));
        std::fs::write(&spec_path, wrong.to_string()).unwrap();
        let out = dir.join(format!("calibrated-{k}"));
        let started = Instant::now();
        let o = run(&[
            "calibrate",
            "--wand",
            s(&wand.join("wand.cst")),
            "--wand-spec",
            s(&spec_path),
            "--intrinsics",
            s(&wand.join("intrinsics.json")),
            "--lframe",
            s(&wand.join("lframe.cst")),
            "--out",
            s(&out),
        ]);
        let took = started.elapsed();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(took < Duration::from_secs(5), "spec × {k}: took {took:?}");
        if k == 1.0 {
            assert!(o.status.success(), "spec × 1: {stderr}");
            assert!(!stderr.contains("measured length"), "{stderr}");
            continue;
        }
        assert_eq!(o.status.code(), Some(1), "spec × {k}: {stderr}");
        let spec_mm = true_mm * k;
        let name = format!("the wand spec {}", spec_path.display());
        for needle in [
            format!("the wand's measured length is {ratio} its spec"),
            format!("({spec_mm:.1} mm in {name}, "),
            format!("check markers_m in {name}"),
        ] {
            assert!(
                stderr.contains(&needle),
                "spec × {k}: {needle:?} not in {stderr}"
            );
        }
        // The measured length is the true wand's, to a millimetre.
        let measured: f64 = stderr
            .split(" mm measured against the L-frame")
            .next()
            .and_then(|head| head.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no measured length in {stderr}"));
        assert!(
            (measured - true_mm).abs() < 1.0,
            "spec × {k}: measured {measured} mm, the wand is {true_mm} mm"
        );
        assert!(!stderr.contains("fourth marker"), "{stderr}");
        // No rig is written for a failed calibration (its report is).
        assert!(!out.join("rig.json").exists());
    }
}
