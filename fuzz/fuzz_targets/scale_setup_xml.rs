//! Fuzz target `scale_setup_xml`: [`capture_solver::fuzzing::scale_setup_xml`] on arbitrary bytes.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| capture_solver::fuzzing::scale_setup_xml(data));
