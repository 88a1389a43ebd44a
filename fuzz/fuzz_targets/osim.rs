//! Fuzz target `osim`: [`capture_solver::fuzzing::osim`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::osim(data));
