//! Renders N VGA frames (`cargo run --release --example throughput -- N`); time it with
//! `time` to see CPU seconds per frame on a loaded machine.
use depthflow_synth::{SceneConfig, render};

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(100);
    let cfg = SceneConfig::default();
    let mut px = 0u64;
    for i in 0..n {
        px += render(7, i, &cfg).objects.len() as u64;
    }
    println!("{n} frames, {px} objects");
}
