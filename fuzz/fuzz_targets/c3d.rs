//! Fuzz target `c3d`: [`capture_solver::fuzzing::c3d`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::c3d(data));
