#![no_main]
//! `cargo +nightly fuzz run mat`: see depthflow_tests::fuzz::run.

libfuzzer_sys::fuzz_target!(|data: &[u8]| depthflow_tests::fuzz::run("mat", data));
