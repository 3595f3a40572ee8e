//! Segmentation of a real multi-object scene (RGB-D Scenes v1 `desk_1`, `DEPTHFLOW_DATA`)
//! against its labelled boxes, with the library code and the default manifest's
//! configurations of the preprocess and segment stages.

use depthflow_contract::{PixelBox, SEGMENT_OBJECT};
use depthflow_ingest::SourceOptions;
use depthflow_preprocess::{PreprocessConfig, Preprocessor};
use depthflow_runtime::StageArgs;
use depthflow_runtime::manifest::Manifest;
use depthflow_segment::{SegmentConfig, Segmenter};
use std::collections::BTreeMap;

/// A stage's configuration in the default manifest, as the graph and `depthflow eval` use it.
fn stage_config<T: serde::de::DeserializeOwned>(stage: &str) -> T {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/pipelines/default.toml");
    let m = Manifest::load(&path).unwrap();
    let table = m
        .stages
        .iter()
        .find(|s| s.name == stage)
        .map(|s| s.config.clone())
        .unwrap_or_default();
    StageArgs {
        config: table.to_string(),
        ..Default::default()
    }
    .stage_config()
    .unwrap()
}

#[test]
fn desk_1_objects_are_found_whole() {
    let Some(dir) = depthflow_contract::data_or_skip("washington-scenes") else {
        return;
    };
    let spec = format!("washington-scenes:{}", dir.display());
    let mut src = depthflow_ingest::open(&spec, &SourceOptions::default()).unwrap();
    let mut pre = Preprocessor::new(stage_config::<PreprocessConfig>("preprocess"));
    let mut seg = Segmenter::new(stage_config::<SegmentConfig>("segment"));
    // Per class: labelled, found (box IoU >= 0.5), whole (box IoU >= 0.7).
    let mut per: BTreeMap<String, [u32; 3]> = BTreeMap::new();
    while let Some(frame) = src.next_frame() {
        let frame = frame.unwrap();
        let Some(truth) = &frame.truth else { continue };
        let (w, h) = (frame.header.width, frame.header.height);
        let mut clean = vec![0u16; frame.depth.len()];
        pre.process(w, h, &frame.depth, &mut clean).unwrap();
        let mut labels = vec![0u16; clean.len()];
        let segs = seg.segment(&frame.header, &clean, &mut labels).unwrap();
        let boxes: Vec<PixelBox> = segs
            .iter()
            .filter(|s| s.kind == SEGMENT_OBJECT)
            .map(|s| s.bbox)
            .collect();
        for o in &truth.objects {
            let best = boxes.iter().map(|b| b.iou(&o.bbox)).fold(0.0, f64::max);
            let c = per.entry(o.class_name.clone()).or_default();
            c[0] += 1;
            c[1] += (best >= 0.5) as u32;
            c[2] += (best >= 0.7) as u32;
        }
    }
    println!("desk_1 per class [labelled, found at 0.5, whole at 0.7]: {per:?}");
    let total: [u32; 3] = per
        .values()
        .fold([0; 3], |a, c| [0, 1, 2].map(|k| a[k] + c[k]));
    assert!(total[0] >= 90, "{} labelled objects", total[0]);
    // 89 of 92 on 2026-12-18 (87 before boxes crossed the sensor's blind border, 84
    // before caps kept their brims). The 3 left are slivers the left edge cuts (frames 3,
    // 25 and 65: 41-52 pixels wide in colour; best box IoU 0, 0.24 and 0.08).
    assert!(
        total[1] as f64 >= 0.95 * total[0] as f64,
        "found {} of {}",
        total[1],
        total[0]
    );
    // A mug seen from above comes out as body, the inside of its far wall and its handle;
    // merging the fragments made 30 of 37 boxes whole (25 before); 33 with boxes carried
    // across the blind border.
    let mug = per.get("coffee_mug").copied().unwrap_or_default();
    assert!(mug[2] >= 31, "coffee mugs whole: {mug:?}");
    // A cap's brim lies flat, 4 cm above the table, and was kept as a plane (a desk's
    // second, slightly tilted plane passes through it): 18 of 21 caps whole (15 before).
    let cap = per.get("cap").copied().unwrap_or_default();
    assert!(cap[2] >= 17, "caps whole: {cap:?}");
}
