//! Replays every committed fuzz input — the seeds (`fuzz/seeds/TARGET/`) and the inputs that
//! once crashed a target (`fuzz/artifacts-replay/TARGET/`) — through the same entry points
//! the cargo-fuzz targets call ([`capture_solver::fuzzing`]). Each must return (`Ok` or
//! `Err` inside, no panic) and quickly; this keeps the bugs the fuzzer found fixed on
//! stable Rust, without the fuzzer.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use capture_solver::fuzzing::{target, TARGETS};

/// Longest one input may take (the fuzzer's hang limit is 10 s; these are small files).
const MOST_PER_INPUT: Duration = Duration::from_secs(2);

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

/// `(target, file)` for every file under `fuzz/<folder>/<target>/`; a folder that names no
/// target is an error (its inputs would silently never run).
fn inputs(folder: &str) -> Vec<(String, PathBuf)> {
    let dir = fuzz_dir().join(folder);
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return out;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        assert!(
            target(&name).is_some(),
            "{}: no fuzz target called {name:?}",
            entry.path().display()
        );
        let files = std::fs::read_dir(entry.path())
            .unwrap_or_else(|e| panic!("{}: {e}", entry.path().display()));
        for file in files.flatten() {
            out.push((name.clone(), file.path()));
        }
    }
    out.sort();
    out
}

fn replay(inputs: &[(String, PathBuf)]) -> Vec<String> {
    let mut failures = Vec::new();
    for (name, path) in inputs {
        let data = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let Some(t) = target(name) else { continue };
        let start = Instant::now();
        let outcome = std::panic::catch_unwind(|| (t.run)(&data));
        let took = start.elapsed();
        if outcome.is_err() {
            failures.push(format!("{name}: {} panicked", path.display()));
        } else if took > MOST_PER_INPUT {
            failures.push(format!(
                "{name}: {} took {:.1} s (more than {:?})",
                path.display(),
                took.as_secs_f64(),
                MOST_PER_INPUT
            ));
        }
    }
    failures
}

#[test]
fn every_target_has_seeds_and_every_seed_returns() {
    let seeds = inputs("seeds");
    for t in TARGETS {
        assert!(
            seeds.iter().any(|(name, _)| name == t.name),
            "fuzz target {} has no seed in fuzz/seeds/{}/",
            t.name,
            t.name
        );
    }
    let failures = replay(&seeds);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn inputs_that_once_crashed_a_target_return() {
    let crashes = inputs("artifacts-replay");
    let failures = replay(&crashes);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn every_fuzz_target_is_a_cargo_fuzz_binary() {
    let manifest = std::fs::read_to_string(fuzz_dir().join("Cargo.toml")).expect("fuzz/Cargo.toml");
    for t in TARGETS {
        assert!(
            manifest.contains(&format!("name = \"{}\"", t.name)),
            "fuzz/Cargo.toml has no [[bin]] {}",
            t.name
        );
        assert!(
            fuzz_dir()
                .join("fuzz_targets")
                .join(format!("{}.rs", t.name))
                .is_file(),
            "fuzz/fuzz_targets/{}.rs is missing",
            t.name
        );
    }
}
