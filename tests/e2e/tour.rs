//! The README's tour is a test: every `sh` block of its "A tour of the pipeline" section
//! runs, in order, in an empty folder beside a `shared` link (so `../shared/data` resolves
//! as it does beside a checkout), with the binary under test first on PATH.
// Test code: a failed expectation is the test failing.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

use capture_solver_e2e::{binary, repo, scratch, shared_data};

/// The `sh` blocks of the README section headed `## A tour of the pipeline`.
fn tour_blocks(readme: &str) -> Vec<String> {
    let start = readme
        .find("## A tour of the pipeline")
        .expect("README has a tour section");
    let rest = &readme[start + 3..];
    let section = &rest[..rest.find("\n## ").unwrap_or(rest.len())];
    let mut blocks = Vec::new();
    let mut current: Option<String> = None;
    for line in section.lines() {
        match (&mut current, line.trim_end()) {
            (None, "```sh") => current = Some(String::new()),
            (Some(_), "```") => blocks.extend(current.take()),
            (Some(b), l) => {
                b.push_str(l);
                b.push('\n');
            }
            (None, _) => {}
        }
    }
    blocks
}

#[test]
fn the_readme_tour_runs_as_written() {
    let shared = shared_data().expect("the tour reads ../shared/data");
    let readme = std::fs::read_to_string(repo().join("README.md")).expect("README.md");
    let blocks = tour_blocks(&readme);
    assert!(
        blocks.len() >= 8,
        "only {} sh blocks in the tour",
        blocks.len()
    );
    let root = scratch("tour");
    let work = root.join("work");
    let bin = root.join("bin");
    std::fs::create_dir_all(&work).expect("work dir");
    std::fs::create_dir_all(&bin).expect("bin dir");
    let shared_root = shared.parent().expect("shared/data has a parent");
    std::os::unix::fs::symlink(shared_root, root.join("shared")).expect("links shared");
    std::os::unix::fs::symlink(binary(), bin.join("capture-solver")).expect("links binary");
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    for (i, block) in blocks.iter().enumerate() {
        let o = Command::new("bash")
            .args(["-euo", "pipefail", "-c", block])
            .current_dir(&work)
            .env("PATH", &path)
            .env("CAPTURE_SOLVER_PROGRESS_SECS", "0")
            .output()
            .expect("runs bash");
        assert!(
            o.status.success(),
            "tour block {} failed ({}):\n{block}\nstdout:\n{}\nstderr:\n{}",
            i + 1,
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        let said = String::from_utf8_lossy(&o.stdout);
        for line in block.lines().filter(|l| l.starts_with("capture-solver ")) {
            // Every command that names an output folder says what it wrote there.
            if line.contains("--out") && !line.contains("demo") {
                assert!(
                    said.contains("wrote"),
                    "no `wrote` line for {line:?}:\n{said}"
                );
            }
        }
    }
    // The files the tour promises exist.
    for f in [
        "rec/points.c3d",
        "rec/points.csv",
        "labelled/labelled.c3d",
        "solved/solved.mot",
        "solved/joint_angles.csv",
        "session/cleaned.c3d",
        "session/report.json",
        "session/report.html",
        "demo-out/report.html",
        "eb015/cleaned.trc",
        "proj/rays.csv",
        "wand/calibrated/rig.json",
    ] {
        assert!(
            Path::new(&work.join(f)).is_file(),
            "the tour did not write {f}"
        );
    }
}
