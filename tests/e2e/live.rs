//! `live` on loopback: the demo's take sent with `live-send`, read with `live-subscribe`.
// Test code: a failed expectation is the test failing.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use capture_solver_e2e::{binary, run, scratch};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Starts `live` with `extra` flags on free ports; returns the child and the input and
/// publish addresses it printed.
fn start_live(demo: &Path, stats: &Path, extra: &[&str]) -> (Child, String, String) {
    let mut child = Command::new(binary())
        .args([
            "live",
            "--listen",
            "127.0.0.1:0",
            "--publish",
            "127.0.0.1:0",
            "--rig",
            s(&demo.join("rig_calibrated.json")),
            "--model",
            s(&demo.join("model.json")),
            "--skeleton",
            s(&demo.join("skeleton.json")),
            "--config",
            s(&demo.join("settings.toml")),
            "--sigma-px",
            "0.2",
            "--stats",
            s(stats),
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .spawn()
        .expect("starts live");
    let mut first = String::new();
    std::io::BufReader::new(child.stdout.as_mut().expect("stdout"))
        .read_line(&mut first)
        .expect("reads live's first line");
    // "live: listening for centroid frames on tcp A, publishing on tcp B"
    let words: Vec<&str> = first.split_whitespace().collect();
    let input = words.get(7).expect("input address").trim_end_matches(',');
    let publish = words.last().expect("publish address");
    (child, input.to_owned(), (*publish).to_owned())
}

/// Kills a child left running when a check fails (a live process would wait forever).
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn demo() -> std::path::PathBuf {
    let dir = scratch("live-demo");
    let o = run(&["demo", "--out", s(&dir)]);
    assert!(
        o.status.success(),
        "demo: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    dir
}

#[test]
fn a_take_sent_over_loopback_is_answered_frame_by_frame_and_a_slow_subscriber_drops_frames() {
    let d = demo();
    let dir = scratch("live");
    let frames = 240; // 2 s at the demo's 120 Hz
                      // 1. A subscriber that keeps up: every frame answered, in order.
    let stats = dir.join("live.json");
    let (live, input, publish) = start_live(&d, &stats, &[]);
    let mut live = Running(live);
    let lines = dir.join("frames.jsonl");
    let sub = Command::new(binary())
        .args(["live-subscribe", "--from", &publish, "--out", s(&lines)])
        .stdout(Stdio::piped())
        .spawn()
        .expect("subscriber");
    std::thread::sleep(std::time::Duration::from_millis(300));
    let sent = run(&[
        "live-send",
        "--take",
        s(&d.join("centroids.cst")),
        "--to",
        &input,
        "--frames",
        &frames.to_string(),
    ]);
    assert!(
        sent.status.success(),
        "{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    assert!(live.0.wait().expect("live ends").success());
    let got = sub.wait_with_output().expect("subscriber ends");
    let summary = json(&String::from_utf8_lossy(&got.stdout));
    assert_eq!(summary["frames"], frames, "{summary}");
    assert_eq!(summary["out_of_order"], 0, "{summary}");
    assert_eq!(summary["first_frame"], 0);
    assert_eq!(summary["last_frame"], frames - 1);
    let st = json(&std::fs::read_to_string(&stats).expect("stats"));
    assert_eq!(st["frames_received"], frames, "{st}");
    assert_eq!(st["frames_published"], frames, "{st}");
    assert_eq!(st["frames_dropped"], 0, "{st}");
    for k in ["p50", "p90", "p99", "max"] {
        assert!(
            st["latency_us"][k].as_f64().is_some_and(|v| v > 0.0),
            "{st}"
        );
    }

    // 2. The labelled points against `process` with the same settings (σ given, no filter,
    // no fill): each of process's measured named samples in these frames is a published
    // point within 1e-6 m (cleaned.c3d keeps float32 millimetres), and carries the same name.
    let config = dir.join("settings.toml");
    let text = std::fs::read_to_string(d.join("settings.toml")).expect("settings");
    let text = text.replace("[reconstruct]\n", "[reconstruct]\nsigma_px = 0.2\n");
    std::fs::write(&config, text).expect("writes config");
    let out = dir.join("process");
    let o = run(&[
        "process",
        "--centroids",
        s(&d.join("centroids.cst")),
        "--rig",
        s(&d.join("rig_calibrated.json")),
        "--model",
        s(&d.join("model.json")),
        "--config",
        s(&config),
        "--out",
        s(&out),
    ]);
    assert!(
        o.status.success(),
        "process: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let take = capture_solver::cli::track::load_take(&out.join("cleaned.c3d"))
        .expect("reads cleaned.c3d")
        .0;
    let published: Vec<serde_json::Value> = std::fs::read_to_string(&lines)
        .expect("lines")
        .lines()
        .skip(1)
        .map(json)
        .collect();
    let (mut compared, mut found, mut same_name) = (0usize, 0usize, 0usize);
    for (f, line) in published.iter().enumerate() {
        let markers = line["markers"].as_object().expect("markers");
        for m in 0..take.markers() {
            let name = &take.names[m];
            if name.starts_with('*') || !take.provenance(m, f).is_measured() {
                continue;
            }
            let Some(p) = take.position(m, f) else {
                continue;
            };
            compared += 1;
            let near = markers.iter().find(|(_, v)| {
                let q = [v[0].as_f64(), v[1].as_f64(), v[2].as_f64()];
                let q = glam::DVec3::new(
                    q[0].unwrap_or(f64::NAN),
                    q[1].unwrap_or(f64::NAN),
                    q[2].unwrap_or(f64::NAN),
                );
                (q - p).length() < 1e-6
            });
            if let Some((n, _)) = near {
                found += 1;
                same_name += usize::from(n == name);
            }
        }
    }
    assert!(compared > 30 * frames, "{compared}");
    assert_eq!(found, compared, "process's points not published");
    let agree = same_name as f64 / compared as f64;
    eprintln!("live names {same_name} of {compared} of process's samples alike ({agree:.4})");
    assert!(agree >= 0.99, "{same_name} of {compared}");

    // 3. A subscriber that does not read: the queue fills, frames are dropped and counted,
    // and the receiver keeps taking frames at the sender's rate.
    let stats = dir.join("slow.json");
    let (live, input, publish) = start_live(&d, &stats, &["--queue-frames", "4"]);
    let mut live = Running(live);
    let slow = Command::new(binary())
        .args(["live-subscribe", "--from", &publish, "--stall-secs", "6"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("slow subscriber");
    std::thread::sleep(std::time::Duration::from_millis(300));
    let all = 1200;
    let sent = run(&[
        "live-send",
        "--take",
        s(&d.join("centroids.cst")),
        "--to",
        &input,
        "--rate",
        "400",
    ]);
    assert!(
        sent.status.success(),
        "{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    let sender = json(&String::from_utf8_lossy(&sent.stdout));
    assert_eq!(sender["frames_sent"], all);
    // 1200 frames at 400 Hz: 3 s, however slow the subscriber.
    assert!(sender["secs"].as_f64().is_some_and(|t| t < 4.0), "{sender}");
    assert!(live.0.wait().expect("live ends").success());
    let got = slow.wait_with_output().expect("slow subscriber ends");
    let summary = json(&String::from_utf8_lossy(&got.stdout));
    let st = json(&std::fs::read_to_string(&stats).expect("stats"));
    assert_eq!(st["frames_received"], all, "{st}");
    let dropped = st["frames_dropped"].as_u64().expect("dropped");
    let published = st["frames_published"].as_u64().expect("published");
    assert!(dropped > 0, "{st}");
    assert_eq!(dropped + published, all, "{st}");
    assert_eq!(summary["frames"], published, "{summary} {st}");
    assert_eq!(summary["out_of_order"], 0, "{summary}");
}
