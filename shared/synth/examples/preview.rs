//! Writes a few frames as 8-bit previews: `cargo run --example preview -- OUT_DIR [SEED] [N]`.
use depthflow_synth::{SceneConfig, render};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).map(String::as_str).unwrap_or("."));
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let n: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4);
    std::fs::create_dir_all(&out).expect("output folder");
    for i in 0..n {
        let f = render(seed, i, &SceneConfig::default());
        let (lo, hi) = (400.0, 3000.0);
        let mut img = image::GrayImage::new(f.width * 2, f.height);
        for (j, &d) in f.depth.iter().enumerate() {
            let (x, y) = (j as u32 % f.width, j as u32 / f.width);
            let g = if d == 0 {
                0
            } else {
                (255.0 - 230.0 * ((d as f64 - lo) / (hi - lo)).clamp(0.0, 1.0)) as u8
            };
            img.put_pixel(x, y, image::Luma([g]));
            let l = f.instance[j] as u32 * 40 + f.plane_label[j] as u32 * 13;
            img.put_pixel(x + f.width, y, image::Luma([(l % 256) as u8]));
        }
        img.save(out.join(format!("preview_{seed}_{i}.png")))
            .expect("write preview");
        let names: Vec<&str> = f.objects.iter().map(|o| o.class_name.as_str()).collect();
        println!(
            "frame {i}: elev {:.0} dist {:.2} video {} objects {names:?}",
            f.camera.elevation_deg, f.camera.distance_m, f.camera.video
        );
    }
}
