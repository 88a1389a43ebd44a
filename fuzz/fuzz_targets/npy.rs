//! Fuzz target `npy`: [`capture_solver::fuzzing::npy`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::npy(data));
