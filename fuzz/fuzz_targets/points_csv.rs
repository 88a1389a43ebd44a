//! Fuzz target `points_csv`: [`capture_solver::fuzzing::points_csv`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::points_csv(data));
