#![no_main]
//! `cargo +nightly fuzz run contract`: see depthflow_tests::fuzz::run.

libfuzzer_sys::fuzz_target!(|data: &[u8]| depthflow_tests::fuzz::run("contract", data));
