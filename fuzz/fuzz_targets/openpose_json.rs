//! Fuzz target `openpose_json`: [`capture_solver::fuzzing::openpose_json`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::openpose_json(data));
