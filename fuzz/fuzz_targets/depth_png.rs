#![no_main]
//! `cargo +nightly fuzz run depth_png`: see depthflow_tests::fuzz::run.

libfuzzer_sys::fuzz_target!(|data: &[u8]| depthflow_tests::fuzz::run("depth_png", data));
