//! Fuzz target `mot`: [`capture_solver::fuzzing::mot`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::mot(data));
