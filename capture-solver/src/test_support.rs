//! Helpers shared by the crate's unit tests.

use std::path::PathBuf;

/// `../shared/data/<rel>` from the repository root. Panics naming the path when it is absent,
/// so a test that needs real data fails instead of passing without it.
pub fn shared_data(rel: &str) -> PathBuf {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"));
    assert!(
        root.is_dir(),
        "shared data is absent: {} is needed for this test",
        root.display()
    );
    let p = root.join(rel);
    assert!(p.exists(), "shared data is absent: {}", p.display());
    p
}
