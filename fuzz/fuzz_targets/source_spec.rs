#![no_main]
//! `cargo +nightly fuzz run source_spec`: see depthflow_tests::fuzz::run.

libfuzzer_sys::fuzz_target!(|data: &[u8]| depthflow_tests::fuzz::run("source_spec", data));
