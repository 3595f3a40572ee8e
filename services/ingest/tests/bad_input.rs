//! Bad input never vanishes: every candidate file a reader skips comes out of the stream as an
//! error naming the file (the ingest stage counts it as rejected), and only images of another
//! kind with a sound header (colour frames, 8-bit masks) are left out, by design.
//!
//! The regression: 300 mutated depth PNGs in an `images:` folder gave 295 errors and 0 frames;
//! the other 5 had a mutated IHDR colour type or bit depth, so the header probe took them for
//! colour images and left them out without a word. The probe now checks the IHDR's CRC.

use depthflow_ingest::{Source, SourceOptions, open, write_depth_png};
use std::path::Path;

/// xorshift64*: deterministic mutations without a dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// `n` mutants of `good`: a third with bytes flipped anywhere, a third with bytes replaced in
/// the first 64 (signature, IHDR, the start of the data), a third truncated.
fn mutants(good: &[u8], n: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = Rng(seed);
    (0..n)
        .map(|i| {
            let mut b = good.to_vec();
            match i % 3 {
                0 => {
                    for _ in 0..1 + rng.below(8) {
                        let p = rng.below(b.len());
                        b[p] ^= 1 << rng.below(8);
                    }
                }
                1 => {
                    for _ in 0..1 + rng.below(4) {
                        let p = rng.below(64.min(b.len()));
                        let v = rng.below(256) as u8;
                        // a replacement equal to the byte is no mutation
                        b[p] = if b[p] == v { v ^ 0x10 } else { v };
                    }
                }
                _ => b.truncate(rng.below(b.len())),
            }
            b
        })
        .collect()
}

/// (frames, errors) of a whole pass; every error names a file of `dir`.
fn drain(s: &mut Box<dyn Source>, dir: &Path) -> (usize, usize) {
    let (mut ok, mut bad) = (0, 0);
    while let Some(f) = s.next_frame() {
        match f {
            Ok(_) => ok += 1,
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains(&dir.display().to_string()),
                    "error names no file: {e}"
                );
                bad += 1;
            }
        }
    }
    (ok, bad)
}

fn depth_png_bytes(dir: &Path) -> Vec<u8> {
    let p = dir.join("good.png");
    let depth: Vec<u16> = (0..64 * 48).map(|i| 500 + (i % 3000) as u16).collect();
    write_depth_png(&p, 64, 48, &depth).unwrap();
    let b = std::fs::read(&p).unwrap();
    std::fs::remove_file(&p).unwrap();
    b
}

fn mutated_folder(good: &[u8], n: usize, seed: u64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for (i, m) in mutants(good, n, seed).into_iter().enumerate() {
        std::fs::write(dir.path().join(format!("{i:03}.png")), m).unwrap();
    }
    dir
}

#[test]
fn every_mutated_png_is_a_frame_or_a_reported_error() {
    let scratch = tempfile::tempdir().unwrap();
    let good = depth_png_bytes(scratch.path());
    let mut sources = vec![("generated 64x48", good)];
    if let Some(d) = depthflow_contract::data_or_skip("washington-scenes/desk/desk_1") {
        sources.push((
            "desk_1_1_depth.png",
            std::fs::read(d.join("desk_1_1_depth.png")).unwrap(),
        ));
    }
    for (what, good) in sources {
        for format in ["images", "tum"] {
            let dir = mutated_folder(&good, 300, 42);
            let spec = format!("{format}:{}", dir.path().display());
            let mut s = open(&spec, &SourceOptions::default()).unwrap();
            assert_eq!(
                s.len_hint(),
                Some(300),
                "{what}, {format}: every mutant listed"
            );
            let (ok, bad) = drain(&mut s, dir.path());
            println!("{what}, {format}: 300 mutants, {ok} frames, {bad} errors");
            assert_eq!(ok + bad, 300, "{what}, {format}: a mutant vanished");
        }
    }
}

#[test]
fn a_corrupt_header_is_an_error_and_a_sound_colour_header_is_left_out() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = depth_png_bytes(d);
    // IHDR colour type 0 -> 2 (RGB) and bit depth 16 -> 8: a probe without the CRC took
    // these for colour images.
    for (name, at, v) in [("ct.png", 25usize, 2u8), ("bd.png", 24, 8)] {
        let mut b = good.clone();
        b[at] = v;
        std::fs::write(d.join(name), b).unwrap();
        let e = depthflow_ingest::probe_png(&d.join(name))
            .unwrap_err()
            .to_string();
        assert!(e.contains("CRC") && e.contains(name), "{e}");
    }
    image::RgbImage::new(3, 2)
        .save(d.join("colour.png"))
        .unwrap();
    image::GrayImage::new(3, 2)
        .save(d.join("mask.png"))
        .unwrap();
    std::fs::write(d.join("notes.txt"), "not an image").unwrap();
    std::fs::write(d.join("good.png"), &good).unwrap();
    for format in ["images", "tum"] {
        let mut s = open(&format!("{format}:{}", d.display()), &Default::default()).unwrap();
        // ct.png, bd.png, good.png; colour.png, mask.png and notes.txt are left out
        assert_eq!(s.len_hint(), Some(3), "{format}");
        assert_eq!(drain(&mut s, d), (1, 2), "{format}");
    }
}

#[test]
fn misnamed_depth_files_of_the_washington_layouts_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Object layout: one good full frame, one depth file whose name does not parse.
    let obj = d.join("obj/apple/apple_1");
    std::fs::create_dir_all(&obj).unwrap();
    for base in ["apple_1_1_1", "apple_1_one_1"] {
        write_depth_png(&obj.join(format!("{base}_depth.png")), 4, 4, &[800; 16]).unwrap();
        image::GrayImage::from_pixel(4, 4, image::Luma([255]))
            .save(obj.join(format!("{base}_mask.png")))
            .unwrap();
    }
    let mut s = open(
        &format!("washington-object:{}", d.join("obj").display()),
        &Default::default(),
    )
    .unwrap();
    assert_eq!(drain(&mut s, &obj), (1, 1));
    // Scenes layout: a v1 frame, a v2 frame and one of neither name.
    let sc = d.join("scenes");
    std::fs::create_dir_all(&sc).unwrap();
    for name in ["desk_1_1_depth.png", "00001-depth.png", "desk_x_depth.png"] {
        write_depth_png(&sc.join(name), 4, 4, &[800; 16]).unwrap();
    }
    let mut s = open(
        &format!("washington-scenes:{}", sc.display()),
        &Default::default(),
    )
    .unwrap();
    assert_eq!(drain(&mut s, &sc), (2, 1));
}

/// Found by fuzzing (`fuzz/`, target `mat`): 876 bytes declaring a struct array without
/// fields and vast dimensions made the reader allocate 6 GB. It is a clear error now.
#[test]
fn fuzz_regression_mat_struct_without_fields_is_an_error() {
    let bytes = include_bytes!("fuzz_regressions/mat_empty_struct_oom.mat");
    let err = depthflow_ingest::mat::read_mat(bytes).expect_err("a corrupt .mat");
    assert!(err.to_string().contains("without fields"), "{err}");
}
