//! Corrupt input: errors that name the file, topic, message and reason; never a panic.

use depthflow_bag::{BagError, BagReader, BagWriter, Header, Image, Time, encode_cdr};
use std::collections::BTreeMap;
use std::path::Path;

fn image(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
    Image {
        header: Header {
            stamp: Time {
                sec: 10,
                nanosec: 20,
            },
            frame_id: "f".into(),
        },
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data,
    }
}

/// Writes raw payloads on one `sensor_msgs/msg/Image` channel `/cam/image`.
fn write_raw(path: &Path, payloads: &[Vec<u8>]) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::Writer::new(f).unwrap();
    let schema = depthflow_bag::msgs::image_schema();
    let sid = w
        .add_schema("sensor_msgs/msg/Image", "ros2msg", schema.as_bytes())
        .unwrap();
    let ch = w
        .add_channel(sid, "/cam/image", "cdr", &BTreeMap::new())
        .unwrap();
    for (i, p) in payloads.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: i as u32,
            log_time: i as u64,
            publish_time: i as u64,
        };
        w.write_to_known_channel(&header, p).unwrap();
    }
    w.finish().unwrap();
}

fn good() -> Vec<u8> {
    encode_cdr(&image("16UC1", 2, 2, 4, vec![1, 0, 2, 0, 3, 0, 4, 0]), 64).unwrap()
}

fn message_error(r: Option<Result<depthflow_bag::DepthFrame, BagError>>) -> String {
    match r {
        Some(Err(e @ BagError::Message { .. })) => e.to_string(),
        other => panic!("expected a message error, got {other:?}"),
    }
}

#[test]
fn bad_messages_are_reported_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.mcap");
    let mut cut = good();
    cut.truncate(cut.len() - 3);
    let mut bad_header = good();
    bad_header[1] = 0x07;
    write_raw(
        &path,
        &[
            good(),
            encode_cdr(&image("rgb8", 2, 2, 6, vec![0; 12]), 64).unwrap(),
            encode_cdr(&image("16UC1", 2, 2, 4, vec![0; 7]), 64).unwrap(),
            encode_cdr(&image("16UC1", 2, 2, 3, vec![0; 6]), 64).unwrap(),
            encode_cdr(&image("16UC1", 0, 2, 0, vec![]), 64).unwrap(),
            cut,
            bad_header,
            vec![0, 1],
            good(),
        ],
    );
    let mut r = BagReader::open(&path, Some("/cam/image")).unwrap();
    assert_eq!(r.len(), 9);
    let (meta, px, _) = r.next_depth().unwrap().unwrap();
    assert_eq!((meta.stamp_ns, px), (10_000_000_020, vec![1, 2, 3, 4]));

    let reasons = [
        "message #1: encoding `rgb8` is not a depth encoding",
        "message #2: data has 7 bytes, step 4 x height 2 = 8",
        "message #3: step 3 is shorter than a row",
        "message #4: image size 0x2 is out of range",
        "message #5: CDR decoding failed",
        "message #6: unsupported CDR encapsulation",
        "message #7: 2 bytes: shorter than the CDR header",
    ];
    for want in reasons {
        let e = message_error(r.next_depth());
        println!("{e}");
        assert!(
            e.contains("/cam/image") && e.contains(want),
            "{e} !~ {want}"
        );
        assert!(e.contains("bad.mcap"), "{e}");
    }
    // The stream goes on after bad messages.
    let (_, px, _) = r.next_depth().unwrap().unwrap();
    assert_eq!(px, vec![1, 2, 3, 4]);
    assert!(r.next_depth().is_none());
}

#[test]
fn truncated_and_garbage_files_fail_to_open() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let mut w = BagWriter::create(&path).unwrap();
    for i in 0..20u16 {
        let px: Vec<u16> = (0..64 * 48)
            .map(|p| (p as u16).wrapping_mul(i + 1))
            .collect();
        w.write_depth("/d", i as u64, "f", 64, 48, 0.001, &px)
            .unwrap();
    }
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();

    for (name, data) in [
        ("half.mcap", bytes[..bytes.len() / 2].to_vec()),
        ("tail_cut.mcap", bytes[..bytes.len() - 5].to_vec()),
        ("magic_only.mcap", bytes[..8].to_vec()),
        ("empty.mcap", vec![]),
        ("garbage.mcap", b"this is not an mcap file at all".to_vec()),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, &data).unwrap();
        let e = BagReader::open(&p, None).err().expect(name);
        println!("{name}: {e}");
        assert!(matches!(e, BagError::Mcap { .. }), "{name}: {e}");
        assert!(e.to_string().contains(name), "{e}");
    }

    // Flipping bytes inside a compressed chunk is caught (CRC or decompression), not a panic.
    let mut flipped = bytes.clone();
    let mid = bytes.len() / 3;
    for b in &mut flipped[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let p = dir.path().join("flipped.mcap");
    std::fs::write(&p, &flipped).unwrap();
    let outcome = BagReader::open(&p, None).map(|mut r| {
        let mut errors = 0;
        while let Some(m) = r.next_depth() {
            errors += m.is_err() as usize;
        }
        errors
    });
    println!("flipped: {outcome:?}");
    assert!(!matches!(outcome, Ok(0)), "corruption went unnoticed");
}

#[test]
fn topic_selection_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let mut w = BagWriter::create(&path).unwrap();
    w.write_labels("/labels", 0, "f", 1, 1, &[1]).unwrap();
    w.write_camera_info(
        "/info",
        0,
        "f",
        1,
        1,
        depthflow_contract::Intrinsics::TUM_FR1,
    )
    .unwrap();
    w.finish().unwrap();
    let e = BagReader::open(&path, None).err().unwrap().to_string();
    assert!(
        e.contains("no sensor_msgs/msg/Image topic with 16UC1 or 32FC1"),
        "{e}"
    );
    assert!(e.contains("/labels [sensor_msgs/msg/Image, 1]"), "{e}");
    let e = BagReader::open(&path, Some("/nope"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no topic /nope"), "{e}");
    let e = BagReader::open(&path, Some("/info"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("carries sensor_msgs/msg/CameraInfo"), "{e}");
    let e = BagReader::open(&dir.path().join("missing.mcap"), None)
        .err()
        .unwrap();
    assert!(matches!(e, BagError::Io { .. }), "{e}");
}

/// Thousands of single-byte corruptions of real bags (compressed and not): every outcome is
/// a value or an error, never a panic or a runaway allocation.
#[test]
fn random_corruption_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let clean = dir.path().join("clean.mcap");
    let mut w = BagWriter::create(&clean).unwrap();
    for i in 0..4u16 {
        let px: Vec<u16> = (0..16 * 12).map(|p| p as u16 ^ i).collect();
        w.write_depth("/d", i as u64, "f", 16, 12, 0.001, &px)
            .unwrap();
        w.write_camera_info(
            "/info",
            i as u64,
            "f",
            16,
            12,
            depthflow_contract::Intrinsics::TUM_FR1,
        )
        .unwrap();
    }
    w.finish().unwrap();
    let raw = dir.path().join("raw.mcap");
    write_raw(&raw, &[good(), good(), good()]);

    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        // splitmix64: deterministic positions and values.
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let (mut opened, mut frames, mut errors) = (0, 0, 0);
    for src in [&clean, &raw] {
        let bytes = std::fs::read(src).unwrap();
        let p = dir.path().join("mutant.mcap");
        for _ in 0..400 {
            let mut m = bytes.clone();
            for _ in 0..1 + next() % 3 {
                let at = (next() % m.len() as u64) as usize;
                m[at] = next() as u8;
            }
            std::fs::write(&p, &m).unwrap();
            match BagReader::open(&p, None) {
                Err(_) => errors += 1,
                Ok(mut r) => {
                    opened += 1;
                    let _ = r.camera_info();
                    while let Some(f) = r.next_depth() {
                        match f {
                            Ok((meta, px, _)) => {
                                assert_eq!(px.len(), meta.width as usize * meta.height as usize);
                                frames += 1;
                            }
                            Err(_) => errors += 1,
                        }
                    }
                }
            }
        }
    }
    println!("800 mutants: {opened} opened, {frames} frames decoded, {errors} errors");
    assert!(errors > 0 && opened > 0);
}

/// Found by the `mcap` fuzz target: an uncompressed chunk whose records run past its declared
/// length made the `mcap` crate's reader subtract with overflow (a panic with overflow checks).
#[test]
fn fuzz_regression_chunk_record_past_its_chunk_is_an_error() {
    // The second: the same in a file that ends inside the chunk.
    for bytes in [
        &include_bytes!("fuzz_regressions/mcap_chunk_record_overrun.mcap")[..],
        &include_bytes!("fuzz_regressions/mcap_chunk_record_overrun_truncated.mcap")[..],
    ] {
        let Err(err) = BagReader::from_bytes(bytes.to_vec(), None) else {
            panic!("a corrupt recording opened");
        };
        assert!(matches!(err, BagError::Mcap { .. }), "{err}");
        assert!(
            err.to_string().contains("runs past the chunk's records"),
            "{err}"
        );
    }
}
