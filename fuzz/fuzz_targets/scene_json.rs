//! Fuzz target `scene_json`: [`capture_solver::fuzzing::scene_json`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::scene_json(data));
