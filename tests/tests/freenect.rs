#![cfg(feature = "freenect")]
//! The Kinect source (`freenect:0`) through libfreenect's own player: `fakenect DUMP program
//! args` loads its stand-in libfreenect into `program`, which then replays the dump through
//! the real API. The dumps are written here in the recorder's layout from real Kinect frames
//! (NYU's raw disparity frame; the Kinect room and Washington full frames, millimetres turned
//! back into disparity) or, without the data, from synthetic scenes.
//!
//! Needs the robot build (`cargo build --release --workspace --bins --all-features`) and
//! Debian's libfreenect-bin (`deploy/install-deps.sh`).

mod common;

use common::*;
use depthflow_ingest::freenect::dump::{DumpWriter, mm_to_disparity};
use depthflow_ingest::freenect::{
    DepthTable, FRAME_H, FRAME_W, NOMINAL_REFERENCE_DISTANCE_MM, NOMINAL_REFERENCE_PIXEL_SIZE_MM,
    zero_plane_intrinsics,
};
use std::path::{Path, PathBuf};
use std::process::Command;

const FRAMES: usize = 100;

/// One frame of a dump: where it came from, its disparities, and (for frames converted from
/// millimetres) the millimetres.
struct Source {
    name: String,
    raw: Vec<u16>,
    mm: Option<Vec<u16>>,
}

/// Depth frames for the dumps: the real Kinect frames when the data is there, else
/// synthetic scenes.
fn sources() -> Vec<Source> {
    let mut out = vec![];
    if let Some(nyu) =
        depthflow_contract::data_or_skip("open3d-testdata/other_formats/NYU_depth.pgm")
    {
        // Raw Kinect disparity, little-endian despite the header.
        let pgm = depthflow_ingest::load_pgm(&nyu).unwrap();
        assert_eq!((pgm.width, pgm.height), (640, 480));
        let raw = pgm
            .raw
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        out.push(Source {
            name: "NYU_depth.pgm".into(),
            raw,
            mm: None,
        });
    }
    let data = depthflow_contract::data_dir();
    let mut specs = vec![];
    if let Some(d) = &data {
        for (sub, spec) in [
            ("kinect-room/depth", "images"),
            ("washington-object-full", "washington-object"),
        ] {
            if d.join(sub).exists() {
                specs.push(format!("{spec}:{}", d.join(sub).display()));
            }
        }
    }
    if out.is_empty() && specs.is_empty() {
        println!("no Kinect data: the dumps hold synthetic scenes");
        specs.push("synthetic:39?frames=12".into());
    }
    for spec in specs {
        let mut s = depthflow_ingest::open(&spec, &Default::default()).unwrap();
        while let Some(f) = s.next_frame() {
            let f = f.unwrap();
            let h = f.header;
            assert_eq!((h.width, h.height), (640, 480), "{spec}");
            let mm: Vec<u16> = f
                .depth
                .iter()
                .map(|&v| (v as f64 * h.depth_unit_m * 1000.0).round().min(65_535.0) as u16)
                .collect();
            out.push(Source {
                name: format!("{spec} {}", h.stem()),
                raw: mm.iter().map(|&m| mm_to_disparity(m)).collect(),
                mm: Some(mm),
            });
        }
    }
    out
}

/// The device clock of dump frame `i`: 30 Hz of a 60 MHz clock, wrapping past 2^32 at
/// frame 41.
fn stamp(i: usize) -> u32 {
    (u32::MAX - 40 * 2_000_000).wrapping_add(i as u32 * 2_000_000)
}

/// Writes a dump of `n` frames cycling through `sources`; returns each frame's source index.
fn write_dump(dir: &Path, sources: &[Source], n: usize) -> Vec<usize> {
    let mut w = DumpWriter::create(dir).unwrap();
    (0..n)
        .map(|i| {
            let k = i % sources.len();
            w.depth(1_766_000_000.0 + i as f64 / 30.0, stamp(i), &sources[k].raw)
                .unwrap();
            k
        })
        .collect()
}

fn fakenect(dump: &Path, program: &Path) -> Command {
    let player = ["/usr/bin/fakenect", "/usr/local/bin/fakenect"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .expect("fakenect not found: install Debian's libfreenect-bin (deploy/install-deps.sh)");
    let mut c = Command::new(player);
    c.arg(dump).arg(program).env("DEPTHFLOW_LOG", "warn");
    c
}

#[test]
fn dump_replays_through_all_six_stages() {
    let tmp = tempfile::tempdir().unwrap();
    let dump = tmp.path().join("dump");
    let srcs = sources();
    write_dump(&dump, &srcs, FRAMES);
    let out = tmp.path().join("out");
    let summary = tmp.path().join("summary.json");
    let prefix = unique_prefix("freenect6");
    let n = FRAMES.to_string();
    let mut c = fakenect(&dump, &program("depthflow"));
    c.args([
        "up",
        "--source",
        "freenect:0",
        "--frames",
        &n,
        "--prefix",
        &prefix,
    ]);
    c.args(["--model", shared_model().to_str().unwrap()]);
    c.args(["--out", out.to_str().unwrap()]);
    c.args(["--summary-json", summary.to_str().unwrap()]);
    run_ok(c);
    let s = read_json(&summary);
    assert_eq!(s["frames"], FRAMES, "{s:#}");
    for name in pipeline_stages() {
        let st = stage(&s, name);
        assert_eq!(st.len(), 1, "{name}: {s:#}");
        let st = st[0];
        if name != "ingest" {
            assert_eq!(st["frames_in"], FRAMES, "{name} frames in: {s:#}");
        }
        assert_eq!(st["frames_out"], FRAMES, "{name} frames out: {s:#}");
        assert_eq!(st["rejected"], 0, "{name} rejected: {s:#}");
        assert_eq!(st["dropped"], 0, "{name} dropped: {s:#}");
    }
    // Every frame's detections, in order, with the Kinect's clock and intrinsics.
    let k = zero_plane_intrinsics(
        NOMINAL_REFERENCE_DISTANCE_MM,
        NOMINAL_REFERENCE_PIXEL_SIZE_MM,
    );
    for i in 0..FRAMES {
        let p = out.join(format!("kinect0_{i:06}_detections.json"));
        let j = read_json(&p);
        let f = &j["frame"];
        assert_eq!(f["sequence"], i, "{}", p.display());
        assert_eq!(f["device_stamp"], stamp(i), "{}", p.display());
        assert_eq!(
            (f["width"].as_u64(), f["height"].as_u64()),
            (Some(640), Some(480))
        );
        assert_eq!(f["intrinsics"], serde_json::json!([k.fx, k.fy, k.cx, k.cy]));
        assert!(j["detections"].is_array());
    }
    assert!(services_with_prefix(&prefix).is_empty());
}

#[test]
fn dump_depth_reaches_the_graph_as_recorded() {
    let tmp = tempfile::tempdir().unwrap();
    let dump = tmp.path().join("dump");
    let srcs = sources();
    let order = write_dump(&dump, &srcs, FRAMES);
    let out = tmp.path().join("out");
    let summary = tmp.path().join("summary.json");
    let prefix = unique_prefix("freenect1");
    let n = FRAMES.to_string();
    let mut c = fakenect(&dump, &program("depthflow"));
    c.args([
        "up",
        "--source",
        "freenect:0",
        "--until",
        "ingest",
        "--frames",
        &n,
    ]);
    c.args(["--prefix", &prefix, "--out", out.to_str().unwrap()]);
    c.args(["--summary-json", summary.to_str().unwrap()]);
    run_ok(c);
    let s = read_json(&summary);
    assert_eq!(stage(&s, "ingest")[0]["frames_out"], FRAMES, "{s:#}");
    assert_eq!(stage(&s, "ingest")[0]["rejected"], 0, "{s:#}");

    let table = DepthTable::nominal();
    let expected: Vec<Vec<u16>> = srcs.iter().map(|s| table.convert(&s.raw)).collect();
    for (i, &k) in order.iter().enumerate() {
        let p = out.join(format!("kinect0_{i:06}_depth.png"));
        let img = image::open(&p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .into_luma16();
        assert_eq!(
            (img.width() as usize, img.height() as usize),
            (FRAME_W, FRAME_H)
        );
        assert!(
            img.as_raw() == &expected[k],
            "{}: the depth of dump frame {i} ({}) differs from its disparities' millimetres",
            p.display(),
            srcs[k].name
        );
    }

    // The conversion itself, against the frames the dump was made from.
    for s in &srcs {
        let got = table.convert(&s.raw);
        match &s.mm {
            // NYU's raw frame: exactly what `nyu-raw:` reads from the file.
            None => {
                let path = depthflow_contract::data_dir()
                    .unwrap()
                    .join("open3d-testdata/other_formats/NYU_depth.pgm");
                let mut nyu = depthflow_ingest::open(
                    &format!("nyu-raw:{}", path.display()),
                    &Default::default(),
                )
                .unwrap();
                let f = nyu.next_frame().unwrap().unwrap();
                assert!(f.depth == got, "{}: differs from nyu-raw:", s.name);
                let valid = got.iter().filter(|&&v| v > 0).count();
                println!(
                    "{}: {valid} pixels with depth, as nyu-raw: reads them",
                    s.name
                );
            }
            // Millimetres turned into disparity and back: within half a disparity step.
            Some(mm) => {
                let (mut kept, mut had, mut worst) = (0usize, 0usize, 0f64);
                for (&m, &g) in mm.iter().zip(&got) {
                    if !(322..=10_000).contains(&m) {
                        continue;
                    }
                    had += 1;
                    if g == 0 {
                        continue;
                    }
                    kept += 1;
                    let z = m as f64 / 1000.0;
                    let half_step_mm = z * z / 351.3 * 1000.0 / 2.0 + 1.0;
                    let e = (g as f64 - m as f64).abs();
                    assert!(e <= half_step_mm, "{}: {m} mm came back as {g}", s.name);
                    worst = worst.max(e / half_step_mm);
                }
                assert!(had > 0, "{}: no depth", s.name);
                assert_eq!(kept, had, "{}: readings lost in the round trip", s.name);
                println!(
                    "{}: {kept} readings back within half a disparity step (worst {:.2} of it)",
                    s.name, worst
                );
            }
        }
    }
    assert!(services_with_prefix(&prefix).is_empty());
}

#[test]
fn the_commands_read_the_kinect_too() {
    // `process` reads sources in its own process: the CLI has the feature as well.
    let tmp = tempfile::tempdir().unwrap();
    let dump = tmp.path().join("dump");
    let srcs = sources();
    write_dump(&dump, &srcs, 6);
    let out = tmp.path().join("out");
    let mut c = fakenect(&dump, &program("depthflow"));
    c.args(["process", "--source", "freenect:0", "--until", "preprocess"]);
    c.args(["--out", out.to_str().unwrap()]);
    run_ok(c);
    let n = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with("_clean.png")
        })
        .count();
    assert_eq!(n, 6);
}

#[test]
fn no_kinect_and_broken_dumps_are_clear_errors() {
    // The real libfreenect on a machine without a Kinect.
    let out = depthflow(&[
        "up",
        "--source",
        "freenect:0",
        "--until",
        "ingest",
        "--frames",
        "1",
    ])
    .arg("--prefix")
    .arg(unique_prefix("freenect_none"))
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("freenect:0:")
            && (err.contains("no Kinect found") || err.contains("could not start")),
        "{err}"
    );

    // A dump whose frame is cut short: the player would read past its end.
    let tmp = tempfile::tempdir().unwrap();
    let dump = tmp.path().join("dump");
    let srcs = sources();
    write_dump(&dump, &srcs, 3);
    let short = std::fs::read_dir(&dump)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "pgm"))
        .unwrap();
    let bytes = std::fs::read(&short).unwrap();
    std::fs::write(&short, &bytes[..bytes.len() / 2]).unwrap();
    let mut c = fakenect(&dump, &program("depthflow"));
    c.args([
        "up",
        "--source",
        "freenect:0",
        "--until",
        "ingest",
        "--frames",
        "3",
    ]);
    c.arg("--prefix").arg(unique_prefix("freenect_short"));
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let name = short.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        err.contains(&name) && err.contains("bytes after the header"),
        "{err}"
    );

    // No INDEX.txt at all.
    std::fs::remove_file(dump.join("INDEX.txt")).unwrap();
    let mut c = fakenect(&dump, &program("depthflow"));
    c.args(["process", "--source", "freenect:0", "--until", "preprocess"]);
    c.args(["--out", tmp.path().join("o").to_str().unwrap()]);
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("INDEX.txt"), "{err}");
}
