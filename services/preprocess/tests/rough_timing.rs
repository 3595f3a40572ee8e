//! Rough wall-clock of one VGA frame: the minimum over repeated runs (robust to a noisy,
//! shared machine). Prints only; the reported numbers come from `benches/preprocess.rs`.

use depthflow_preprocess::{HoleFill, PreprocessConfig, Preprocessor};

#[test]
#[ignore = "timing printout only; run with --release --ignored --nocapture"]
fn rough_vga_timing() {
    let Some(dir) = depthflow_contract::data_or_skip("tum-fr1-desk") else {
        return;
    };
    let img = image::open(dir.join("1_depth.png")).unwrap().into_luma16();
    let (w, h) = img.dimensions();
    let input = img.into_raw();
    let mut out = vec![0u16; input.len()];
    for (name, cfg) in [
        ("paper", PreprocessConfig::paper()),
        (
            "fill none, no filter",
            PreprocessConfig {
                hole_fill: HoleFill::None,
                cutoff: f64::INFINITY,
                ..PreprocessConfig::paper()
            },
        ),
        (
            "push-pull, no filter",
            PreprocessConfig {
                cutoff: f64::INFINITY,
                ..PreprocessConfig::paper()
            },
        ),
        (
            "fill none + filter",
            PreprocessConfig {
                hole_fill: HoleFill::None,
                ..PreprocessConfig::paper()
            },
        ),
    ] {
        let mut p = Preprocessor::new(cfg);
        p.process(w, h, &input, &mut out).unwrap();
        let mut best = f64::MAX;
        for _ in 0..40 {
            let t = std::time::Instant::now();
            p.process(w, h, &input, &mut out).unwrap();
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
        }
        println!("VGA {name}: min {best:.2} ms/frame");
    }
}
