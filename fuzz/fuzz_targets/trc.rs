//! Fuzz target `trc`: [`capture_solver::fuzzing::trc`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::trc(data));
