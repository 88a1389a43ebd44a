//! Fuzz target `bvh`: [`capture_solver::fuzzing::bvh`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::bvh(data));
