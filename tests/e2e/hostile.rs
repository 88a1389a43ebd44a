//! Hostile input: sizes taken from a file are bounded before anything is allocated, and
//! every case fails with exit 1 within 5 s and under 200 MB, with a message naming the
//! file and what is wrong, and nothing written.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use capture_solver_e2e::{binary, repo, scratch};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Runs `args` (under `/usr/bin/time` when it exists, for the peak memory) and checks exit 1
/// within 5 s, under 200 MB, every needle in stderr, no panic, and `out` absent or empty.
pub(crate) fn refused(args: &[&str], needles: &[&str], out: &Path) -> String {
    let time = Path::new("/usr/bin/time");
    let started = Instant::now();
    let o = if time.exists() {
        Command::new(time)
            .args(["-f", "peak-kb %M"])
            .arg(binary())
            .args(args)
            .output()
    } else {
        Command::new(binary()).args(args).output()
    }
    .expect("runs");
    let took = started.elapsed();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    assert!(took < Duration::from_secs(5), "{args:?} took {took:?}");
    if let Some(kb) = stderr
        .lines()
        .find_map(|l| l.strip_prefix("peak-kb "))
        .and_then(|k| k.trim().parse::<u64>().ok())
    {
        assert!(kb < 200 * 1024, "{args:?}: peak {kb} kB");
    }
    for n in needles {
        assert!(stderr.contains(n), "{args:?}: {n:?} not in {stderr}");
    }
    let written: Vec<_> = std::fs::read_dir(out)
        .map(|d| d.filter_map(Result::ok).map(|e| e.file_name()).collect())
        .unwrap_or_default();
    assert!(written.is_empty(), "{args:?} wrote {written:?}");
    stderr
}

/// A labelled points.csv of the short demo's cleaned take (frames from 0).
fn points_csv() -> String {
    let demo = crate::faults::short_demo();
    let take = capture_solver::io::c3d::read_c3d(&demo.join("cleaned.c3d")).unwrap();
    let m = take.markers(capture_solver::io::c3d::UpAxis::Z).unwrap();
    let mut text = String::from("frame,label,x_m,y_m,z_m\n");
    for f in 0..m.frames {
        for (k, name) in m.labels.iter().enumerate() {
            if let Some(p) = m.position(f, k) {
                writeln!(text, "{f},{name},{},{},{}", p.x, p.y, p.z).unwrap();
            }
        }
    }
    text
}

#[test]
fn a_points_csv_row_with_frame_a_million_is_refused_naming_its_line() {
    let dir = scratch("hostile-points-frame");
    let demo = crate::faults::short_demo();
    let mut text = points_csv();
    let good_rows = text.lines().count();
    text += "1000000,LASI,0.1,0.2,0.9\n";
    let bad = dir.join("points.csv");
    std::fs::write(&bad, text).unwrap();
    let out = dir.join("out");
    let skeleton = demo.join("skeleton.json");
    refused(
        &[
            "solve",
            "--markers",
            s(&bad),
            "--skeleton",
            s(&skeleton),
            "--out",
            s(&out),
        ],
        &[
            "points.csv",
            &format!("line {}", good_rows + 1),
            "frame 1000000",
            "corrupt frame number",
        ],
        &out,
    );
    // The track stages read points.csv through the take reader: the same bound.
    refused(
        &["track", s(&bad), "--out", s(&out)],
        &["points.csv", "frame 1000000", "corrupt frame number"],
        &out,
    );
}

#[test]
fn a_scene_of_a_million_seconds_is_refused_before_generating() {
    let dir = scratch("hostile-scene-duration");
    let text =
        std::fs::read_to_string(repo().join("datasets-synthetic/small-walk/scene.json")).unwrap();
    let bad = dir.join("scene.json");
    std::fs::write(
        &bad,
        text.replace("\"duration_secs\": 2.0", "\"duration_secs\": 1e6"),
    )
    .unwrap();
    let out = dir.join("out");
    refused(
        &["synth", "--config", s(&bad), "--out", s(&out)],
        &["scene.json", "duration_secs", "3600"],
        &out,
    );
    std::fs::write(&bad, text.replace("\"rate_hz\": 120.0", "\"rate_hz\": 1e9")).unwrap();
    refused(
        &["synth", "--config", s(&bad), "--out", s(&out)],
        &["scene.json", "rate_hz", "frames"],
        &out,
    );
}

/// The short demo's cleaned take as TRC text, split into header lines and rows.
fn trc_parts(dir: &Path) -> (Vec<String>, Vec<String>) {
    let demo = crate::faults::short_demo();
    let out = dir.join("trc");
    let o = Command::new(binary())
        .args([
            "c3d",
            "to-trc",
            s(&demo.join("cleaned.c3d")),
            "--out",
            s(&out),
        ])
        .output()
        .unwrap();
    assert!(o.status.success());
    let text = std::fs::read_to_string(out.join("cleaned.trc")).unwrap();
    let lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let rows = lines[5..]
        .iter()
        .filter(|l| !l.trim().is_empty())
        .cloned()
        .collect();
    (lines[..5].to_vec(), rows)
}

#[test]
fn trc_frame_counts_and_frame_numbers_are_checked_against_the_rows() {
    let dir = scratch("hostile-trc");
    let (head, rows) = trc_parts(&dir);
    let out = dir.join("out");
    let write = |name: &str, head: &[String], rows: &[String]| {
        let p = dir.join(name);
        std::fs::write(&p, format!("{}\n{}\n", head.join("\n"), rows.join("\n"))).unwrap();
        p
    };
    let fails = |p: &Path, needles: &[&str]| {
        refused(&["c3d", "from-trc", s(p), "--out", s(&out)], needles, &out);
    };
    // NumFrames 4e9 over 240 rows.
    let mut h = head.clone();
    let mut v: Vec<String> = h[2].split('\t').map(str::to_owned).collect();
    v[2] = "4000000000".into();
    h[2] = v.join("\t");
    fails(
        &write("numframes.trc", &h, &rows),
        &["numframes.trc", "NumFrames = 4000000000", "rows"],
    );
    // A sparse frame number on row 11 (line 16).
    let mut sparse = rows.clone();
    let mut c: Vec<String> = sparse[10].split('\t').map(str::to_owned).collect();
    c[0] = "1000000".into();
    sparse[10] = c.join("\t");
    fails(
        &write("sparse.trc", &head, &sparse),
        &["sparse.trc", "line 16", "frame 1000000", "skips"],
    );
    // Rows in descending order.
    let descending: Vec<String> = rows.iter().rev().cloned().collect();
    fails(
        &write("descending.trc", &head, &descending),
        &["descending.trc", "line 7", "descending"],
    );
}

#[test]
fn c3d_frame_counts_are_checked_against_the_file_length() {
    use capture_solver::io::c3d::{write_c3d, C3dFile, PointData};
    let dir = scratch("hostile-c3d-sizes");
    let out = dir.join("out");
    let demo = crate::faults::short_demo();
    let whole = std::fs::read(demo.join("cleaned.c3d")).unwrap();
    let cut = dir.join("cut.c3d");
    std::fs::write(&cut, &whole[..whole.len() / 2]).unwrap();
    refused(
        &["c3d", "copy", s(&cut), "--out", s(&out)],
        &["cut.c3d", "data section truncated"],
        &out,
    );
    // Four billion frames of no data (no points, no analog): TRIAL's 32-bit frame range
    // cannot be checked against the file's length, so it is bounded.
    let empty = dir.join("empty.c3d");
    write_c3d(
        &empty,
        &C3dFile::new(PointData::new(Vec::new(), 4_000_000_000, 100.0)),
    )
    .unwrap();
    refused(
        &["c3d", "copy", s(&empty), "--out", s(&out)],
        &["empty.c3d", "4000000000 frames", "refused as corrupt"],
        &out,
    );
}

/// The short demo's skeleton.json as JSON, changed by `edit`, written to `dir/name`.
fn skeleton_with(
    dir: &Path,
    name: &str,
    edit: impl FnOnce(&mut serde_json::Value),
) -> std::path::PathBuf {
    let demo = crate::faults::short_demo();
    let text = std::fs::read_to_string(demo.join("skeleton.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    edit(&mut v);
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    p
}

#[test]
fn implausible_or_unknown_skeleton_fields_and_an_empty_marker_set_blame_the_skeleton() {
    let dir = scratch("hostile-skeleton");
    let points = dir.join("points.csv");
    std::fs::write(&points, points_csv()).unwrap();
    let out = dir.join("out");
    let solve = |skeleton: &Path, needles: &[&str]| {
        refused(
            &[
                "solve",
                "--markers",
                s(&points),
                "--skeleton",
                s(skeleton),
                "--out",
                s(&out),
            ],
            needles,
            &out,
        );
    };
    let far = skeleton_with(&dir, "far.json", |v| {
        v["segments"][1]["joint"]["offset_m"] = serde_json::json!([1e300, 0.0, 0.0]);
    });
    solve(
        &far,
        &["far.json", "joint.offset_m", "1e300", "implausible"],
    );
    let typo = skeleton_with(&dir, "typo.json", |v| {
        v["segments"][1]["joint"]["offest_m"] = serde_json::json!([0.1, 0.0, 0.0]);
    });
    solve(&typo, &["typo.json", "unknown key \"offest_m\""]);
    let empty = skeleton_with(&dir, "empty.json", |v| {
        v["markers"] = serde_json::json!([]);
    });
    let said = {
        let o = Command::new(binary())
            .args([
                "solve",
                "--markers",
                s(&points),
                "--skeleton",
                s(&empty),
                "--out",
                s(&out),
            ])
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert!(
        said.contains("empty.json") && said.contains("marker set is empty"),
        "{said}"
    );
    assert!(!said.contains("points.csv"), "blames the take: {said}");
    solve(&empty, &["empty.json", "marker set is empty"]);
}

#[test]
fn implausible_lenses_are_refused_naming_camera_field_and_range() {
    let dir = scratch("hostile-lens");
    let demo = crate::faults::short_demo();
    let text = std::fs::read_to_string(demo.join("rig_calibrated.json")).unwrap();
    let out = dir.join("out");
    for (name, field, value, needles) in [
        (
            "k1.json",
            "distortion",
            ("k1", 1e6),
            &["k1.json", "distortion.k1", "implausible for a lens"][..],
        ),
        (
            "fx.json",
            "intrinsics",
            ("fx", 1e9),
            &["fx.json", "intrinsics.fx", "focal length"][..],
        ),
        (
            "cx.json",
            "intrinsics",
            ("cx", 1e5),
            &["cx.json", "intrinsics.cx", "far outside the image"][..],
        ),
    ] {
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["cameras"][2][field][value.0] = serde_json::json!(value.1);
        let rig = dir.join(name);
        std::fs::write(&rig, serde_json::to_string(&v).unwrap()).unwrap();
        let mut needles = needles.to_vec();
        let camera = v["cameras"][2]["name"].as_str().unwrap().to_owned();
        needles.push(&camera);
        refused(
            &[
                "reconstruct",
                "--rig",
                s(&rig),
                "--centroids",
                s(&demo.join("centroids.cst")),
                "--out",
                s(&out),
            ],
            &needles,
            &out,
        );
    }
}

#[test]
fn a_negative_blob_radius_is_refused_at_import() {
    let dir = scratch("hostile-radius");
    let demo = crate::faults::short_demo();
    let rig = demo.join("rig_calibrated.json");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rig).unwrap()).unwrap();
    let cam = v["cameras"][0]["name"].as_str().unwrap();
    let csv = dir.join("blobs.csv");
    std::fs::write(
        &csv,
        format!("frame,camera,x_px,y_px,radius_px\n0,{cam},10,10,2\n1,{cam},10,10,-3\n"),
    )
    .unwrap();
    let out = dir.join("out");
    refused(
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
            s(&out),
        ],
        &["blobs.csv", "line 3", "radius_px -3"],
        &out,
    );
}

#[test]
fn cameras_of_a_take_in_another_order_than_the_rig_are_matched_by_name() {
    let dir = scratch("hostile-camera-order");
    let demo = crate::faults::short_demo();
    let rig = demo.join("rig_calibrated.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rig).unwrap()).unwrap();
    let cams = v["cameras"].as_array_mut().unwrap();
    cams.reverse();
    let reversed = dir.join("reversed.json");
    std::fs::write(&reversed, serde_json::to_string(&v).unwrap()).unwrap();
    let points = |rig: &Path, out: &Path| {
        let o = Command::new(binary())
            .args([
                "reconstruct",
                "--rig",
                s(rig),
                "--centroids",
                s(&demo.join("centroids.cst")),
                "--points-csv",
                "--out",
                s(out),
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(out.join("points.csv")).unwrap()
    };
    let a = points(&rig, &dir.join("a"));
    let b = points(&reversed, &dir.join("b"));
    assert!(a.lines().count() > 1000);
    assert!(a == b, "a rig in another camera order changes the points");
}
