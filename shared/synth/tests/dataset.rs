use depthflow_synth::mat::{MatValue, read_bboxes, read_variable};
use depthflow_synth::*;
use std::path::Path;

fn small() -> SceneConfig {
    SceneConfig {
        width: 320,
        height: 240,
        ..SceneConfig::default()
    }
}

fn tree(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn png_info(p: &Path) -> (u32, u32, png::BitDepth, png::ColorType) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
    let r = dec.read_info().unwrap();
    let i = r.info();
    (i.width, i.height, i.bit_depth, i.color_type)
}

#[test]
fn scenes_layout_round_trip_and_is_deterministic() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let cfg = small();
    let frames = 53; // two scene folders: 50 + 3
    let sa = write_dataset(4, frames, a.path(), Layout::WashingtonScenes, &cfg).unwrap();
    let sb = write_dataset(4, frames, b.path(), Layout::WashingtonScenes, &cfg).unwrap();
    assert_eq!(sa, sb);
    let ta = tree(a.path());
    assert_eq!(
        ta,
        tree(b.path()),
        "same seed must give byte-identical trees"
    );
    assert_eq!(ta.len(), frames + 2 + 1);
    let c = tempfile::tempdir().unwrap();
    write_dataset(5, 3, c.path(), Layout::WashingtonScenes, &cfg).unwrap();
    assert_ne!(
        std::fs::read(c.path().join("synthetic_5_1/synthetic_5_1_1_depth.png")).unwrap(),
        ta.iter()
            .find(|t| t.0.ends_with("synthetic_4_1_1_depth.png"))
            .unwrap()
            .1
    );

    for (s, n) in [(1usize, 50usize), (2, 3)] {
        let scene = format!("synthetic_4_{s}");
        let boxes =
            read_bboxes(&std::fs::read(a.path().join(format!("{scene}.mat"))).unwrap()).unwrap();
        assert_eq!(boxes.len(), n);
        for (j, fb) in boxes.iter().enumerate() {
            let index = (s - 1) * 50 + j;
            let f = render(4, index as u64, &cfg);
            let p = a
                .path()
                .join(format!("{scene}/{scene}_{}_depth.png", j + 1));
            let img = image::open(&p).unwrap().into_luma16();
            assert_eq!(img.dimensions(), (320, 240));
            assert_eq!(img.as_raw(), &f.depth);
            assert_eq!(fb.len(), f.objects.len());
            for (b, o) in fb.iter().zip(&f.objects) {
                assert_eq!(b.category, o.class_name);
                assert_eq!(b.instance, o.instance as f64);
                assert_eq!(
                    (b.top, b.bottom, b.left, b.right),
                    (
                        o.bbox.y0 as f64 + 1.0,
                        o.bbox.y1 as f64,
                        o.bbox.x0 as f64 + 1.0,
                        o.bbox.x1 as f64
                    )
                );
            }
        }
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.path().join("boxes.json")).unwrap()).unwrap();
    assert_eq!(json["scenes"].as_array().unwrap().len(), 2);
    assert_eq!(json["scenes"][1]["frames"].as_array().unwrap().len(), 3);
    println!(
        "scenes layout: {} files, {} boxes",
        sa.files.len(),
        sa.objects
    );
}

#[test]
fn object_layout_round_trip_and_is_deterministic() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let cfg = small();
    let sa = write_dataset(8, 6, a.path(), Layout::WashingtonObject, &cfg).unwrap();
    write_dataset(8, 6, b.path(), Layout::WashingtonObject, &cfg).unwrap();
    assert_eq!(tree(a.path()), tree(b.path()));
    let total: usize = (0..6).map(|i| render(8, i, &cfg).objects.len()).sum();
    assert_eq!(sa.objects, total);
    assert_eq!(sa.files.len(), 3 * total);
    for rel in sa
        .files
        .iter()
        .filter(|p| p.to_string_lossy().ends_with("_depthcrop.png"))
    {
        let p = a.path().join(rel);
        let stem = p
            .to_string_lossy()
            .trim_end_matches("_depthcrop.png")
            .to_string();
        let depth = image::open(&p).unwrap().into_luma16();
        let mask_path = format!("{stem}_maskcrop.png");
        let (mw, mh, bd, ct) = png_info(Path::new(&mask_path));
        assert_eq!((mw, mh), depth.dimensions());
        assert_eq!((bd, ct), (png::BitDepth::One, png::ColorType::Grayscale));
        let mask = image::open(&mask_path).unwrap().into_luma8();
        let loc = std::fs::read_to_string(format!("{stem}_loc.txt")).unwrap();
        let (c, r) = loc.trim_end().split_once(',').unwrap();
        let (col, row): (u32, u32) = (c.parse().unwrap(), r.parse().unwrap());
        assert!(loc.ends_with('\n') && col >= 1 && row >= 1);
        assert!(mask.pixels().any(|p| p.0[0] > 0));
        // every mask pixel is part of a depth crop of the right size inside the frame
        assert!(col - 1 + depth.width() <= 320 && row - 1 + depth.height() <= 240);
        // name pattern <category>_<instance>_<video>_<frame>
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let parts: Vec<&str> = name
            .trim_end_matches("_depthcrop.png")
            .rsplitn(4, '_')
            .collect();
        assert_eq!(parts.len(), 4);
        assert!(class_id(parts[3]).is_some(), "{name}");
        assert!(["1", "2", "4", "5"].contains(&parts[1]), "{name}");
    }
    // compare crop content with the rendered frame for the first frame's first object
    let f = render(8, 0, &cfg);
    let o = &f.objects[0];
    let dir = a
        .path()
        .join(&o.class_name)
        .join(format!("{}_1", o.class_name));
    let stem = format!("{}_1_{}_1", o.class_name, f.camera.video);
    let loc = std::fs::read_to_string(dir.join(format!("{stem}_loc.txt"))).unwrap();
    let x0 = o.bbox.x0.saturating_sub(10);
    let y0 = o.bbox.y0.saturating_sub(10);
    assert_eq!(loc, format!("{},{}\n", x0 + 1, y0 + 1));
    let d = image::open(dir.join(format!("{stem}_depthcrop.png")))
        .unwrap()
        .into_luma16();
    let m = image::open(dir.join(format!("{stem}_maskcrop.png")))
        .unwrap()
        .into_luma8();
    for y in 0..d.height() {
        for x in 0..d.width() {
            let j = ((y0 + y) * 320 + x0 + x) as usize;
            assert_eq!(d.get_pixel(x, y).0[0], f.depth[j]);
            assert_eq!(m.get_pixel(x, y).0[0] > 0, f.instance[j] == o.instance);
        }
    }
}

#[test]
fn real_files_match_the_formats_written() {
    let Some(obj) = depthflow_contract::data_or_skip("washington-object/apple/apple_1") else {
        return;
    };
    let (_, _, bd, ct) = png_info(&obj.join("apple_1_1_100_maskcrop.png"));
    assert_eq!((bd, ct), (png::BitDepth::One, png::ColorType::Grayscale));
    let (_, _, bd, ct) = png_info(&obj.join("apple_1_1_100_depthcrop.png"));
    assert_eq!(
        (bd, ct),
        (png::BitDepth::Sixteen, png::ColorType::Grayscale)
    );
    let loc = std::fs::read_to_string(obj.join("apple_1_1_100_loc.txt")).unwrap();
    assert!(loc.ends_with('\n') && loc.trim_end().split(',').count() == 2);

    let Some(mat) = depthflow_contract::data_or_skip("washington-scenes/desk/desk_1.mat") else {
        return;
    };
    // The real file is one miCOMPRESSED element; inflate it and parse with the same reader.
    let bytes = std::fs::read(mat).unwrap();
    let n = u32::from_le_bytes(bytes[132..136].try_into().unwrap()) as usize;
    let mut inflated = Vec::new();
    use std::io::Read;
    flate2::read::ZlibDecoder::new(&bytes[136..136 + n])
        .read_to_end(&mut inflated)
        .unwrap();
    let mut file = bytes[..128].to_vec();
    file.extend_from_slice(&inflated);
    let boxes = read_bboxes(&file).unwrap();
    assert_eq!(boxes.len(), 98);
    let cats: std::collections::BTreeSet<String> = boxes
        .iter()
        .flatten()
        .map(|b| format!("{}_{}", b.category, b.instance))
        .collect();
    println!(
        "real desk_1.mat: {} frames, objects {cats:?}, frame 1: {:?}",
        boxes.len(),
        boxes[0]
    );
    assert!(cats.contains("soda_can_6") && cats.contains("coffee_mug_5") && cats.contains("cap_4"));
    // Same structure as ours: a cell of structs with the same field names.
    let MatValue::Cell(c) = read_variable(&file, "bboxes").unwrap() else {
        panic!()
    };
    // frames without objects are empty arrays, the others structs
    assert_eq!(c[0], MatValue::Num(vec![]));
    let fields = c
        .iter()
        .find_map(|v| match v {
            MatValue::Struct { fields, .. } => Some(fields.clone()),
            _ => None,
        })
        .unwrap();
    let b = depthflow_synth::mat::MatBox {
        category: "cap".into(),
        instance: 4.0,
        top: 1.0,
        bottom: 2.0,
        left: 3.0,
        right: 4.0,
    };
    let ours = depthflow_synth::mat::write_bboxes(&[vec![], vec![b]]);
    let MatValue::Cell(oc) = read_variable(&ours, "bboxes").unwrap() else {
        panic!()
    };
    assert_eq!(oc[0], MatValue::Num(vec![]));
    let MatValue::Struct { fields: of, .. } = &oc[1] else {
        panic!()
    };
    assert_eq!(&fields, of);
}
