//! The offline commands and `demo`.

use crate::launch::{self, UpOptions};
use crate::learn::{self, MaskMode, Sample, Timings, TrainConfig};
use crate::pipeline::DepthflowModel;
use crate::pipeline::{Offline, best_match, frame_header, write_outputs};
use anyhow::{Context, anyhow, bail};
use depthflow_classify::{ClassifierKind, TrainingInfo};
use depthflow_contract::StageId;
use depthflow_descriptor::{DescriptorModel, Extractor};
use std::path::{Path, PathBuf};
use std::time::Instant;

fn classifier_kind(name: &str) -> anyhow::Result<ClassifierKind> {
    match name {
        "ksp" => Ok(ClassifierKind::Ksp),
        "svm" => Ok(ClassifierKind::Svm),
        "rf" => Ok(ClassifierKind::Rf),
        "mlp" => Ok(ClassifierKind::Mlp),
        o => bail!("unknown classifier `{o}` (ksp, svm, rf, mlp)"),
    }
}

fn train_config(path: Option<&Path>, classifier: &str) -> anyhow::Result<TrainConfig> {
    let mut cfg: TrainConfig = match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parse {}", p.display()))?
        }
        None => TrainConfig::default(),
    };
    cfg.classifier.kind = classifier_kind(classifier)?;
    Ok(cfg)
}

fn load_model(path: &Path) -> anyhow::Result<DepthflowModel> {
    DepthflowModel::load(path).with_context(|| format!("load model {}", path.display()))
}

pub fn process(
    source: &str,
    until: StageId,
    out: &Path,
    model: Option<PathBuf>,
    frames: Option<u64>,
    manifest: Option<PathBuf>,
) -> anyhow::Result<()> {
    let manifest = match manifest {
        Some(p) => depthflow_runtime::manifest::Manifest::load(&p)?,
        None => launch::default_manifest()?,
    };
    let model = model.map(|p| load_model(&p)).transpose()?;
    let mut offline = Offline::new(&manifest, model)?;
    std::fs::create_dir_all(out).with_context(|| format!("create {}", out.display()))?;
    let mut src = depthflow_ingest::open(source, &Default::default())?;
    let (mut seq, mut failed) = (0u64, 0u64);
    let t0 = Instant::now();
    while let Some(frame) = src.next_frame() {
        if frames.is_some_and(|n| seq >= n) {
            break;
        }
        let frame = match frame {
            Ok(f) => f,
            Err(depthflow_ingest::SourceError::Idle) => continue,
            Err(e) => {
                eprintln!("skipped: {e}");
                failed += 1;
                continue;
            }
        };
        let h = frame_header(&frame, seq);
        seq += 1;
        match offline.run(&h, &frame.depth, until) {
            Ok(o) => write_outputs(out, &h, until, &o)?,
            Err(e) => {
                eprintln!("frame {}: {e:#}", h.stem());
                failed += 1;
            }
        }
    }
    eprintln!(
        "{seq} frames through {} in {:.2} s, {failed} skipped; outputs in {}",
        until.name(),
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

pub fn features(
    datasets: &[String],
    model: Option<PathBuf>,
    out: &Path,
    mask: MaskMode,
    classes: Option<Vec<String>>,
) -> anyhow::Result<()> {
    let manifest = launch::default_manifest()?;
    let mut t = Timings::default();
    let given: Option<DescriptorModel> = model
        .map(|p| load_model(&p))
        .transpose()?
        .map(|m| m.descriptor);
    let dcfg = given.as_ref().map(|d| d.config.clone()).unwrap_or_default();
    let samples = learn::collect(
        datasets,
        classes.as_deref(),
        mask,
        &manifest,
        None,
        &dcfg,
        &mut t,
    )?;
    if samples.is_empty() {
        bail!("no labelled objects found in {datasets:?}");
    }
    let refs: Vec<&Sample> = samples.iter().collect();
    let dm: DescriptorModel = match given {
        Some(d) => d,
        None => {
            eprintln!("learning codebooks from the dataset (no --model)");
            learn::learn_descriptor(&TrainConfig::default(), &refs)?
        }
    };
    let ex = Extractor::new(dm)?;
    let x = learn::pool_all(&ex, &refs)?;
    let dim = ex.model().dim();
    // A class, instance or video name may hold a comma or a quote: the csv crate quotes it.
    let mut f = csv::Writer::from_path(out).with_context(|| format!("create {}", out.display()))?;
    let mut head: Vec<String> = ["category", "instance", "video", "frame", "segment"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    head.extend((0..dim).map(|i| format!("f{i}")));
    f.write_record(&head)?;
    for (s, row) in samples.iter().zip(x.chunks(dim.max(1))) {
        let mut rec = vec![
            s.class.clone(),
            s.instance.clone(),
            s.video.clone(),
            s.frame.clone(),
            s.segment.to_string(),
        ];
        rec.extend(row.iter().map(|v| v.to_string()));
        f.write_record(&rec)?;
    }
    f.flush()?;
    eprintln!(
        "{} rows of {dim} values to {} ({})",
        samples.len(),
        out.display(),
        t.summary()
    );
    Ok(())
}

fn filter_classes(samples: Vec<Sample>, classes: &Option<Vec<String>>) -> Vec<Sample> {
    match classes {
        Some(cs) => samples
            .into_iter()
            .filter(|s| cs.contains(&s.class) || s.class == learn::BACKGROUND)
            .collect(),
        None => samples,
    }
}

/// Trains and saves a model; returns it.
pub fn train_model(
    datasets: &[String],
    classes: Option<Vec<String>>,
    cfg: &TrainConfig,
    mask: MaskMode,
) -> anyhow::Result<DepthflowModel> {
    let manifest = launch::default_manifest()?;
    let t0 = Instant::now();
    let mut t = Timings::default();
    let (background, samples): (Vec<Sample>, Vec<Sample>) = filter_classes(
        learn::collect(
            datasets,
            classes.as_deref(),
            mask,
            &manifest,
            Some(&cfg.background),
            &cfg.descriptor,
            &mut t,
        )?,
        &classes,
    )
    .into_iter()
    .partition(|s| s.class == learn::BACKGROUND);
    let names = learn::class_names(&samples);
    if names.len() < 2 {
        bail!("need objects of at least two classes, found {names:?}");
    }
    let counts: Vec<u64> = names
        .iter()
        .map(|c| samples.iter().filter(|s| &s.class == c).count() as u64)
        .collect();
    eprintln!(
        "{} objects of {} classes in {:.1} s: {}; {} background segments",
        samples.len(),
        names.len(),
        t0.elapsed().as_secs_f64(),
        names
            .iter()
            .zip(&counts)
            .map(|(n, c)| format!("{n} {c}"))
            .collect::<Vec<_>>()
            .join(", "),
        background.len()
    );
    let refs: Vec<&Sample> = samples.iter().collect();
    let info = TrainingInfo {
        command: std::env::args().collect::<Vec<_>>().join(" "),
        config: toml::to_string(cfg).unwrap_or_default(),
        datasets: datasets.to_vec(),
        class_counts: counts,
        n_samples: samples.len() as u64,
        seed: cfg.seed,
        created_unix: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
        notes: vec![],
    };
    let bg: Vec<&Sample> = background.iter().collect();
    let model = learn::fit(cfg, &refs, &bg, &names, info, &mut t)?;
    eprintln!(
        "{}; novelty radius {:.3} (quantile {} of the distances from each training descriptor to the nearest one of another recording)",
        t.summary(),
        model.isomap.novelty_radius(),
        model.isomap.config().novelty_quantile
    );
    Ok(model)
}

pub fn train(
    datasets: &[String],
    classes: Option<Vec<String>>,
    out: &Path,
    classifier: &str,
    config: Option<PathBuf>,
    mask: MaskMode,
) -> anyhow::Result<()> {
    let cfg = train_config(config.as_deref(), classifier)?;
    let model = train_model(datasets, classes, &cfg, mask)?;
    model
        .save(out)
        .with_context(|| format!("save {}", out.display()))?;
    eprintln!(
        "model with classes {:?} saved to {}",
        model.class_names,
        out.display()
    );
    Ok(())
}

pub struct EvalArgs {
    pub datasets: Vec<String>,
    pub model: Option<PathBuf>,
    pub folds: Option<usize>,
    pub leave_instance_out: bool,
    pub leave_video_out: bool,
    pub classifier: String,
    pub classes: Option<Vec<String>>,
    pub sweep: Vec<String>,
    pub config: Option<PathBuf>,
    pub mask: MaskMode,
    pub report: PathBuf,
}

fn accuracy_of(truth: &[usize], preds: &[i32]) -> f64 {
    depthflow_classify::accuracy(truth, preds)
}

/// `report.json`: the scene part with `--model` on whole scenes, the classification part
/// (with its time per step) when objects were classified, the protocol and result of a
/// cross-validation or sweep.
#[derive(Default, serde::Serialize)]
struct EvalReport {
    #[serde(flatten)]
    scene: Option<depthflow_score::SceneEval>,
    #[serde(skip_serializing_if = "Option::is_none")]
    scene_timings: Option<serde_json::Value>,
    #[serde(flatten)]
    classification: Option<depthflow_score::Classification>,
    #[serde(skip_serializing_if = "Option::is_none")]
    timings: Option<Timings>,
    #[serde(skip_serializing_if = "Option::is_none")]
    protocol: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    not_evaluable: Option<std::collections::BTreeMap<String, usize>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sweep: Option<Vec<SweepCell>>,
    wall_s: f64,
}

pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.report).with_context(|| format!("create {}", a.report.display()))?;
    let cfg = train_config(a.config.as_deref(), &a.classifier)?;
    let manifest = launch::default_manifest()?;
    let mut report = EvalReport::default();
    let t0 = Instant::now();

    // A bad model file stops the run before the datasets are read.
    let model = a.model.as_deref().map(load_model).transpose()?;
    let scenes = a.datasets.iter().any(|d| is_scene_spec(d));
    let mut scene_objects = Vec::new();
    if let Some(model) = &model
        && scenes
    {
        let run = scene_eval(
            model,
            &a.datasets,
            a.classes.as_deref(),
            &manifest,
            &a.report,
        )?;
        report.scene = Some(run.report);
        report.scene_timings = Some(run.timings);
        scene_objects = run.sampled;
    }
    // The labelled objects (masks or matched segments), for their classification. The scene
    // pass has already classified those of `washington-scenes:` datasets.
    let to_collect: Vec<String> = a
        .datasets
        .iter()
        .filter(|d| model.is_none() || !d.starts_with(SCENES_V1))
        .cloned()
        .collect();
    let mut t = Timings::default();
    let samples = filter_classes(
        learn::collect(
            &to_collect,
            a.classes.as_deref(),
            a.mask,
            &manifest,
            None,
            // A given model's patch features; without one, those the folds are trained with.
            model
                .as_ref()
                .map_or(&cfg.descriptor, |m| &m.descriptor.config),
            &mut t,
        )?,
        &a.classes,
    );
    if let Some(model) = &model {
        let known: Vec<&Sample> = samples
            .iter()
            .filter(|s| model.class_names.contains(&s.class))
            .collect();
        let class_of = |c: &str| model.class_names.iter().position(|n| n == c);
        let scene_known: Vec<(usize, depthflow_classify::Decision)> = scene_objects
            .iter()
            .filter_map(|(class, d)| Some((class_of(class)?, *d)))
            .collect();
        if !known.is_empty() || !scene_known.is_empty() {
            let score_min = Offline::new(&manifest, Some(model.clone()))?.score_min;
            let mut decided = learn::predict(model, &known, score_min, &mut t)?;
            let mut truth: Vec<usize> = known
                .iter()
                .map(|s| class_of(&s.class).unwrap_or(0))
                .collect();
            truth.extend(scene_known.iter().map(|&(c, _)| c));
            decided.extend(scene_known.iter().map(|&(_, d)| d));
            let preds: Vec<i32> = decided.iter().map(|d| d.class).collect();
            let scored: Vec<(u32, f32)> = decided.iter().map(|d| (d.best, d.score)).collect();
            classification(
                &mut report,
                &model.class_names,
                &truth,
                &preds,
                &scored,
                t,
                &a.report,
            )?;
        } else if !scenes {
            bail!(
                "no objects of the model's classes {:?} in the dataset",
                model.class_names
            );
        }
    } else {
        let names = learn::class_names(&samples);
        if names.len() < 2 {
            bail!("need objects of at least two classes, found {names:?}");
        }
        let splits = learn::splits(
            &samples,
            a.folds,
            a.leave_instance_out,
            a.leave_video_out,
            cfg.seed,
        )?;
        report.protocol = Some(if a.leave_instance_out {
            "leave-instance-out".to_string()
        } else if a.leave_video_out {
            "leave-video-out".to_string()
        } else {
            format!("{}-fold", a.folds.unwrap_or(10))
        });
        if a.sweep.is_empty() {
            let cv = learn::cross_validate(&cfg, &samples, &names, &splits)?;
            t.add(&cv.timings);
            let scored: Vec<(u32, f32)> = cv
                .best
                .iter()
                .copied()
                .zip(cv.scores.iter().copied())
                .collect();
            classification(
                &mut report,
                &names,
                &cv.truth,
                &cv.preds,
                &scored,
                t,
                &a.report,
            )?;
            if !cv.not_evaluable.is_empty() {
                println!(
                    "not evaluated (class absent from the split's training part): {:?}",
                    cv.not_evaluable
                );
            }
            report.not_evaluable = Some(cv.not_evaluable);
        } else {
            let sweep = run_sweep(&cfg, &samples, &names, &splits, &a.sweep)?;
            report.sweep = Some(sweep);
        }
    }
    report.wall_s = t0.elapsed().as_secs_f64();
    let path = a.report.join("report.json");
    // Through a `Value`: its keys come out sorted, as they always have, so that reports of
    // two versions diff line by line.
    let text = serde_json::to_string_pretty(&serde_json::to_value(&report)?)?;
    write_file(&path, &(text + "\n"))?;
    eprintln!("report: {}", path.display());
    Ok(())
}

/// The classification part of a report ([`depthflow_score::Classification`]): `preds` as
/// published (-1 unknown), `scored` each sample's best class and score; prints it and the
/// time per step, writes its plots.
fn classification(
    report: &mut EvalReport,
    names: &[String],
    truth: &[usize],
    preds: &[i32],
    scored: &[(u32, f32)],
    t: Timings,
    dir: &Path,
) -> anyhow::Result<()> {
    let c = depthflow_score::Classification::of(names, truth, preds, scored);
    println!("{c}");
    println!("time per step: {}", t.summary());
    write_file(
        &dir.join("reliability.svg"),
        &depthflow_score::svg::reliability(&c.calibration, "the classified objects"),
    )?;
    write_file(
        &dir.join("confusion.svg"),
        &depthflow_score::svg::confusion(&c.classes, &c.confusion),
    )?;
    report.classification = Some(c);
    report.timings = Some(t);
    Ok(())
}

/// One cross-validation of a sweep.
#[derive(serde::Serialize)]
struct SweepCell {
    kernels: usize,
    iterations: usize,
    accuracy: f64,
    time_s: f64,
}

/// The paper's Tables 4-6: accuracy and time per (number of kernels, iterations).
fn run_sweep(
    base: &TrainConfig,
    samples: &[Sample],
    names: &[String],
    splits: &[learn::Split],
    sweep: &[String],
) -> anyhow::Result<Vec<SweepCell>> {
    let mut kernels = vec![5usize];
    let mut iterations = vec![base.classifier.ksp.epochs];
    for s in sweep {
        for part in s.split_whitespace() {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| anyhow!("--sweep `{part}`: expected name=v1,v2"))?;
            let vals: Vec<usize> = v
                .split(',')
                .map(|x| {
                    x.parse()
                        .map_err(|_| anyhow!("--sweep {k}: `{x}` is not a number"))
                })
                .collect::<Result<_, _>>()?;
            match k {
                "kernels" => kernels = vals,
                "iterations" => iterations = vals,
                o => bail!("--sweep: unknown parameter `{o}` (kernels, iterations)"),
            }
        }
    }
    let mut cells = Vec::new();
    println!(
        "{:>8} {:>10} {:>10} {:>9}",
        "kernels", "iterations", "accuracy", "time s"
    );
    for &k in &kernels {
        if !(1..=5).contains(&k) {
            bail!("kernels must be 1..=5 (descriptor families), got {k}");
        }
        for &it in &iterations {
            let mut cfg = base.clone();
            // Families in the order the paper adds them: gradient, LBP, shape, size, KPCA.
            let f = &mut cfg.descriptor.families;
            f.gradient = k >= 1;
            f.lbp = k >= 2;
            f.shape = k >= 3;
            f.size = k >= 4;
            f.kpca = k >= 5;
            cfg.classifier.ksp.epochs = it;
            let t0 = Instant::now();
            let learn::CvResult { truth, preds, .. } =
                learn::cross_validate(&cfg, samples, names, splits)?;
            let acc = accuracy_of(&truth, &preds);
            let secs = t0.elapsed().as_secs_f64();
            println!("{k:>8} {it:>10} {:>9.2}% {secs:>9.1}", 100.0 * acc);
            cells.push(SweepCell {
                kernels: k,
                iterations: it,
                accuracy: acc,
                time_s: secs,
            });
        }
    }
    println!("\n{}", sweep_table(&kernels, &iterations, &cells));
    Ok(cells)
}

/// The sweep as the paper's Tables 4-6 lay it out: a row per number of kernels, a column per
/// number of iterations, accuracy and time in each cell.
fn sweep_table(kernels: &[usize], iterations: &[usize], cells: &[SweepCell]) -> String {
    let mut s = format!("{:<18}", "kernels \\ iterations");
    for it in iterations {
        s += &format!(" {it:>18}");
    }
    for (row, k) in kernels.iter().enumerate() {
        s += &format!("\n{k:<18}");
        for col in 0..iterations.len() {
            let c = cells.get(row * iterations.len() + col);
            let (acc, t) = c.map_or((f64::NAN, f64::NAN), |c| (c.accuracy, c.time_s));
            s += &format!(" {:>18}", format!("{:.2} % {t:.1} s", 100.0 * acc));
        }
    }
    s
}

/// Spec prefix of RGB-D Scenes datasets (boxes only: objects are classified as segmented).
const SCENES_V1: &str = "washington-scenes:";

/// Datasets of whole labelled scenes, on which `eval --model` also scores the graph's
/// detections against the labelled boxes.
fn is_scene_spec(spec: &str) -> bool {
    spec.starts_with(SCENES_V1) || spec.starts_with("synthetic:")
}

/// A classified labelled object: its class, and what the classify stage decided for it.
pub type Classified = (String, depthflow_classify::Decision);

/// What [`scene_eval`] gives `eval`.
struct SceneRun {
    report: depthflow_score::SceneEval,
    /// The graph's time per stage.
    timings: serde_json::Value,
    sampled: Vec<Classified>,
}

/// The paper's multi-object experiment: segment every frame with the graph's code, classify,
/// score the detections against the labelled boxes ([`depthflow_score::SceneScoring`]).
/// Also returns, for the `washington-scenes:` datasets, each labelled object's class (of
/// `classes`, when given) and what the graph decided for the object segment
/// [`learn::collect`] would sample for it (the best box match, IoU 0.5 or more), so that
/// `eval` need not segment those frames a second time.
fn scene_eval(
    model: &DepthflowModel,
    datasets: &[String],
    classes: Option<&[String]>,
    manifest: &depthflow_runtime::manifest::Manifest,
    dir: &Path,
) -> anyhow::Result<SceneRun> {
    use depthflow_score::{SceneEval, SceneScoring, Truth};
    let want = |c: &str| classes.is_none_or(|cs| cs.iter().any(|x| x == c));
    let mut sampled = Vec::new();
    let mut offline = Offline::new(manifest, Some(model.clone()))?;
    let mut scoring = SceneScoring::new(&model.class_names);
    let t0 = Instant::now();
    for spec in datasets.iter().filter(|d| is_scene_spec(d)) {
        let mut src = depthflow_ingest::open(spec, &Default::default())?;
        let mut seq = 0;
        // Frames without boxes say nothing about found or named; counted so that a dataset
        // whose boxes were not found is an error, not a score of 0 over nothing.
        let (mut unlabelled, mut labelled) = (0u64, 0u64);
        loop {
            let t_read = Instant::now();
            let next = src.next_frame();
            offline.times.ingest_s += t_read.elapsed().as_secs_f64();
            let Some(frame) = next else { break };
            let Ok(frame) = frame.map_err(|e| eprintln!("skipped: {e}")) else {
                continue;
            };
            let h = frame_header(&frame, seq);
            seq += 1;
            let Some(truth) = frame.truth.as_ref().filter(|t| !t.objects.is_empty()) else {
                unlabelled += 1;
                continue;
            };
            labelled += 1;
            let out = match offline.run(&h, &frame.depth, StageId::Classify) {
                Ok(o) => o,
                Err(e) => {
                    eprintln!("frame {}: {e:#}", h.stem());
                    continue;
                }
            };
            if spec.starts_with(SCENES_V1)
                && let (Some((sh, _)), Some((_, dets))) = (&out.segments, &out.detections)
            {
                for o in truth.objects.iter().filter(|o| want(&o.class_name)) {
                    if let Some(i) = best_match(sh, |_, s| s.bbox.iou(&o.bbox))
                        && let Some(d) = dets.iter().find(|d| d.label as usize == i + 1)
                    {
                        sampled.push((
                            o.class_name.clone(),
                            depthflow_classify::Decision {
                                class: d.class_id,
                                best: d.best_class.max(0) as u32,
                                score: d.score,
                                raw_score: d.raw_score,
                                margin: d.margin,
                            },
                        ));
                    }
                }
            }
            let dets = out.detections.map(|(_, d)| d).unwrap_or_default();
            let truth: Vec<Truth> = truth
                .objects
                .iter()
                .map(|o| Truth {
                    class: o.class_name.clone(),
                    bbox: o.bbox,
                })
                .collect();
            let m = scoring.add_detections(&truth, &dets);
            log_frame(&h.stem(), &truth, &dets, &m);
        }
        if labelled == 0 {
            bail!(
                "{spec}: none of its {unlabelled} frames has a labelled object ({})",
                learn::SCENE_BOXES_HINT
            );
        }
        if unlabelled > 0 {
            println!("{spec}: {unlabelled} frames without labelled objects skipped");
        }
    }
    let r = scoring.report();
    let score_min = offline.score_min as f64;
    let report = SceneEval::new(&r, score_min, t0.elapsed().as_secs_f64());
    println!("{report}");
    let st = &offline.times;
    let per_frame: Vec<String> = st
        .named()
        .iter()
        .map(|&(n, s)| format!("{n} {:.2}", st.per_frame_ms(s)))
        .collect();
    println!(
        "  graph per frame (ms, mean of {}): {}",
        st.frames,
        per_frame.join(", ")
    );
    write_file(&dir.join("pr.svg"), &r.pr_svg(score_min))?;
    write_file(&dir.join("scene_reliability.svg"), &r.reliability_svg())?;
    Ok(SceneRun {
        report,
        timings: offline.times.to_json(),
        sampled,
    })
}

/// Each labelled object and each false detection of a frame, at debug level.
fn log_frame(
    stem: &str,
    truth: &[depthflow_score::Truth],
    dets: &[depthflow_contract::Detection],
    m: &depthflow_score::FrameMatch,
) {
    for (o, hit) in truth.iter().zip(&m.found) {
        tracing::debug!(
            frame = %stem,
            class = %o.class,
            truth = ?o.bbox,
            named = ?hit.map(|i| (dets[i].class_id, dets[i].class_name(), dets[i].score)),
            novelty = hit.map(|i| dets[i].novelty).unwrap_or(0.0),
            "scene object"
        );
    }
    for (d, _) in dets
        .iter()
        .zip(&m.right)
        .filter(|(d, r)| d.class_id >= 0 && !**r)
    {
        tracing::debug!(
            frame = %stem,
            class = %d.class_name(),
            score = d.score,
            bbox = ?d.bbox,
            "false detection"
        );
    }
}

fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("write {}", path.display()))
}

/// Writes `frames` frames of stream `seed` with the default scenes, or those of a
/// `synthetic:` spec (`source`; `frames` then overrides its own count).
pub fn dataset_synth(
    seed: Option<u64>,
    frames: Option<usize>,
    source: Option<&str>,
    out: &Path,
    layout: &str,
) -> anyhow::Result<()> {
    let layout = match layout {
        "washington-object" => depthflow_synth::Layout::WashingtonObject,
        _ => depthflow_synth::Layout::WashingtonScenes,
    };
    let (seed, frames, cfg) = match source {
        Some(spec) => {
            let parsed = depthflow_ingest::SourceSpec::parse(spec)?;
            if parsed.format != "synthetic" {
                bail!("--source {spec}: dataset synth writes `synthetic:` scenes only");
            }
            let (seed, n, cfg) = depthflow_ingest::synthetic::parse(&parsed)?;
            let n = usize::try_from(n).context("frames")?;
            (seed, frames.unwrap_or(n), cfg)
        }
        None => (
            seed.context("--seed is required without --source")?,
            frames.context("--frames is required without --source")?,
            depthflow_synth::SceneConfig::default(),
        ),
    };
    let s = depthflow_synth::write_dataset(seed, frames, out, layout, &cfg)?;
    eprintln!(
        "{} frames, {} objects, {} files in {}",
        s.frames,
        s.objects,
        s.files.len(),
        out.display()
    );
    Ok(())
}

/// Synthetic scenes the default model is trained on (a different stream from the demo's).
const DEFAULT_MODEL_SOURCE: &str = "synthetic:1000?frames=400";
/// Bumped when the default model's training changes with the same code versions, so a
/// cached model from the old recipe is retrained (also when the segment stage cuts the
/// training scenes differently). 2: segment-stage outlines (`MaskMode::Auto`). 3: raised
/// plane patches go to the objects. 4: descriptor `global_weight` 8 -> 4. 5: background
/// gate. 6: planes ordered by size, merged parts keep their footprints. 7: MMLESAC stops by
/// the guided sampler's bound. 8: parts merged in the supporting plane's frame when
/// nothing stands on the largest plane. 9: object boxes carried across a band without
/// depth at the image's border (the training segments' match to their objects). 10:
/// support reasoning (structure is not learnt from) and calibrated scores.
const DEFAULT_MODEL_RECIPE: u32 = 10;

/// The default model: cached under `$XDG_CACHE_HOME/depthflow` (or `~/.cache/depthflow`),
/// trained once on synthetic scenes when missing.
pub fn default_model() -> anyhow::Result<PathBuf> {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from("target"));
    let dir = base.join("depthflow");
    let path = dir.join(format!(
        "default-{}-v{}-s{}-r{}.dfm",
        env!("CARGO_PKG_VERSION"),
        depthflow_classify::FORMAT_VERSION,
        depthflow_synth::GENERATOR_VERSION,
        DEFAULT_MODEL_RECIPE
    ));
    if path.exists() && DepthflowModel::load(&path).is_ok() {
        return Ok(path);
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    eprintln!(
        "training the default model once on synthetic scenes ({DEFAULT_MODEL_SOURCE}); cached at {}",
        path.display()
    );
    let model = train_model(
        &[DEFAULT_MODEL_SOURCE.to_string()],
        None,
        &TrainConfig::default(),
        MaskMode::Auto,
    )?;
    model.save(&path)?;
    Ok(path)
}

pub fn demo(
    frames: Option<u64>,
    summary_json: Option<PathBuf>,
    metrics: Option<std::net::SocketAddr>,
    model: Option<PathBuf>,
    rate: String,
    prefix: Option<String>,
    nodes: crate::nodes::NodeArgs,
) -> anyhow::Result<()> {
    let model = match model {
        Some(m) => m,
        None => default_model()?,
    };
    let manifest = launch::default_manifest()?;
    let opts = UpOptions {
        source: Some("synthetic:1?frames=1000".into()),
        frames,
        summary_json,
        looping: true,
        rate: Some(rate),
        prefix,
        print_detections: true,
        model: Some(model),
        metrics,
        nodes,
        ..Default::default()
    };
    let summary = launch::up(manifest, &opts)?;
    summary.print();
    Ok(())
}

/// The bench's source: a finite one decoded into memory before the clock starts
/// (`?preload=1`), so it costs the graph what a sensor's driver would (a copy per frame),
/// not the decoding of files or the rendering of synthetic scenes. A spec that says
/// `preload` itself, and live sensors, are left as they are.
pub(crate) fn bench_source(spec: &str) -> String {
    // A spec that does not parse is left for ingest to report.
    let Ok(parsed) = depthflow_ingest::SourceSpec::parse(spec) else {
        return spec.to_string();
    };
    if depthflow_ingest::LIVE_FORMATS.contains(&parsed.format.as_str())
        || parsed.option("preload").is_some()
    {
        return spec.to_string();
    }
    let sep = if parsed.options.is_empty() { '?' } else { '&' };
    format!("{spec}{sep}preload=1")
}

/// `depthflow bench`: the full graph at `rate`, with CPU (% and ms per frame) and RSS per
/// stage.
#[allow(clippy::too_many_arguments)]
pub fn bench(
    source: &str,
    frames: u64,
    rate: &str,
    json: Option<PathBuf>,
    model: Option<PathBuf>,
    manifest: Option<PathBuf>,
    prefix: Option<String>,
    nodes: crate::nodes::NodeArgs,
    preload: bool,
) -> anyhow::Result<()> {
    let source = if preload {
        bench_source(source)
    } else {
        source.to_string()
    };
    let manifest = match manifest {
        Some(p) => depthflow_runtime::manifest::Manifest::load(&p)?,
        None => launch::default_manifest()?,
    };
    let needs_model = manifest.stages.len() > 3;
    let model = match model {
        Some(m) => Some(m),
        None if needs_model => Some(default_model()?),
        None => None,
    };
    let opts = UpOptions {
        source: Some(source.clone()),
        frames: Some(frames),
        summary_json: json,
        // Decoding a long recording into memory comes before the source is ready.
        ready_timeout: Some(std::time::Duration::from_secs(if preload {
            900
        } else {
            60
        })),
        looping: true,
        rate: Some(rate.to_string()),
        prefix,
        with_resources: true,
        model,
        nodes,
        ..Default::default()
    };
    let summary = launch::up(manifest, &opts)?;
    summary.print();
    Ok(())
}

#[cfg(test)]
mod bench_tests {
    use super::bench_source;

    #[test]
    fn bench_preloads_finite_sources_only() {
        assert_eq!(
            bench_source("washington-scenes:data/ws"),
            "washington-scenes:data/ws?preload=1"
        );
        assert_eq!(
            bench_source("synthetic:1?frames=1000"),
            "synthetic:1?frames=1000&preload=1"
        );
        assert_eq!(bench_source("tum:x?preload=0"), "tum:x?preload=0");
        assert_eq!(bench_source("freenect:0"), "freenect:0");
        assert_eq!(bench_source("ros2:/camera/depth"), "ros2:/camera/depth");
    }
}
