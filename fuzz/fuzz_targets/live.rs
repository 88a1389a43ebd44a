//! Fuzz target `live`: [`capture_solver::fuzzing::live`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::live(data));
