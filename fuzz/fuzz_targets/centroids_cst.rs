//! Fuzz target `centroids_cst`: [`capture_solver::fuzzing::centroids_cst`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::centroids_cst(data));
