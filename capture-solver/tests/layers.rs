//! The layers of DESIGN.md hold in the library's non-test code: a module uses only the
//! layers below it (`calibration` ← `reconstruct`; `skeleton` ← `track`; `rigid` ← `track`,
//! `face`; every stage ← `io` ← `cli`), and nothing library-side uses the generator
//! (`synthetic`), which may use any of them. In `calibration`: camera and rig, then
//! triangulation, then bundle adjustment, then the wand code that feeds it.
//!
//! Read from the sources: `use` paths and inline paths (`crate::x::`, `super::super::x`) in
//! code outside `#[cfg(test)]` items and comments.

#![allow(clippy::expect_used)]

use std::path::{Path, PathBuf};

/// The source text of a file without comments and without `#[cfg(test)]` items.
fn library_code(text: &str) -> String {
    let mut out = String::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        let trimmed = line.trim_start();
        if trimmed.starts_with("#[cfg(test)]") {
            // Skip the item that follows: up to its matching closing brace (or `;`).
            let mut depth = 0i64;
            let mut opened = false;
            for next in lines.by_ref() {
                let code = next.split("//").next().unwrap_or("");
                for c in code.chars() {
                    match c {
                        '{' => {
                            depth += 1;
                            opened = true;
                        }
                        '}' => depth -= 1,
                        _ => {}
                    }
                }
                if (opened && depth <= 0) || (!opened && code.trim_end().ends_with(';')) {
                    break;
                }
            }
            continue;
        }
        if trimmed.starts_with("//") {
            continue;
        }
        out.push_str(line.split("//").next().unwrap_or(""));
        out.push('\n');
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Every use of a forbidden module in the library code of `files`, as `file: module`.
fn violations(root: &Path, files: &[&str], forbidden: &[&str]) -> Vec<String> {
    let mut paths = Vec::new();
    for f in files {
        let p = root.join(f);
        if p.is_dir() {
            rust_files(&p, &mut paths);
        } else {
            paths.push(p);
        }
    }
    assert!(!paths.is_empty(), "no sources under {files:?}");
    let mut found = Vec::new();
    for path in paths {
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let code = library_code(&text);
        for m in forbidden {
            let patterns = [
                format!("crate::{m}::"),
                format!("crate::{m};"),
                format!("crate::{{{m}"),
                format!("crate::{m}}}"),
                format!("super::super::{m}"),
            ];
            if patterns.iter().any(|p| code.contains(p.as_str())) {
                found.push(format!(
                    "{}: {m}",
                    path.strip_prefix(root).unwrap_or(&path).display()
                ));
            }
        }
    }
    found
}

#[test]
fn capture_solver_layers_are_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let rules: &[(&str, &[&str])] = &[
        (
            "reconstruct",
            &[
                "track",
                "skeleton",
                "rigid",
                "face",
                "io",
                "cli",
                "synthetic",
            ],
        ),
        (
            "skeleton",
            &[
                "track",
                "reconstruct",
                "rigid",
                "face",
                "io",
                "cli",
                "synthetic",
            ],
        ),
        (
            "rigid",
            &["track", "skeleton", "face", "io", "cli", "synthetic"],
        ),
        ("face", &["track", "io", "cli", "synthetic"]),
        ("track", &["face", "io", "cli", "synthetic"]),
        ("io", &["cli", "synthetic"]),
        ("synthetic", &["cli"]),
    ];
    let mut all = Vec::new();
    for (module, forbidden) in rules {
        all.extend(violations(&src, &[module], forbidden));
    }
    assert!(
        all.is_empty(),
        "layers crossed the wrong way:\n{}",
        all.join("\n")
    );
}

#[test]
fn calibration_layers_are_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../calibration/src");
    let mut all = violations(
        &src,
        &["camera.rs", "convert.rs", "rig.rs", "error.rs"],
        &["triangulate", "bundle", "wand"],
    );
    all.extend(violations(&src, &["triangulate.rs"], &["bundle", "wand"]));
    all.extend(violations(&src, &["bundle.rs"], &["wand"]));
    assert!(
        all.is_empty(),
        "layers crossed the wrong way:\n{}",
        all.join("\n")
    );
}

#[test]
fn the_check_sees_a_crossing() {
    // A use in library code is seen; the same in a test module or a comment is not.
    let code = "use crate::synthetic::Scene;\n";
    assert!(library_code(code).contains("crate::synthetic::"));
    let test_only = "// crate::synthetic::x\n#[cfg(test)]\nmod tests {\n    use crate::synthetic::Scene;\n    fn f() { if true { } }\n}\nfn g() {}\n";
    let kept = library_code(test_only);
    assert!(!kept.contains("synthetic"), "{kept}");
    assert!(kept.contains("fn g()"), "{kept}");
}
