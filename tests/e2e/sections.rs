//! Every section of an input C3D (rotations, analog samples, header events, the EVENT and
//! FORCE_PLATFORM groups, other groups) is carried into the C3D a command writes, and what
//! a points-only output (TRC, points.csv) cannot hold is named in a warning.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::Path;
use std::time::{Duration, Instant};

use capture_solver::io::c3d::{
    self, C3dFile, HeaderEvent, ParamValue, Parameter, PointData, RotationData,
};
use capture_solver_e2e::{run, scratch};
use glam::DVec3;

const FRAMES: usize = 340;
const BODIES: usize = 21;
const MARKERS: usize = 6;
const CHANNELS: usize = 4;
const SAMPLES: usize = 2;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// 340 frames at 100 Hz of 6 markers on separate smooth paths (mm, every sample measured),
/// 21 rotations, 4 analog channels × 2 samples, two header events, an EVENT group, one
/// force plate and a vendor group.
fn input() -> C3dFile {
    let labels: Vec<String> = (0..MARKERS).map(|k| format!("M{k}")).collect();
    let mut pts = PointData::new(labels, FRAMES, 100.0);
    pts.scale = 0.1;
    for f in 0..FRAMES {
        let t = f as f64 / 100.0;
        for k in 0..MARKERS {
            let a = t + k as f64;
            let p = DVec3::new(
                300.0 * k as f64 + 100.0 * a.cos(),
                100.0 * a.sin(),
                1000.0 + 50.0 * (2.0 * a).sin(),
            );
            let i = f * MARKERS + k;
            pts.positions[i] = Some((p * 8.0).round() / 8.0);
            pts.residuals[i] = 0.5;
            pts.camera_masks[i] = 0b11;
        }
    }
    let mut file = C3dFile::new(pts);
    file.analog = c3d::AnalogData {
        channels: CHANNELS,
        samples_per_frame: SAMPLES,
        values: (0..FRAMES * CHANNELS * SAMPLES)
            .map(|k| (k % 977) as f32 * 0.25 - 100.0)
            .collect(),
    };
    file.header.events = vec![
        HeaderEvent {
            time_secs: 0.5,
            display: true,
            label: "LHS".into(),
        },
        HeaderEvent {
            time_secs: 2.25,
            display: false,
            label: "RTO".into(),
        },
    ];
    let names: Vec<String> = (0..BODIES).map(|b| format!("body{b}")).collect();
    let mut rot = RotationData::new(names, FRAMES);
    for f in 0..FRAMES {
        for b in 0..BODIES {
            if (f + b) % 17 == 0 {
                continue;
            }
            let c = ((f * 7 + b) % 64) as f64 / 64.0;
            rot.set(
                f,
                b,
                [[1.0, 0.0, 0.0], [0.0, c, -c], [0.0, c, c]],
                [f as f64, b as f64 * 10.0, 1000.0],
                0.25,
            );
        }
    }
    file.rotations = rot;
    let event = file.parameters.group_mut("EVENT");
    event.set(Parameter::int16("USED", 2));
    event.set(Parameter::strings(
        "CONTEXTS",
        &["Left".into(), "Right".into()],
    ));
    event.set(Parameter::new(
        "TIMES",
        vec![2, 2],
        ParamValue::Float(vec![0.0, 0.5, 0.0, 2.25]),
    ));
    let plate = file.parameters.group_mut("FORCE_PLATFORM");
    plate.set(Parameter::int16("USED", 1));
    plate.set(Parameter::new(
        "CHANNEL",
        vec![4, 1],
        ParamValue::Int16(vec![1, 2, 3, 4]),
    ));
    plate.set(Parameter::new(
        "CORNERS",
        vec![3, 4, 1],
        ParamValue::Float((0..12).map(|k| k as f32 * 100.0).collect()),
    ));
    file.parameters
        .group_mut("MANUFACTURER")
        .set(Parameter::string("COMPANY", "Nowhere Labs"));
    file
}

fn assert_carried(what: &str, a: &C3dFile, b: &C3dFile) {
    assert_eq!(b.points.frames, a.points.frames, "{what}: frames");
    assert_eq!(b.rotations, a.rotations, "{what}: rotations");
    assert_eq!(b.analog, a.analog, "{what}: analog samples");
    assert_eq!(b.header.events, a.header.events, "{what}: header events");
    for g in ["EVENT", "FORCE_PLATFORM", "MANUFACTURER"] {
        assert_eq!(
            b.parameters.group(g).map(|g| &g.params),
            a.parameters.group(g).map(|g| &g.params),
            "{what}: group {g}"
        );
    }
    for p in ["LABELS", "RATIO", "USED"] {
        assert_eq!(
            b.parameters.get("ROTATION", p).map(|p| &p.value),
            a.parameters.get("ROTATION", p).map(|p| &p.value),
            "{what}: ROTATION:{p}"
        );
    }
}

#[test]
fn rotations_analogs_events_and_groups_are_carried_through_every_command() {
    let dir = scratch("sections_carried");
    let take = dir.join("take.c3d");
    c3d::write_c3d(&take, &input()).unwrap();
    let original = c3d::read_c3d(&take).unwrap();
    assert_eq!(original.rotations.labels.len(), BODIES);
    let started = Instant::now();
    let model = dir.join("model");
    let o = run(&["label-train", s(&take), "--out", s(&model)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let model_json = model.join("model.json");
    let commands: [(&str, Vec<&str>, &str); 7] = [
        ("c3d copy", vec!["c3d", "copy"], "copy/take.c3d"),
        (
            "c3d copy --via-markers",
            vec!["c3d", "copy", "--via-markers"],
            "via/take.c3d",
        ),
        ("track", vec!["track"], "track/tracked.c3d"),
        (
            "label",
            vec!["label", "--model", s(&model_json)],
            "label/labelled.c3d",
        ),
        ("fill", vec!["fill"], "fill/filled.c3d"),
        ("filter", vec!["filter"], "filter/filtered.c3d"),
        ("clean", vec!["clean"], "clean/cleaned.c3d"),
    ];
    for (what, args, out) in commands {
        let out = dir.join(out);
        let folder = out.parent().unwrap();
        let mut argv = args.clone();
        argv.extend([s(&take), "--out", s(folder)]);
        let o = run(&argv);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{what}: {stderr}");
        assert!(!stderr.contains("warning"), "{what}: {stderr}");
        let back = c3d::read_c3d(&out).unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_carried(what, &original, &back);
    }
    let took = started.elapsed();
    assert!(took < Duration::from_secs(20), "took {took:?}");
}

#[test]
fn a_points_only_output_names_every_section_it_drops() {
    let dir = scratch("sections_points_only");
    let take = dir.join("take.c3d");
    c3d::write_c3d(&take, &input()).unwrap();
    let expected = |out: &Path, why: &str| {
        [
            "4 analog channels × 340 frames (ANALOG, 2 samples per frame; the signals of \
             FORCE_PLATFORM's 1 force plate)"
                .to_owned(),
            "21 rotations × 340 frames (ROTATION)".to_owned(),
            "2 header events and 2 EVENT group events".to_owned(),
            "1 force plate (FORCE_PLATFORM)".to_owned(),
            "1 parameter group (\"MANUFACTURER\")".to_owned(),
        ]
        .map(|what| {
            format!(
                "warning: {}: {what} not carried into {}: {why}",
                take.display(),
                out.display()
            )
        })
    };
    let trc = "a TRC file holds marker positions only";
    let csv = "points.csv holds marker positions only";
    for (args, out, why) in [
        (vec!["c3d", "to-trc"], "to-trc/take.trc", trc),
        (vec!["fill", "--format", "trc"], "fill/filled.trc", trc),
        (vec!["clean", "--format", "csv"], "clean/cleaned.csv", csv),
    ] {
        let out = dir.join(out);
        let mut argv = args.clone();
        argv.extend([s(&take), "--out", s(out.parent().unwrap())]);
        let o = run(&argv);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{args:?}: {stderr}");
        assert!(out.is_file(), "{args:?}: {} not written", out.display());
        let lines: Vec<&str> = stderr.lines().collect();
        for line in expected(&out, why) {
            assert!(
                lines.contains(&line.as_str()),
                "{args:?}: {line:?} not in\n{stderr}"
            );
        }
    }
}
