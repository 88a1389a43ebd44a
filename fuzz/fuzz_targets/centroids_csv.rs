//! Fuzz target `centroids_csv`: [`capture_solver::fuzzing::centroids_csv`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::centroids_csv(data));
