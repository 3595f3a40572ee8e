//! Fuzz harnesses: one function per target of the `fuzz/` crate (cargo-fuzz, nightly), which
//! calls it with libFuzzer's input, while `tests/tests/properties.rs` calls the same function
//! with proptest's inputs in the normal (stable) test run. Each hands the bytes to an entry
//! point that reads outside data (files, shared memory, specs, manifests), checks what a
//! successful result promises, and must not panic whatever the bytes are: an error is a fine
//! outcome, a panic (or a broken promise, asserted here) is a bug.
//!
//! [`seeds`] gives small valid inputs of every target, generated here (the corpora start from
//! them and from the real files in `DEPTHFLOW_DATA`, see `fuzz/README.md`; proptest mutates
//! them).

use depthflow_contract::{
    Detection, DetectionsHeader, EdgeHeader, FrameHeader, GroundTruthHeader, Intrinsics,
    MAX_DIMENSION, MAX_SEGMENTS, SegmentsHeader, StageStats, VectorsHeader,
};
use depthflow_ingest::{SourceSpec, depth_io, mat, nyu, washington_scenes};
use std::path::Path;

/// The model file's concrete type, as the CLI and the stages decode it.
pub type DepthflowModel = depthflow_model::Model<
    depthflow_descriptor::DescriptorModel,
    depthflow_reduce::LandmarkIsomap,
    depthflow_classify::Classifier,
>;

/// The targets, in the order of the fuzzing table.
pub const TARGETS: [&str; 9] = [
    "depth_png",
    "pgm",
    "readers",
    "mat",
    "mcap",
    "model",
    "contract",
    "source_spec",
    "manifest",
];

/// Runs target `name` on `data`.
pub fn run(name: &str, data: &[u8]) {
    match name {
        "depth_png" => depth_png(data),
        "pgm" => pgm(data),
        "readers" => readers(data),
        "mat" => mat_file(data),
        "mcap" => mcap(data),
        "model" => model(data),
        "contract" => contract(data),
        "source_spec" => source_spec(data),
        "manifest" => manifest(data),
        other => panic!("no fuzz target `{other}`"),
    }
}

fn check_image<T>(w: u32, h: u32, pixels: &[T]) {
    assert!((1..=MAX_DIMENSION).contains(&w) && (1..=MAX_DIMENSION).contains(&h));
    assert_eq!(pixels.len(), w as usize * h as usize);
}

/// The PNG decoders (depth and mask) and the header probe.
pub fn depth_png(data: &[u8]) {
    if let Ok((w, h, d)) = depth_io::decode_depth_png(data) {
        check_image(w, h, &d);
    }
    if let Ok((w, h, m)) = depth_io::decode_mask_png(data) {
        check_image(w, h, &m);
    }
    if let Some(head) = data.get(..33) {
        let mut b = [0u8; 33];
        b.copy_from_slice(head);
        if let Ok(info) = depth_io::parse_png_header(&b) {
            assert!(info.width > 0 && info.height > 0);
        }
    }
}

/// The binary PGM parser and the NYU raw conversion on top of it.
pub fn pgm(data: &[u8]) {
    if let Ok(p) = depth_io::parse_pgm(data) {
        check_image(p.width, p.height, &p.data);
        let bps = if p.maxval > 255 { 2 } else { 1 };
        assert_eq!(p.raw.len(), p.data.len() * bps);
    }
    if let Ok((w, h, d)) = nyu::decode_raw(data) {
        check_image(w, h, &d);
        assert!(d.iter().all(|&v| v <= 10_000));
    }
}

/// Splits `data` into `n` parts: each but the last is a little-endian u32 length and that
/// many bytes (short input gives short or empty parts). (u32: a real 640x480 depth PNG is
/// longer than a u16 can say.)
fn parts(data: &[u8], n: usize) -> Vec<&[u8]> {
    let mut out = Vec::with_capacity(n);
    let mut rest = data;
    for i in 0..n {
        if i + 1 == n {
            out.push(rest);
            break;
        }
        let len = match rest {
            [a, b, c, d, ..] => u32::from_le_bytes([*a, *b, *c, *d]) as usize,
            _ => 0,
        };
        let body = rest.get(4..).unwrap_or(&[]);
        let (p, r) = body.split_at(len.min(body.len()));
        out.push(p);
        rest = r;
    }
    out
}

/// Lays out parts as `len u32 + bytes` (the inverse of [`parts`]).
pub fn join_parts(first: u8, parts: &[&[u8]]) -> Vec<u8> {
    let mut out = vec![first];
    for (i, p) in parts.iter().enumerate() {
        if i + 1 < parts.len() {
            out.extend_from_slice(&(p.len().min(u32::MAX as usize) as u32).to_le_bytes());
        }
        out.extend_from_slice(p);
    }
    out
}

/// The path through the folder readers: the bytes become the files of one layout in a fresh
/// folder (first byte: 0 `images:` a PNG and a PGM, 1 `tum:` a `depth.txt` and a PNG, 2
/// `washington-object:` a crop with its mask and `loc.txt`, 3 `washington-scenes:` a v1
/// frame and its `.mat`), which the reader then lists and reads to the end.
pub fn readers(data: &[u8]) {
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    // One folder per thread, emptied for each case, in memory where there is a tmpfs: a
    // fresh folder on disk per case made file-system calls most of the cost.
    let Some(dir) = CASE_DIR.with(|c| {
        let mut c = c.borrow_mut();
        if c.is_none() {
            *c = case_dir();
        }
        c.as_ref().map(|d| d.path().to_path_buf())
    }) else {
        return;
    };
    let d = dir.join("case");
    let _ = std::fs::remove_dir_all(&d);
    if std::fs::create_dir(&d).is_err() {
        return;
    }
    let d = d.as_path();
    let write = |rel: &str, bytes: &[u8]| {
        let p = d.join(rel);
        if let Some(parent) = p.parent() {
            let _ = std::fs::create_dir_all(parent);
        }
        let _ = std::fs::write(p, bytes);
    };
    let spec = match kind % 4 {
        0 => {
            let p = parts(rest, 2);
            write("0.png", p[0]);
            write("1.pgm", p[1]);
            format!("images:{}", d.display())
        }
        1 => {
            let p = parts(rest, 2);
            write("depth.txt", p[0]);
            write("depth/1.png", p[1]);
            format!("tum:{}", d.display())
        }
        2 => {
            let p = parts(rest, 3);
            write("apple/apple_1/apple_1_1_1_depthcrop.png", p[0]);
            write("apple/apple_1/apple_1_1_1_maskcrop.png", p[1]);
            write("apple/apple_1/apple_1_1_1_loc.txt", p[2]);
            format!("washington-object:{}", d.display())
        }
        _ => {
            let p = parts(rest, 2);
            write("desk/desk_1/desk_1_1_depth.png", p[0]);
            write("desk/desk_1.mat", p[1]);
            format!("washington-scenes:{}", d.join("desk").display())
        }
    };
    let Ok(mut source) = depthflow_ingest::open(&spec, &Default::default()) else {
        return;
    };
    let n = source.len_hint().unwrap_or(0);
    let mut seen = 0;
    while let Some(frame) = source.next_frame() {
        seen += 1;
        assert!(seen <= n, "a listed source gave more frames than it listed");
        if let Ok(f) = frame {
            check_image(f.header.width, f.header.height, &f.depth);
            if let Some(inst) = f.truth.as_ref().and_then(|t| t.instance.as_ref()) {
                assert_eq!(inst.len(), f.depth.len());
            }
        }
    }
    assert_eq!(
        seen, n,
        "every listed file comes out as a frame or an error"
    );
}

thread_local! {
    static CASE_DIR: std::cell::RefCell<Option<tempfile::TempDir>> =
        const { std::cell::RefCell::new(None) };
}

fn case_dir() -> Option<tempfile::TempDir> {
    let shm = Path::new("/dev/shm");
    let b = || {
        let mut b = tempfile::Builder::new();
        b.prefix("depthflow-fuzz-");
        b
    };
    shm.is_dir()
        .then(|| b().tempdir_in(shm).ok())
        .flatten()
        .or_else(|| b().tempdir().ok())
}

/// The `.mat` reader and the Scenes v1 boxes on top of it.
pub fn mat_file(data: &[u8]) {
    if let Ok(vars) = mat::read_mat(data) {
        for (_, v) in &vars {
            walk_mat(v, 0);
        }
    }
    if let Ok(frames) = washington_scenes::parse_scene_boxes(data) {
        for b in frames.iter().flatten() {
            if let Some(p) = b.pixel_box(640, 480) {
                assert!(p.x0 < p.x1 && p.x1 <= 640 && p.y0 < p.y1 && p.y1 <= 480);
            }
        }
    }
}

fn walk_mat(v: &mat::MatValue, depth: usize) {
    assert!(depth < 64, "nesting beyond what the reader allows");
    match v {
        mat::MatValue::Numeric { data, .. } => assert_eq!(data.len(), v.len()),
        mat::MatValue::Char { .. } => {}
        mat::MatValue::Cell { items, .. } => {
            assert_eq!(items.len(), v.len());
            items.iter().for_each(|i| walk_mat(i, depth + 1));
        }
        mat::MatValue::Struct { fields, elems, .. } => {
            assert_eq!(elems.len(), v.len());
            for e in elems {
                assert_eq!(e.len(), fields.len());
                e.iter().for_each(|i| walk_mat(i, depth + 1));
            }
        }
    }
}

/// The MCAP/CDR reader: open (any topic, or the first depth topic) and replay to the end.
pub fn mcap(data: &[u8]) {
    let Ok(mut r) = depthflow_bag::BagReader::from_bytes(data.to_vec(), None) else {
        return;
    };
    let n = r.len();
    let mut seen = 0usize;
    while let Some(m) = r.next_depth() {
        seen += 1;
        assert!(seen <= n, "more messages than the topic has");
        if let Ok((msg, depth, unit)) = m {
            check_image(msg.width, msg.height, &depth);
            assert!(unit > 0.0);
        }
    }
}

/// The model file: as given, and with a header whose length and checksum match the bytes
/// (the part decoders then see the fuzzed payload). A model that loads must pass the checks
/// the stage processes run and embed and classify one vector without failing.
pub fn model(data: &[u8]) {
    try_model(data);
    let mut file = depthflow_model::MAGIC.to_vec();
    file.extend_from_slice(&depthflow_model::FORMAT_VERSION.to_le_bytes());
    file.extend_from_slice(&(data.len() as u64).to_le_bytes());
    file.extend_from_slice(&crc32(data).to_le_bytes());
    file.extend_from_slice(data);
    try_model(&file);
}

/// CRC-32 (IEEE), the model header's checksum.
fn crc32(data: &[u8]) -> u32 {
    crc32fast::hash(data)
}

fn try_model(bytes: &[u8]) {
    let Ok(m) = DepthflowModel::from_bytes(bytes) else {
        return;
    };
    if m.isomap.validate().is_err() || m.classifier.validate().is_err() {
        return;
    }
    if m.classifier.n_classes() != m.class_names.len() {
        return;
    }
    // Building an extractor's kernel bases takes milliseconds, and most decodable mutations
    // leave the descriptor part as it was: build it once per distinct descriptor model (the
    // outcome is deterministic, so nothing goes untested).
    thread_local! {
        static BUILT: std::cell::RefCell<Vec<String>> =
            const { std::cell::RefCell::new(Vec::new()) };
    }
    let key = format!("{:?}", m.descriptor);
    let fresh = BUILT.with(|b| {
        let mut b = b.borrow_mut();
        if b.contains(&key) {
            return false;
        }
        if b.len() >= 64 {
            b.remove(0);
        }
        b.push(key);
        true
    });
    if fresh {
        let _ = depthflow_descriptor::Extractor::new(m.descriptor.clone());
    }
    let mut frame = FrameHeader {
        width: 64,
        height: 48,
        ..Default::default()
    };
    frame.set_intrinsics(Intrinsics::WASHINGTON);
    let d = m.isomap.dim();
    let mut vh = VectorsHeader {
        frame,
        ..Default::default()
    };
    vh.set_records(&[Default::default()], d, &[]);
    let input = vec![0.25f32; d];
    let k = m.isomap.out_dim();
    let mut eh = VectorsHeader::default();
    let mut emb = vec![0f32; k];
    if depthflow_reduce::embed_into(&m.isomap, &vh, &input, &mut eh, &mut emb).is_ok() {
        let mut dh = DetectionsHeader::default();
        let mut dets = vec![Detection::default(); 1];
        let _ = depthflow_classify::classify_into(
            &m.classifier,
            &m.class_names,
            0.0,
            &eh,
            &emb,
            &mut dh,
            &mut dets,
        );
    }
}

/// A `#[repr(C)]` shared-memory type from raw bytes (zero-padded when short), as a
/// subscriber would find it in a sample written by anyone. Every type here is plain old
/// data (integers, floats, byte arrays): any bit pattern is a value.
fn pod<T: Copy + Default>(bytes: &[u8]) -> T {
    let mut v = T::default();
    let n = std::mem::size_of::<T>().min(bytes.len());
    // SAFETY: T is one of the contract's repr(C) POD types, valid for every bit pattern;
    // at most size_of::<T>() bytes are written into it.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), (&mut v as *mut T).cast::<u8>(), n);
    }
    v
}

fn pod_vec<T: Copy + Default>(bytes: &[u8]) -> Vec<T> {
    let s = std::mem::size_of::<T>();
    bytes.chunks(s).map(pod).collect()
}

/// Every shared-memory validator of the contract on a header and payload made of the bytes,
/// and what a sample that passes promises its receiver.
pub fn contract(data: &[u8]) {
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    match kind % 6 {
        0 => {
            let (h, p) = header_payload::<FrameHeader>(rest);
            let payload: Vec<u16> = pod_vec(p);
            if h.validate_depth(payload.len()).is_ok() {
                check_frame(&h);
            }
        }
        1 => {
            let (h, p) = header_payload::<SegmentsHeader>(rest);
            let labels: Vec<u16> = pod_vec(p);
            if h.validate(labels.len()).is_ok() {
                check_frame(&h.frame);
                assert_eq!(h.segments().len(), h.count as usize);
                for s in h.segments() {
                    assert!(s.bbox.x1 <= h.frame.width && s.bbox.y1 <= h.frame.height);
                    assert!(s.support <= h.count);
                }
                if h.validate_labels(&labels).is_ok() {
                    // what the descriptor stage does with every label
                    for &l in &labels {
                        if l > 0 {
                            let _ = h.segments()[l as usize - 1];
                        }
                    }
                }
            }
        }
        2 | 3 => {
            let (h, p) = header_payload::<VectorsHeader>(rest);
            let v: Vec<f32> = pod_vec(p);
            if h.validate(v.len()).is_ok() {
                check_frame(&h.frame);
                let dim = h.dim as usize;
                assert_eq!(v.len(), h.records().len() * dim);
                for (i, r) in h.records().iter().enumerate() {
                    let row = &v[i * dim..(i + 1) * dim];
                    for f in h.layout() {
                        let _ = &row[f.start as usize..(f.start + f.len) as usize];
                    }
                    assert!(r.bbox.x1 <= h.frame.width && r.bbox.y1 <= h.frame.height);
                }
            }
        }
        4 => {
            let (h, p) = header_payload::<DetectionsHeader>(rest);
            let d: Vec<Detection> = pod_vec(p);
            if depthflow_contract::validate_detections(&h, &d).is_ok() {
                check_frame(&h.frame);
                assert!(d.len() <= MAX_SEGMENTS);
                for det in &d {
                    let _ = det.class_name();
                    assert!(det.score.is_finite() && det.novelty >= 0.0);
                }
            }
        }
        _ => {
            if rest.first().is_some_and(|b| b & 1 == 0) {
                let (h, p) = header_payload::<GroundTruthHeader>(&rest[1..]);
                let inst: Vec<u16> = pod_vec(p);
                if h.validate(inst.len()).is_ok() {
                    check_frame(&h.frame);
                    let _ = &h.objects[..h.object_count as usize];
                    let _ = &h.planes[..h.plane_count as usize];
                }
            } else {
                let s: StageStats = pod(rest.get(1..).unwrap_or(&[]));
                if s.validate().is_ok() {
                    let _ = s.name();
                }
            }
        }
    }
}

fn header_payload<H: Copy + Default>(rest: &[u8]) -> (H, &[u8]) {
    let n = std::mem::size_of::<H>().min(rest.len());
    (pod(rest), &rest[n..])
}

fn check_frame(f: &FrameHeader) {
    assert!(f.width >= 1 && f.width <= MAX_DIMENSION && f.height >= 1);
    assert!(f.depth_unit_m.is_finite() && f.depth_unit_m > 0.0);
    assert!(f.hops().len() <= depthflow_contract::MAX_HOPS);
    let _ = f.stem();
}

/// The source-spec parser: a spec that parses prints back to itself; opening it checks the
/// options (a file format's path is replaced by a folder that does not exist, so the fuzzer
/// reads no file of this machine; `synthetic:` opens without rendering).
pub fn source_spec(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let Ok(spec) = SourceSpec::parse(&text) else {
        return;
    };
    let again = SourceSpec::parse(&spec.to_string()).expect("a printed spec parses");
    assert_eq!(again, spec, "spec round trip");
    let mut opened = spec.clone();
    if spec.format != "synthetic" {
        opened.path = "/nonexistent/depthflow-fuzz".into();
    }
    let _ = depthflow_ingest::open(&opened.to_string(), &Default::default());
}

/// The manifest: a manifest that parses and checks serialises and parses back to the same.
pub fn manifest(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let Ok(m) = depthflow_runtime::manifest::Manifest::parse(&text) else {
        return;
    };
    let printed = toml::to_string(&m).expect("a parsed manifest serialises");
    let back = depthflow_runtime::manifest::Manifest::parse(&printed)
        .unwrap_or_else(|e| panic!("a printed manifest parses: {e}\n{printed}"));
    assert_eq!(
        serde_json::to_value(&back).ok(),
        serde_json::to_value(&m).ok(),
        "manifest round trip"
    );
}

/// Small valid inputs of target `name`, generated (no data needed).
pub fn seeds(name: &str) -> Vec<Vec<u8>> {
    let png = |w: u32, h: u32| {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let d: Vec<u16> = (0..w * h).map(|i| 400 + (i * 37 % 3000) as u16).collect();
        depth_io::write_depth_png(&p, w, h, &d).unwrap();
        std::fs::read(p).unwrap()
    };
    let mask = |w: u32, h: u32| {
        let mut b = Vec::new();
        image::GrayImage::from_fn(w, h, |x, _| image::Luma([if x % 2 == 0 { 255 } else { 0 }]))
            .write_to(&mut std::io::Cursor::new(&mut b), image::ImageFormat::Png)
            .unwrap();
        b
    };
    let pgm16 = {
        let mut b = b"P5\n4 3\n65535\n".to_vec();
        for v in [600u16, 2047, 1000, 0, 1, 5, 900, 700, 800, 1050, 65535, 3] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    };
    let mat = depthflow_synth::mat::write_bboxes(&[
        vec![depthflow_synth::mat::MatBox {
            category: "soda_can".into(),
            instance: 6.0,
            top: 3.0,
            bottom: 9.0,
            left: 2.0,
            right: 7.0,
        }],
        vec![],
    ]);
    match name {
        "depth_png" => vec![png(8, 6), png(64, 48), mask(8, 6)],
        "pgm" => vec![pgm16, b"P5 2 2 255\n\x01\x02\x03\x04".to_vec()],
        "readers" => vec![
            join_parts(0, &[&png(8, 6), &pgm16]),
            join_parts(1, &[b"1.5 depth/1.png\n", &png(8, 6)]),
            join_parts(2, &[&png(8, 6), &mask(8, 6), b"100,200"]),
            join_parts(3, &[&png(16, 12), &mat]),
        ],
        "mat" => vec![mat],
        "mcap" => vec![mcap_seed()],
        "model" => Vec::new(),
        "contract" => contract_seeds(),
        "source_spec" => [
            "synthetic:7?frames=10&classes=apple,ball&objects=1-3&distance=0.6-1.2",
            "tum:data/fr1?label=mug&instance=mug_2&video=3",
            "images:d?scale=0.0001&fx=500&fy=500&cx=319.5&cy=239.5",
            "mcap:run.mcap?topic=/camera/depth/image_raw",
            "washington-object:root?classes=apple,bowl",
        ]
        .iter()
        .map(|s| s.as_bytes().to_vec())
        .collect(),
        "manifest" => vec![
            include_bytes!("../../deploy/pipelines/default.toml").to_vec(),
            include_bytes!("../../deploy/pipelines/replicas.toml").to_vec(),
            include_bytes!("../../deploy/pipelines/live.toml").to_vec(),
        ],
        other => panic!("no fuzz target `{other}`"),
    }
}

/// A recording of two 8x6 depth frames and camera info, as `depthflow record` writes it.
fn mcap_seed() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.mcap");
    let mut w = depthflow_bag::BagWriter::create(&p).unwrap();
    let d: Vec<u16> = (0..48).map(|i| 500 + i * 10).collect();
    for i in 0..2u64 {
        w.write_camera_info(
            "/cam/depth/camera_info",
            i,
            "cam",
            8,
            6,
            Intrinsics::WASHINGTON,
        )
        .unwrap();
        w.write_depth("/cam/depth/image_raw", i, "cam", 8, 6, 0.001, &d)
            .unwrap();
    }
    w.finish().unwrap();
    std::fs::read(p).unwrap()
}

fn raw<T: Copy>(v: &T) -> Vec<u8> {
    // SAFETY: reading the bytes of a repr(C) POD value.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
        .to_vec()
}

fn raw_slice<T: Copy>(v: &[T]) -> Vec<u8> {
    v.iter().flat_map(|x| raw(x)).collect()
}

/// One valid sample of each edge type (and a stats sample).
fn contract_seeds() -> Vec<Vec<u8>> {
    let mut frame = FrameHeader {
        width: 4,
        height: 3,
        ..Default::default()
    };
    frame.set_intrinsics(Intrinsics::WASHINGTON);
    frame.set_stem("seed");
    let mut out = Vec::new();
    let mut push = |kind: u8, head: Vec<u8>, payload: Vec<u8>| {
        let mut b = vec![kind];
        b.extend(head);
        b.extend(payload);
        out.push(b);
    };
    push(0, raw(&frame), raw_slice(&[900u16; 12]));
    let mut sh = SegmentsHeader {
        frame,
        ..Default::default()
    };
    let rec = depthflow_contract::SegmentRecord {
        kind: depthflow_contract::SEGMENT_OBJECT,
        pixel_count: 2,
        bbox: depthflow_contract::PixelBox {
            x0: 0,
            y0: 0,
            x1: 2,
            y1: 1,
        },
        ..Default::default()
    };
    sh.set_segments(&[rec]);
    push(
        1,
        raw(&sh),
        raw_slice(&[1u16, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]),
    );
    let mut vh = VectorsHeader {
        frame,
        ..Default::default()
    };
    let fam = depthflow_contract::FamilyRange {
        family: 1,
        start: 0,
        len: 2,
    };
    vh.set_records(&[Default::default()], 3, &[fam]);
    push(2, raw(&vh), raw_slice(&[0.5f32, 1.0, -2.0]));
    let dh = DetectionsHeader {
        frame,
        count: 1,
        reserved: 0,
    };
    let mut det = Detection::default();
    det.set_class_name("apple");
    push(4, raw(&dh), raw(&det));
    let gh = GroundTruthHeader {
        frame,
        ..Default::default()
    };
    push(5, [vec![0u8], raw(&gh)].concat(), raw_slice(&[0u16; 12]));
    let mut st = StageStats::default();
    st.set_name("seed");
    push(5, vec![1u8], raw(&st));
    out
}

/// Writes the generated seeds of every target under `root/<target>/`, and, when `data` is
/// given (the `DEPTHFLOW_DATA` folder), real files of the formats each target reads: depth
/// PNGs and masks, PGMs, `desk_1.mat`. A `model` file, if given, seeds the model target.
pub fn write_seeds(root: &Path, data: Option<&Path>, model: Option<&Path>) -> std::io::Result<()> {
    for t in TARGETS {
        let dir = root.join(t);
        std::fs::create_dir_all(&dir)?;
        for (i, s) in seeds(t).iter().enumerate() {
            std::fs::write(dir.join(format!("gen_{i}")), s)?;
        }
    }
    if let Some(m) = model {
        std::fs::copy(m, root.join("model/trained.dfm"))?;
    }
    let Some(data) = data else {
        return Ok(());
    };
    let copy = |target: &str, rel: &str, name: &str| -> std::io::Result<()> {
        let src = data.join(rel);
        if src.is_file() {
            std::fs::copy(&src, root.join(target).join(name))?;
        }
        Ok(())
    };
    copy(
        "depth_png",
        "washington-scenes/desk/desk_1/desk_1_1_depth.png",
        "desk_1_1",
    )?;
    copy("depth_png", "tum-fr1-desk/1_depth.png", "tum_1")?;
    copy(
        "depth_png",
        "washington-scenes-v2/00620-depth.png",
        "v2_00620",
    )?;
    copy(
        "depth_png",
        "washington-object/apple/apple_1/apple_1_1_1_depthcrop.png",
        "apple_crop",
    )?;
    copy(
        "depth_png",
        "washington-object/apple/apple_1/apple_1_1_1_maskcrop.png",
        "apple_mask",
    )?;
    copy("pgm", "kinect-room/depth/1.pgm", "kinect_1")?;
    copy(
        "pgm",
        "open3d-testdata/other_formats/NYU_depth.pgm",
        "nyu_raw",
    )?;
    copy("mat", "washington-scenes/desk/desk_1.mat", "desk_1")?;
    // real files laid out for the readers
    let read = |rel: &str| std::fs::read(data.join(rel)).ok();
    let mut n = 0;
    let mut put = |bytes: Vec<u8>| -> std::io::Result<()> {
        n += 1;
        std::fs::write(root.join("readers").join(format!("real_{n}")), bytes)
    };
    if let (Some(d), Some(m)) = (
        read("washington-scenes/desk/desk_1/desk_1_1_depth.png"),
        read("washington-scenes/desk/desk_1.mat"),
    ) {
        put(join_parts(3, &[&d, &m]))?;
        put(join_parts(0, &[&d, b""]))?;
        put(join_parts(1, &[b"1.0 depth/1.png\n", &d]))?;
    }
    let crop = "washington-object/apple/apple_1/apple_1_1_1";
    if let (Some(d), Some(m), Some(l)) = (
        read(&format!("{crop}_depthcrop.png")),
        read(&format!("{crop}_maskcrop.png")),
        read(&format!("{crop}_loc.txt")),
    ) {
        put(join_parts(2, &[&d, &m, &l]))?;
    }
    if let Some(p) = read("kinect-room/depth/1.pgm") {
        put(join_parts(0, &[b"", &p]))?;
    }
    Ok(())
}
