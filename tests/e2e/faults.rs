//! Faults during a run: a `process` killed with SIGKILL at any moment leaves only finished
//! outputs (each identical to a complete run's) or files under a recognisable temporary
//! name, which the next run in the folder removes; SIGINT and SIGTERM leave no temporary.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use capture_solver::io::temp::temp_owner;
use capture_solver_e2e::{binary, repo, run, scratch};

/// The demo's outputs on the 2-second `small-walk` scene, made once per test binary run.
pub(crate) fn short_demo() -> PathBuf {
    static DEMO: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DEMO.get_or_init(|| {
        let dir = scratch("faults-demo");
        let scene = repo().join("datasets-synthetic/small-walk/scene.json");
        let o = run(&["demo", "--config", s(&scene), "--out", s(&dir)]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        dir
    })
    .clone()
}

// Scratch paths are ASCII; a non-UTF-8 path would be a broken test setup.
fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn process_command(demo: &Path, out: &Path) -> Command {
    let mut c = Command::new(binary());
    c.args([
        "process",
        "--centroids",
        s(&demo.join("centroids.cst")),
        "--rig",
        s(&demo.join("rig_calibrated.json")),
        "--model",
        s(&demo.join("model.json")),
        "--skeleton",
        s(&demo.join("skeleton.json")),
        "--out",
        s(out),
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

fn files(dir: &Path) -> BTreeMap<String, PathBuf> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
                .collect()
        })
        .unwrap_or_default()
}

/// Checks that `found` is a complete output: bytes equal to the complete run's, except the
/// reports (they hold timings), which must parse and be whole.
fn assert_complete(name: &str, found: &Path, reference: &Path, when: &str) {
    let bytes = std::fs::read(found).expect("reads");
    match name {
        "report.json" => {
            let v: serde_json::Value = serde_json::from_slice(&bytes)
                .unwrap_or_else(|e| panic!("{when}: report.json does not parse: {e}"));
            assert_eq!(v["schema"], "capture-solver/report/v1", "{when}");
        }
        "report.html" => {
            let text = String::from_utf8_lossy(&bytes);
            assert!(
                text.trim_end().ends_with("</html>"),
                "{when}: report.html is cut short"
            );
        }
        _ => assert!(
            bytes == std::fs::read(reference).expect("reference"),
            "{when}: {name} is not the complete output ({} bytes)",
            bytes.len()
        ),
    }
}

/// A seeded generator of fractions in [0, 1) (64-bit LCG, the high bits).
fn fractions(seed: u64) -> impl Iterator<Item = f64> {
    let mut x = seed;
    std::iter::repeat_with(move || {
        x = x
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (x >> 11) as f64 / (1u64 << 53) as f64
    })
}

#[test]
fn process_killed_at_twenty_moments_leaves_only_complete_outputs_or_temporaries() {
    let demo = short_demo();
    let dir = scratch("faults-kill");
    let reference = dir.join("complete");
    let started = Instant::now();
    let o = process_command(&demo, &reference).output().expect("runs");
    let full = started.elapsed();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let expected = files(&reference);
    assert!(expected.contains_key("cleaned.c3d") && expected.contains_key("solved.bvh"));

    let kills = 20;
    let mut with_temporaries = Vec::new();
    let mut complete_seen = 0;
    for (i, u) in fractions(16).take(kills).enumerate() {
        // Spread over the run: one kill in each twentieth of its length.
        let at = full.mul_f64((i as f64 + u) / kills as f64);
        let out = dir.join(format!("kill-{i:02}"));
        let mut child = process_command(&demo, &out).spawn().expect("starts");
        let pid = child.id();
        std::thread::sleep(at);
        let _ = child.kill();
        let _ = child.wait();
        let when = format!("killed at {:.0} ms", at.as_secs_f64() * 1e3);
        let mut temporaries = 0;
        for (name, path) in files(&out) {
            if let Some(owner) = temp_owner(&name) {
                assert_eq!(owner, pid, "{when}: {name} is not this run's temporary");
                temporaries += 1;
                continue;
            }
            let reference = expected
                .get(&name)
                .unwrap_or_else(|| panic!("{when}: {name} is neither an output nor a temporary"));
            assert_complete(&name, &path, reference, &when);
            complete_seen += 1;
        }
        if temporaries > 0 {
            with_temporaries.push(out);
        }
    }
    assert!(
        complete_seen > 0,
        "no kill came late enough to see an output"
    );
    // A run into a folder with a killed run's temporaries removes them and says so.
    let Some(stale) = with_temporaries.first() else {
        panic!("no kill left a temporary: the kill times missed every write");
    };
    let o = process_command(&demo, stale).output().expect("runs");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("a temporary left by a run that was killed"),
        "{stderr}"
    );
    for (name, path) in files(stale) {
        assert!(temp_owner(&name).is_none(), "rerun left {name}");
        let reference = expected.get(&name).expect("an output");
        assert_complete(&name, &path, reference, "rerun");
    }
}

#[test]
fn sigint_and_sigterm_stop_process_with_no_temporary_left() {
    let demo = short_demo();
    let dir = scratch("faults-signal");
    for (signal, code) in [("INT", 130), ("TERM", 143)] {
        let out = dir.join(signal);
        let child = process_command(&demo, &out).spawn().expect("starts");
        // Wait for the first temporary, so that the signal comes mid-write.
        let deadline = Instant::now() + Duration::from_secs(20);
        while !files(&out).keys().any(|n| temp_owner(n).is_some()) {
            assert!(Instant::now() < deadline, "no temporary appeared");
            std::thread::sleep(Duration::from_millis(5));
        }
        let sent = Command::new("kill")
            .args([format!("-{signal}"), child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(sent.success());
        let o = child.wait_with_output().expect("waits");
        let stderr = String::from_utf8_lossy(&o.stderr);
        if o.status.success() {
            // The run finished before the signal came: nothing to check.
            eprintln!("SIG{signal} came after the run had finished");
            continue;
        }
        assert_eq!(o.status.code(), Some(code), "SIG{signal}: {stderr}");
        assert!(stderr.contains("temporary file(s) removed"), "{stderr}");
        let left: Vec<String> = files(&out)
            .into_keys()
            .filter(|n| temp_owner(n).is_some())
            .collect();
        assert!(left.is_empty(), "SIG{signal} left {left:?}");
    }
}
