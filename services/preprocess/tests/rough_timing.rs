//! Rough wall-clock of one VGA frame in the test profile (crate at opt-level 1, FFT crates at
//! opt 3). Prints only; real numbers come from `benches/preprocess.rs`.

use depthflow_preprocess::{PreprocessConfig, Preprocessor};

#[test]
#[ignore = "timing printout only; run with --ignored --nocapture"]
fn rough_vga_timing() {
    let Some(dir) = depthflow_contract::data_or_skip("tum-fr1-desk") else {
        return;
    };
    let img = image::open(dir.join("1_depth.png")).unwrap().into_luma16();
    let (w, h) = img.dimensions();
    let input = img.into_raw();
    let mut out = vec![0u16; input.len()];
    let mut p = Preprocessor::new(PreprocessConfig::default());
    p.process(w, h, &input, &mut out).unwrap();
    let t = std::time::Instant::now();
    for _ in 0..10 {
        p.process(w, h, &input, &mut out).unwrap();
    }
    println!(
        "VGA default: {:.2} ms/frame",
        t.elapsed().as_secs_f64() * 100.0
    );
}
