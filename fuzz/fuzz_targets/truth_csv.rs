//! Fuzz target `truth_csv`: [`capture_solver::fuzzing::truth_csv`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::truth_csv(data));
