//! Helpers for the end-to-end tests: finding the binary, the repository and shared data,
//! and scratch folders.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The `capture-solver` binary: `$CAPTURE_SOLVER_BIN`, else the release build, else the
/// debug build. Panics with a clear message when none exists (tests must not pass without it).
pub fn binary() -> PathBuf {
    if let Ok(p) = std::env::var("CAPTURE_SOLVER_BIN") {
        return PathBuf::from(p);
    }
    for profile in ["release", "debug"] {
        let p = repo().join("target").join(profile).join("capture-solver");
        if p.exists() {
            return p;
        }
    }
    panic!(
        "capture-solver binary not found: run `cargo build --release` or set CAPTURE_SOLVER_BIN"
    );
}

/// Runs the binary with arguments.
pub fn run(args: &[&str]) -> Output {
    Command::new(binary())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", binary().display()))
}

/// The shared data folder (`../shared/data` from the repository root), or `None` with a
/// message saying that it is absent.
pub fn shared_data() -> Option<PathBuf> {
    let p = repo().join("../shared/data");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!(
            "shared data absent at {}: the test that needs it cannot check anything",
            p.display()
        );
        None
    }
}

/// A fresh scratch folder under the target directory, unique per test name.
pub fn scratch(name: &str) -> PathBuf {
    let p = repo().join("target/e2e-scratch").join(name);
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    p
}
