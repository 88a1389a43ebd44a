//! Fuzz target `asf_amc`: [`capture_solver::fuzzing::asf_amc`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::asf_amc(data));
