//! Fuzz target `pose2sim_toml`: [`capture_solver::fuzzing::pose2sim_toml`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::pose2sim_toml(data));
