//! The live graph (`depthflow up --out`) and the offline commands (`depthflow process --out`)
//! run the same library code: their files must be identical, stage by stage.

mod common;

use common::*;
use std::collections::BTreeMap;
use std::path::Path;

fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    for e in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let e = e.unwrap();
        m.insert(
            e.file_name().to_string_lossy().into_owned(),
            std::fs::read(e.path()).unwrap(),
        );
    }
    m
}

fn assert_same(a: &Path, b: &Path, min_files: usize) {
    let (ta, tb) = (tree(a), tree(b));
    assert!(
        ta.len() >= min_files,
        "{} has {} files",
        a.display(),
        ta.len()
    );
    assert_eq!(
        ta.keys().collect::<Vec<_>>(),
        tb.keys().collect::<Vec<_>>(),
        "same file names"
    );
    for (k, v) in &ta {
        assert!(v == &tb[k], "{k} differs between live and offline");
    }
}

fn live_and_offline(
    tag: &str,
    spec: &str,
    until: &str,
    frames: &str,
    model: Option<&Path>,
) -> (tempfile::TempDir, usize) {
    let tmp = tempfile::tempdir().unwrap();
    let live = tmp.path().join("live");
    let offline = tmp.path().join("offline");
    let prefix = unique_prefix(tag);
    let mut up = vec![
        "up",
        "--source",
        spec,
        "--until",
        until,
        "--frames",
        frames,
        "--qos",
        "lossless",
        "--prefix",
        &prefix,
        "--out",
        live.to_str().unwrap(),
    ];
    let mut pr = vec![
        "process",
        "--source",
        spec,
        "--until",
        until,
        "--frames",
        frames,
        "--out",
        offline.to_str().unwrap(),
    ];
    let m;
    if let Some(p) = model {
        m = p.to_str().unwrap().to_string();
        up.extend(["--model", &m]);
        pr.extend(["--model", &m]);
    }
    run_ok(depthflow(&up));
    run_ok(depthflow(&pr));
    let n: usize = frames.parse().unwrap();
    assert_same(&live, &offline, n);
    (tmp, n)
}

#[test]
fn segment_outputs_are_identical_live_and_offline() {
    live_and_offline("seg", "synthetic:21?frames=6", "segment", "6", None);
}

#[test]
fn full_graph_detections_are_identical_live_and_offline() {
    let (_t, _) = live_and_offline(
        "full",
        "synthetic:22?frames=5",
        "classify",
        "5",
        Some(shared_model()),
    );
}

#[test]
fn python_client_reads_detections_through_official_iceoryx2() {
    let what = "the iceoryx2 package (pip install iceoryx2==0.10.0)";
    if !python_with(&["iceoryx2"], what) {
        return;
    }
    let prefix = unique_prefix("py");
    let m = shared_model().to_str().unwrap().to_string();
    let mut up = depthflow(&[
        "up",
        "--source",
        "synthetic:23?frames=20",
        "--loop",
        "--rate",
        "5",
        "--frames",
        "60",
        "--prefix",
        &prefix,
        "--model",
        &m,
    ])
    .spawn()
    .unwrap();
    let script =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/python/subscribe_detections.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .args(["--prefix", &prefix, "--count", "5", "--timeout", "120"])
        .output()
        .unwrap();
    // SAFETY: signalling our own child.
    unsafe { libc::kill(up.id() as i32, libc::SIGTERM) };
    let status = wait_timeout(&mut up, std::time::Duration::from_secs(30));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python client failed: {}\n{text}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let frames = text.lines().filter(|l| l.starts_with("frame ")).count();
    assert_eq!(frames, 5, "{text}");
    assert!(text.contains("latency"), "{text}");
    assert!(
        status.is_some_and(|s| s.success()),
        "up did not stop cleanly"
    );
}

/// Synthetic scenes written in the RGB-D Scenes v1 layout (`<scene>.mat` beside the
/// `<scene>/` folder, as the real dataset has it) and read back through the sequence folder
/// score exactly as the synthetic source does; without the `.mat` the scene eval is an
/// error that names the dataset, not a score over nothing.
#[test]
fn scenes_layout_eval_equals_synthetic_eval() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("scenes");
    run_ok(depthflow(&[
        "dataset",
        "synth",
        "--seed",
        "3",
        "--frames",
        "8",
        "--layout",
        "washington-scenes",
        "--out",
        data.to_str().unwrap(),
    ]));
    let m = shared_model().to_str().unwrap();
    let eval = |spec: &str, dir: &str| {
        let report = tmp.path().join(dir);
        depthflow(&[
            "eval",
            "--model",
            m,
            "--dataset",
            spec,
            "--report",
            report.to_str().unwrap(),
        ])
        .output()
        .unwrap()
    };
    let seq = data.join("synthetic_3_1");
    let a = eval(&format!("washington-scenes:{}", seq.display()), "a");
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let b = eval("synthetic:3?frames=8", "b");
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    let (ra, rb) = (
        read_json(&tmp.path().join("a/report.json")),
        read_json(&tmp.path().join("b/report.json")),
    );
    let objects = |r: &serde_json::Value| {
        let mut o = r["scene_objects"].clone();
        o.as_object_mut().unwrap().remove("seconds");
        o
    };
    println!("scene objects: {}", objects(&ra));
    assert_eq!(objects(&ra), objects(&rb));
    assert_eq!(ra["scene_named_as"], rb["scene_named_as"]);
    assert!(ra["scene_objects"]["known"].as_u64().unwrap() > 10);
    assert!(ra["found"].as_f64().unwrap() >= 0.8, "{}", ra["found"]);
    // Every stage is timed: the scene pass over the frames the graph ran (which also
    // classifies a Scenes dataset's labelled objects), and the classification of the
    // objects read through their masks (the synthetic spec; no segment stage there).
    assert_eq!(ra["scene_timings"]["frames"], ra["scene_objects"]["frames"]);
    let stages = pipeline_stages();
    for stage in stages {
        let scene = ra["scene_timings"]["seconds"][stage]
            .as_f64()
            .unwrap_or(0.0);
        assert!(scene > 0.0, "{stage}: {ra:#}");
        let objects = rb["timings"][format!("{stage}_s")].as_f64().unwrap_or(0.0);
        assert!(objects > 0.0 || stage == "segment", "{stage}: {rb:#}");
    }
    // Classified: every labelled object whose best segment matches its box; found ones too.
    let (sampled, found) = (
        ra["samples"].as_u64(),
        ra["scene_objects"]["found"].as_u64(),
    );
    assert!(sampled >= found && found > Some(10), "{ra:#}");

    std::fs::remove_file(data.join("synthetic_3_1.mat")).unwrap();
    let c = eval(&format!("washington-scenes:{}", seq.display()), "c");
    let err = String::from_utf8_lossy(&c.stderr);
    assert!(!c.status.success());
    assert!(
        err.contains("synthetic_3_1") && err.contains("none of its 8 frames has a labelled object"),
        "{err}"
    );

    // A spec's scenes (here objects standing close) are written as the source renders them.
    let close = tmp.path().join("close");
    let spec = "synthetic:4?frames=6&close=0.01";
    run_ok(depthflow(&[
        "dataset",
        "synth",
        "--source",
        spec,
        "--layout",
        "washington-scenes",
        "--out",
        close.to_str().unwrap(),
    ]));
    let d = eval(
        &format!(
            "washington-scenes:{}",
            close.join("synthetic_4_1").display()
        ),
        "d",
    );
    assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stderr));
    let e = eval(spec, "e");
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let (rd, re) = (
        read_json(&tmp.path().join("d/report.json")),
        read_json(&tmp.path().join("e/report.json")),
    );
    assert_eq!(objects(&rd), objects(&re));
    assert!(rd["scene_objects"]["known"].as_u64().unwrap() > 10);
}

type FileModel = depthflow_classify::Model<
    depthflow_descriptor::DescriptorModel,
    depthflow_reduce::LandmarkIsomap,
    depthflow_classify::Classifier,
>;

fn size_gate(path: &Path) -> depthflow_classify::SizeGate {
    let m = FileModel::load(path).unwrap();
    match m.classifier {
        depthflow_classify::Classifier::Gated(g) => g.sizes.expect("size ranges"),
        other => panic!("not gated: {:?}", other.kind()),
    }
}

/// Trained on synthetic scenes, every class has a size range; trained on the same renderer's
/// objects read as a real dataset (the Washington crop layout: one or two physical objects per
/// class, as far as `train` knows), every range is open.
#[test]
fn size_ranges_only_for_classes_with_synthetic_objects() {
    let g = size_gate(shared_model());
    assert_eq!(g.dims.len(), 4, "three extents and the area's root");
    let open = |r: &[f32; 2]| *r == [0.0, f32::MAX];
    assert!(
        g.ranges
            .iter()
            .all(|r| !open(r) && r[0] > 0.0 && r[0] < r[1]),
        "{:?}",
        g.ranges
    );
    let tmp = tempfile::tempdir().unwrap();
    let crops = tmp.path().join("crops");
    run_ok(depthflow(&[
        "dataset",
        "synth",
        "--seed",
        "5",
        "--frames",
        "30",
        "--layout",
        "washington-object",
        "--out",
        crops.to_str().unwrap(),
    ]));
    let m = tmp.path().join("crops.dfm");
    run_ok(depthflow(&[
        "train",
        "--dataset",
        &format!("washington-object:{}", crops.display()),
        "--out",
        m.to_str().unwrap(),
    ]));
    let g = size_gate(&m);
    assert!(g.ranges.iter().all(open), "{:?}", g.ranges);
}

/// Every shipped manifest runs the default graph's stage settings (a manifest that says
/// nothing gets the library defaults, which are the default graph's): the same detections,
/// byte for byte, offline on each, and live on `live.toml` (lossless here, so every frame
/// is compared; the sensor's latest-wins edges only drop frames, they change none). A
/// manifest that swaps a stage for another program (`python-preprocess.toml`) cannot run
/// offline (the offline commands run the library's stages): it is run live, when its
/// program can run here.
#[test]
fn shipped_manifests_give_the_default_graphs_detections() {
    let pipelines = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/pipelines");
    let tmp = tempfile::tempdir().unwrap();
    let m = shared_model().to_str().unwrap().to_string();
    let spec = "synthetic:24?frames=5";
    let offline = |manifest: &Path, out: &Path| {
        run_ok(depthflow(&[
            "process",
            "--source",
            spec,
            "--manifest",
            manifest.to_str().unwrap(),
            "--model",
            &m,
            "--out",
            out.to_str().unwrap(),
        ]));
    };
    let reference = tmp.path().join("default");
    offline(&pipelines.join("default.toml"), &reference);
    let mut manifests: Vec<_> = std::fs::read_dir(&pipelines)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    manifests.sort();
    assert!(manifests.len() >= 3, "{manifests:?}");
    let live = |manifest: &Path, out: &Path| {
        let prefix = unique_prefix("livetoml");
        run_ok(depthflow(&[
            "up",
            manifest.to_str().unwrap(),
            "--source",
            spec,
            "--frames",
            "5",
            "--qos",
            "lossless",
            "--prefix",
            &prefix,
            "--model",
            &m,
            "--out",
            out.to_str().unwrap(),
        ]));
    };
    let python = std::process::Command::new("python3")
        .args(["-c", "import iceoryx2"])
        .status()
        .is_ok_and(|s| s.success());
    for p in &manifests {
        let out = tmp.path().join(p.file_stem().unwrap());
        if out == reference {
            continue;
        }
        let swapped = depthflow_runtime::manifest::Manifest::load(p)
            .unwrap()
            .stages
            .iter()
            .any(|s| s.command.is_some());
        if !swapped {
            offline(p, &out);
        } else if python {
            live(p, &out);
        } else {
            println!("{}: skipped (python3 with iceoryx2 not found)", p.display());
            continue;
        }
        assert_same(&reference, &out, 5);
    }
    let out = tmp.path().join("live-up");
    live(&pipelines.join("live.toml"), &out);
    assert_same(&reference, &out, 5);
}
