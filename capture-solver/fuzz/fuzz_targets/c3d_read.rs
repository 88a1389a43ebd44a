//! The C3D reader on arbitrary bytes: it must return (never panic, never hang), and whatever
//! it reads and the writer accepts must read back with the same points.
#![no_main]

use capture_solver::io::c3d::{parse_c3d, to_bytes};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(file) = parse_c3d(data, "fuzz") else {
        return;
    };
    let Ok(bytes) = to_bytes(&file) else {
        return;
    };
    let back = match parse_c3d(&bytes, "fuzz round trip") {
        Ok(b) => b,
        Err(e) => panic!("a file we wrote does not read back: {e}"),
    };
    assert_eq!(back.points.labels.len(), file.points.labels.len());
    assert_eq!(back.points.frames, file.points.frames);
    assert_eq!(back.points.positions.len(), file.points.positions.len());
    for (a, b) in back.points.positions.iter().zip(&file.points.positions) {
        assert_eq!(a.is_some(), b.is_some());
    }
});
