#![no_main]
//! `cargo +nightly fuzz run pgm`: see depthflow_tests::fuzz::run.

libfuzzer_sys::fuzz_target!(|data: &[u8]| depthflow_tests::fuzz::run("pgm", data));
