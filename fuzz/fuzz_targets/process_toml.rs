//! Fuzz target `process_toml`: [`capture_solver::fuzzing::process_toml`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::process_toml(data));
