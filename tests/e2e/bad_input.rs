//! Malformed inputs give a clear error naming the file and the place, a non-zero exit,
//! no panic, and leave the inputs untouched.

use std::path::Path;

use capture_solver_e2e::{repo, run, scratch, shared_data};

fn fails_with(args: &[&str], needles: &[&str]) {
    let o = run(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} succeeded");
    assert_eq!(o.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: {n:?} not in {stderr}");
    }
}

// Scratch paths are ASCII; a non-UTF-8 path would be a broken test setup.
#[allow(clippy::unwrap_used)]
fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn malformed_rig_json() {
    let dir = scratch("bad-rig");
    let good =
        std::fs::read_to_string(repo().join("datasets-synthetic/small-walk/rig.json")).unwrap();
    let points = dir.join("points.csv");
    std::fs::write(&points, "x_m,y_m,z_m\n0,0,1\n").unwrap();
    let out = dir.join("px");
    let truncated = dir.join("truncated.json");
    std::fs::write(&truncated, &good[..good.len() / 2]).unwrap();
    fails_with(
        &[
            "project",
            "--rig",
            s(&truncated),
            "--points",
            s(&points),
            "--out",
            s(&out),
        ],
        &["truncated.json", "line"],
    );
    let corrupt = dir.join("corrupt.json");
    std::fs::write(&corrupt, good.replacen("\"fx\": ", "\"fx\": -", 1)).unwrap();
    fails_with(
        &[
            "project",
            "--rig",
            s(&corrupt),
            "--points",
            s(&points),
            "--out",
            s(&out),
        ],
        &["corrupt.json", "cam00", "intrinsics.fx"],
    );
    assert!(!out.join("pixels.csv").exists(), "no output on failure");
    fails_with(
        &[
            "project",
            "--rig",
            s(&dir.join("missing.json")),
            "--points",
            s(&points),
            "--out",
            s(&out),
        ],
        &["missing.json"],
    );
    assert!(!out.join("pixels.csv").exists(), "no output on failure");
}

#[test]
fn malformed_pose2sim_toml() {
    let dir = scratch("bad-toml");
    let Some(data) = shared_data() else {
        panic!("shared data is absent: the Pose2Sim calibration is needed");
    };
    let src = data.join("pose2sim-demo/S00_Calibration/Calib_qualisys.toml");
    let good = std::fs::read_to_string(&src).unwrap();
    let before = std::fs::read(&src).unwrap();
    let out = dir.join("imported");
    let o = run(&["rig", "import", "--pose2sim", s(&src), "--out", s(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        out.join("rig.json").is_file(),
        "rig import wrote no rig.json"
    );
    assert_eq!(std::fs::read(&src).unwrap(), before, "input modified");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, good.replacen("translation = [", "translation = ", 1)).unwrap();
    fails_with(
        &[
            "rig",
            "import",
            "--pose2sim",
            s(&bad),
            "--out",
            s(&dir.join("x")),
        ],
        &["bad.toml", "line"],
    );
    std::fs::write(&bad, &good[..good.len() / 3]).unwrap();
    fails_with(
        &[
            "rig",
            "import",
            "--pose2sim",
            s(&bad),
            "--out",
            s(&dir.join("x")),
        ],
        &["bad.toml"],
    );
    assert!(!dir.join("x/rig.json").exists(), "no output on failure");
}

#[test]
fn malformed_centroid_take() {
    let dir = scratch("bad-take");
    let data = repo().join("datasets-synthetic/small-walk");
    let take = std::fs::read(data.join("centroids.cst")).unwrap();
    let rig = data.join("rig.json");
    let out = dir.join("out");
    let truncated = dir.join("truncated.cst");
    std::fs::write(&truncated, &take[..take.len() - 7]).unwrap();
    fails_with(
        &[
            "reconstruct",
            "--rig",
            s(&rig),
            "--centroids",
            s(&truncated),
            "--out",
            s(&out),
        ],
        &["truncated.cst", "byte", "truncated record"],
    );
    let mut nan = take.clone();
    let n = u32::from_le_bytes([take[8], take[9], take[10], take[11]]) as usize;
    let first = 12 + n + 32 * 10;
    nan[first + 8..first + 16].copy_from_slice(&f64::NAN.to_le_bytes());
    let nan_path = dir.join("nan.cst");
    std::fs::write(&nan_path, &nan).unwrap();
    fails_with(
        &[
            "reconstruct",
            "--rig",
            s(&rig),
            "--centroids",
            s(&nan_path),
            "--out",
            s(&out),
        ],
        &["nan.cst", "not finite", "frame 0"],
    );
    let header = dir.join("header.cst");
    let mut h = take.clone();
    h[14] = b'#';
    std::fs::write(&header, &h).unwrap();
    fails_with(
        &[
            "reconstruct",
            "--rig",
            s(&rig),
            "--centroids",
            s(&header),
            "--out",
            s(&out),
        ],
        &["header.cst", "header JSON"],
    );
    let csv = dir.join("take.csv");
    std::fs::write(&csv, "frame,camera,x_px,y_px\n0,cam00,1,2\n1,cam99,1,2\n").unwrap();
    fails_with(
        &[
            "centroids",
            "import-csv",
            "--csv",
            s(&csv),
            "--rig",
            s(&rig),
            "--rate-hz",
            "120",
            "--out",
            s(&dir.join("t")),
        ],
        &["take.csv", "line 3", "cam99"],
    );
    assert!(
        !dir.join("t/centroids.cst").exists(),
        "no output on failure"
    );
    assert!(!out.join("points.c3d").exists(), "no output on failure");
}

#[test]
fn malformed_bvh_and_scene() {
    let dir = scratch("bad-bvh");
    let scene = dir.join("scene.json");
    std::fs::write(&scene, r#"{"motion": {"kind": "bvh", "path": "walk.bvh"}}"#).unwrap();
    std::fs::write(dir.join("walk.bvh"), "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0 0 0 0\n0 0 0\n").unwrap();
    fails_with(
        &["synth", "--config", s(&scene), "--out", s(&dir.join("o"))],
        &["walk.bvh", "line"],
    );
    std::fs::write(&scene, r#"{"noise": {"centroid_sigma_px": -1}}"#).unwrap();
    fails_with(
        &["synth", "--config", s(&scene), "--out", s(&dir.join("o"))],
        &["scene.json", "noise.centroid_sigma_px"],
    );
    std::fs::write(&scene, r#"{"rig": {"cameras": 12, "lenses": 3}}"#).unwrap();
    fails_with(
        &["synth", "--config", s(&scene), "--out", s(&dir.join("o"))],
        &["scene.json", "lenses"],
    );
}

#[test]
fn take_camera_missing_from_the_rig() {
    let dir = scratch("missing-camera");
    let data = repo().join("datasets-synthetic/small-walk");
    let rig_text = std::fs::read_to_string(data.join("rig.json")).unwrap();
    let renamed = dir.join("rig.json");
    std::fs::write(&renamed, rig_text.replace("\"cam03\"", "\"camX\"")).unwrap();
    fails_with(
        &[
            "reconstruct",
            "--rig",
            s(&renamed),
            "--centroids",
            s(&data.join("centroids.cst")),
            "--out",
            s(&dir.join("out")),
        ],
        &["cam03", "not in the rig"],
    );
}

#[test]
fn out_folder_holding_an_input_or_naming_a_file_is_refused() {
    let dir = scratch("out-holds-input");
    let data = repo().join("datasets-synthetic/small-walk");
    let rig = data.join("rig.json");
    let o = run(&[
        "reconstruct",
        "--rig",
        s(&rig),
        "--centroids",
        s(&data.join("centroids.cst")),
        "--out",
        s(&dir),
        "--points-csv",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let (c3d, csv) = (dir.join("points.c3d"), dir.join("points.csv"));
    for f in [&c3d, &csv] {
        assert!(f.is_file(), "{} not written", f.display());
        assert!(
            stdout.contains(s(f)),
            "{} not named in {stdout}",
            f.display()
        );
    }
    let before = std::fs::read(&c3d).unwrap();
    // `c3d copy DIR/points.c3d --out DIR` would write DIR/points.c3d: its input.
    fails_with(
        &["c3d", "copy", s(&c3d), "--out", s(&dir)],
        &["points.c3d", "is an input"],
    );
    // `track DIR/tracked.c3d --out DIR` would write DIR/tracked.c3d: its input.
    let tracked = dir.join("tracked.c3d");
    std::fs::write(&tracked, &before).unwrap();
    fails_with(
        &["track", s(&tracked), "--out", s(&dir)],
        &["tracked.c3d", "is an input"],
    );
    assert_eq!(std::fs::read(&tracked).unwrap(), before, "input modified");
    // `project --points DIR/pixels.csv --out DIR` would write DIR/pixels.csv: its input.
    let pixels = dir.join("pixels.csv");
    std::fs::write(&pixels, "x_m,y_m,z_m\n0,0,1\n").unwrap();
    fails_with(
        &[
            "project",
            "--rig",
            s(&rig),
            "--points",
            s(&pixels),
            "--out",
            s(&dir),
        ],
        &["pixels.csv", "is an input"],
    );
    assert_eq!(
        std::fs::read_to_string(&pixels).unwrap(),
        "x_m,y_m,z_m\n0,0,1\n",
        "input modified"
    );
    // --out names an existing file, not a folder.
    fails_with(
        &[
            "project",
            "--rig",
            s(&rig),
            "--points",
            s(&c3d),
            "--out",
            s(&c3d),
        ],
        &["points.c3d", "is a file"],
    );
    assert_eq!(std::fs::read(&c3d).unwrap(), before, "input modified");
}
