//! Times the whole segment stage (default config) on VGA depth PNGs, one thread.
//! `stage_time <depth.png> <fx> <fy> <cx> <cy> <unit_m> [repeats]`

use depthflow_contract::{FrameHeader, Intrinsics};
use depthflow_segment::{SegmentConfig, Segmenter};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 7 {
        return Err("usage: stage_time <depth.png> <fx> <fy> <cx> <cy> <unit_m> [repeats]".into());
    }
    let num = |i: usize| a[i].parse::<f64>();
    let img = image::open(&a[1])?.into_luma16();
    let (w, h) = img.dimensions();
    let mut f = FrameHeader {
        width: w,
        height: h,
        depth_unit_m: num(6)?,
        ..Default::default()
    };
    f.set_intrinsics(Intrinsics {
        fx: num(2)?,
        fy: num(3)?,
        cx: num(4)?,
        cy: num(5)?,
    });
    let depth = img.into_raw();
    let repeats: usize = a.get(7).map(|s| s.parse()).transpose()?.unwrap_or(20);
    let mut seg = Segmenter::new(SegmentConfig::default());
    let mut labels = vec![0u16; depth.len()];
    let mut times = Vec::new();
    let mut n = 0;
    for _ in 0..repeats.max(1) {
        let t = std::time::Instant::now();
        n = seg.segment(&f, &depth, &mut labels)?.len();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{}: {n} segments, median {:.2} ms, min {:.2} ms ({} runs), stats {:?}",
        a[1],
        times[times.len() / 2],
        times[0],
        times.len(),
        seg.stats()
    );
    Ok(())
}
