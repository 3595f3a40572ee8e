//! `features`, `train` and `eval`: samples from datasets through the same preprocess,
//! segment and descriptor code as the live graph, then codebooks, Isomap and the classifier.

use crate::pipeline::DepthflowModel;
use crate::pipeline::{Offline, StageTimes, best_match, centred_object, frame_header, objects};
use anyhow::{Context, anyhow, bail};
use depthflow_classify::{
    Calibrator, Classifier, ClassifierConfig, Gated, Model, SizeGate, TrainingInfo,
};
use depthflow_contract::{PixelBox, StageId};
use depthflow_descriptor::{
    DescriptorConfig, DescriptorModel, Extractor, Mask, ObjectView, PatchFeatures, SIZE_EXTRA,
    learn,
};
use depthflow_reduce::{IsomapConfig, LandmarkIsomap, ReduceError};
use depthflow_runtime::manifest::Manifest;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Where a sample's object mask comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MaskMode {
    /// The dataset's own masks (Washington crops, synthetic ground truth); boxes-only data
    /// (Scenes) falls back to the segment matching each box.
    Dataset,
    /// The segment stage's objects (matched to the dataset's boxes or masks for the label).
    Segment,
    // The training default: a classifier should learn the outlines the live segment stage
    // will hand it (the blended rim, filled holes, a brim left in the table), and on crops
    // only the mask exists. Scenes v1 desk_1 with a model trained on `washington-object` +
    // `synthetic:S` (2026-12-16), S = 1-4: named 0.857, 0.905, 0.881, 0.881 with `auto`
    // against 0.833, 0.869, 0.869, 0.833 with `dataset`; `segment` (S = 1: 0.905) drops
    // most turntable crops (ball: 127 of 820 kept).
    /// `segment` for whole scenes, `dataset` for object crops (frames with no scene around
    /// the object, where the segment stage has no planes to fit).
    Auto,
}

impl MaskMode {
    /// Whether this frame's samples come from the segment stage.
    fn use_segments(self, cropped: bool, has_instances: bool) -> bool {
        match self {
            MaskMode::Dataset => !has_instances,
            MaskMode::Segment => true,
            MaskMode::Auto => !(cropped && has_instances),
        }
    }
}

/// One object: its names and its patch-level features.
pub struct Sample {
    pub class: String,
    pub instance: String,
    pub video: String,
    pub frame: String,
    pub segment: u32,
    pub pf: PatchFeatures,
    /// From a `synthetic:` dataset (whose objects vary in size).
    pub synthetic: bool,
    /// From whole scenes whose unlabelled segments were learnt as background (see
    /// [`BackgroundConfig`]): with them, these samples show the live balance of objects and
    /// background.
    pub scene: bool,
}

/// Settings of a training run (stored in the model).
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub descriptor: DescriptorConfig,
    pub isomap: IsomapConfig,
    pub classifier: ClassifierConfig,
    /// Most samples used to learn the codebooks.
    pub codebook_samples: Option<usize>,
    pub seed: u64,
    pub background: BackgroundConfig,
    pub sizes: SizesConfig,
    pub calibration: CalibrationConfig,
}

/// The calibrated scores ([`depthflow_classify::Calibrator`]), fitted on out-of-fold
/// predictions: the classifier, gate and size ranges are fitted `folds` times, each time
/// without one fold of the samples, and predict that fold. Samples fall into folds by
/// recording in blocks of `block_frames` consecutive frames, so that a frame's neighbours
/// (near copies in a turntable or camera sweep) do not predict it.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationConfig {
    pub enabled: bool,
    pub folds: usize,
    pub block_frames: usize,
    /// Penalty on the calibration's weights (standardised inputs).
    pub l2: f64,
    /// The share of background among the segments the live classify stage sees, which the
    /// calibration's samples are weighted to (a probability holds for one balance of right
    /// and wrong only). Unset: the share among the whole-scene samples of the real scenes
    /// in training (`washington-scenes:` with `background.real_scenes`), else among those of
    /// all whole scenes, else the samples as they are. Object crops and turntable recordings
    /// hold no background and so say nothing of it; synthetic scenes hold less clutter than
    /// real rooms (on desk_1's first half: 167 background segments to 37 objects; synthetic:1
    /// 104 to 2,851).
    pub background_share: Option<f64>,
    /// Whether the segment's novelty is one of the calibration's inputs. With real scenes in
    /// training their objects lie near descriptors of the same physical instances (desk_1's
    /// cap, mug and can are among the crops) and their clutter far from all, so the fit
    /// learns "novel means wrong" (weights -4 to -6) and new instances of known classes
    /// score low. Without it (measured on desk_1's halves and Scenes v2 frame 00620,
    /// `docs/measurements.md`, 2026-12-25) one half gained recall and the other lost more,
    /// so it stays in by default.
    pub novelty: bool,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        CalibrationConfig {
            enabled: true,
            folds: 5,
            block_frames: 10,
            l2: 1.0,
            background_share: None,
            novelty: true,
        }
    }
}

/// The classes' size ranges ([`depthflow_classify::SizeGate`]) on the descriptor's metric
/// extents and area. Only for classes with synthetic training objects, whose sizes vary
/// (the renderer's per-class variation): a class learnt from real crops alone has seen one
/// or two physical objects, and other instances of it (other apples, other balls) are of
/// other sizes, so its range stays open. Factors chosen on desk_1 with models trained
/// without desk_1 (`washington-object` + `synthetic:S`, S = 1-4) and on synthetic scenes
/// (objects cut by the image's edge, close together, seen from low): 1.25 both ways took
/// 21-28 % of desk_1's named detections matching no box and, with S = 3, the name of a can
/// the image's edge cuts; `below` 1.5 keeps it (16-23 % taken, no found object's name).
/// 1.1 both ways cost names on synthetic views from low.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SizesConfig {
    pub enabled: bool,
    /// [`SizeGate::below`].
    pub below: f32,
    /// [`SizeGate::above`].
    pub above: f32,
}

impl Default for SizesConfig {
    fn default() -> Self {
        SizesConfig {
            enabled: true,
            below: 1.5,
            above: 1.25,
        }
    }
}

/// What to check when a scene dataset gives no labelled object.
pub const SCENE_BOXES_HINT: &str =
    "for Scenes v1, <scene>.mat must lie beside the frames or in a folder above them";

/// Class name of the training scenes' segments that overlap no labelled object.
pub const BACKGROUND: &str = "background";

/// The object-or-background gate ([`depthflow_classify::Gated`]), learnt from the segments
/// of the synthetic training scenes that overlap no labelled object (table legs and edges,
/// floor wedges), and with `real_scenes` of the real ones too. Object crops give none.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BackgroundConfig {
    pub enabled: bool,
    /// Also learn background from real scenes (`washington-scenes:`). On by default since
    /// the scores are calibrated (2026-12-25): a real room's clutter is the only evidence of
    /// what the classifier names wrongly there, and the calibration weighs it to the room's
    /// balance of objects and background. On desk_1's halves this took the named detections
    /// matching no box from 2.4 to 0.0-0.1 per frame. The cost, seen when it was a hard
    /// gate (off before): their unlabelled segments include things that look like the known
    /// classes, and trained on desk_1's first half (a tissue box among its clutter, no
    /// cereal box) the gate called the cereal box of Scenes v2 frame 00620 background; with
    /// calibrated scores that box keeps its class as `best_class` but scores below
    /// `score_min`.
    pub real_scenes: bool,
    /// [`depthflow_classify::Gated::margin`].
    pub margin: f32,
    /// A segment is background when its box IoU with every labelled object's box is below
    /// this (a piece of an object, cut off by the segment stage, is not background).
    pub max_overlap: f64,
}

impl Default for BackgroundConfig {
    fn default() -> Self {
        BackgroundConfig {
            enabled: true,
            real_scenes: true,
            margin: 0.99,
            max_overlap: 0.1,
        }
    }
}

pub fn progress(len: u64, what: &str) -> ProgressBar {
    let pb = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        ProgressBar::new(len)
    } else {
        ProgressBar::hidden()
    };
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// A training object's pixels: the dataset's own mask, or a segment of the label image
/// (read in place, as the live descriptor stage reads it).
enum JobMask {
    Bytes(Vec<u8>),
    Label(u16),
}

fn iou_mask(a: &[bool], b: &[bool]) -> f64 {
    let (mut i, mut u) = (0u64, 0u64);
    for (&x, &y) in a.iter().zip(b) {
        i += (x && y) as u64;
        u += (x || y) as u64;
    }
    if u == 0 { 0.0 } else { i as f64 / u as f64 }
}

/// The labelled objects of `specs` as samples; with `background` also every object segment
/// of a whole scene ([`BackgroundConfig`] says which) that overlaps no labelled object, as
/// class [`BACKGROUND`]. Frames that fail are reported and skipped.
pub fn collect(
    specs: &[String],
    classes: Option<&[String]>,
    mask: MaskMode,
    manifest: &Manifest,
    background: Option<&BackgroundConfig>,
    descriptor: &DescriptorConfig,
    t: &mut Timings,
) -> anyhow::Result<Vec<Sample>> {
    // The patch features with the configuration the model will describe with (the training
    // configuration's, or the model's), not the library default: the codebooks are learnt
    // from these, and the stages describe with the model's.
    let untrained = Extractor::new(DescriptorModel::untrained(descriptor.clone()))?;
    let mut offline = Offline::new(manifest, None)?;
    let mut samples = Vec::new();
    for spec in specs {
        let background = background
            .filter(|b| b.enabled && (b.real_scenes || spec.starts_with("synthetic:")))
            .map(|b| b.max_overlap);
        let mut source = depthflow_ingest::open(spec, &Default::default())
            .with_context(|| format!("open {spec}"))?;
        let pb = progress(source.len_hint().unwrap_or(0) as u64, "reading");
        let before = samples.len();
        let mut seq = 0u64;
        let mut skipped = 0usize;
        // Frames of a labelled recording in which the segment stage found no object.
        let mut unlabelled = 0usize;
        loop {
            let t0 = Instant::now();
            let next = source.next_frame();
            offline.times.ingest_s += t0.elapsed().as_secs_f64();
            let Some(frame) = next else { break };
            pb.inc(1);
            let frame = match frame {
                Ok(f) => f,
                Err(e) => {
                    tracing::warn!("skipped: {e}");
                    skipped += 1;
                    continue;
                }
            };
            let h = frame_header(&frame, seq);
            seq += 1;
            let want = |c: &str| classes.is_none_or(|cs| cs.iter().any(|x| x == c));
            // A labelled recording (`?label=`): no ground truth, one class for every frame.
            let label = match (&frame.truth, &frame.meta.category) {
                (None, Some(c)) if want(c) => Some(c.clone()),
                (None, _) => continue,
                (Some(_), _) => None,
            };
            let until = match &frame.truth {
                Some(truth) if !mask.use_segments(frame.meta.cropped, truth.instance.is_some()) => {
                    StageId::Preprocess
                }
                _ => StageId::Segment,
            };
            let out = match offline.run(&h, &frame.depth, until) {
                Ok(o) => o,
                Err(e) => {
                    tracing::warn!("skipped: {e:#}");
                    skipped += 1;
                    continue;
                }
            };
            // (view mask, bbox, class, segment label)
            let mut jobs: Vec<(JobMask, PixelBox, String, u32)> = Vec::new();
            let npix = h.pixel_count();
            if let Some(class) = label {
                let pick = out.segments.as_ref().and_then(|(sh, _)| {
                    let i = centred_object(sh)?;
                    sh.segments().get(i).map(|s| (i, s.bbox))
                });
                match pick {
                    Some((i, bbox)) => {
                        jobs.push((JobMask::Label(i as u16 + 1), bbox, class, i as u32 + 1))
                    }
                    None => {
                        tracing::warn!("{}: no object segment to label `{class}`", h.stem());
                        unlabelled += 1;
                    }
                }
            }
            if let Some(truth) = frame.truth.as_ref() {
                match (&out.segments, &truth.instance) {
                    (None, Some(inst)) => {
                        for o in truth.objects.iter().filter(|o| want(&o.class_name)) {
                            let m: Vec<u8> =
                                inst.iter().map(|&v| (v == o.instance) as u8).collect();
                            jobs.push((
                                JobMask::Bytes(m),
                                o.bbox,
                                o.class_name.clone(),
                                o.instance as u32,
                            ));
                        }
                    }
                    (Some((sh, labels)), inst) => {
                        for o in truth.objects.iter().filter(|o| want(&o.class_name)) {
                            // The object segment that best matches the labelled object.
                            let gt: Option<Vec<bool>> = inst
                                .as_ref()
                                .map(|i| i.iter().map(|&v| v == o.instance && v > 0).collect());
                            let best = best_match(sh, |i, s| match &gt {
                                Some(g) => {
                                    let m: Vec<bool> =
                                        labels.iter().map(|&l| l as usize == i + 1).collect();
                                    iou_mask(&m, g)
                                }
                                None => s.bbox.iou(&o.bbox),
                            });
                            if let Some(i) = best {
                                jobs.push((
                                    JobMask::Label(i as u16 + 1),
                                    sh.segments()[i].bbox,
                                    o.class_name.clone(),
                                    i as u32 + 1,
                                ));
                            }
                        }
                        // Frames without labels (Scenes v1 has a few) say nothing of what is
                        // background.
                        if let Some(max_iou) = background.filter(|_| !truth.objects.is_empty()) {
                            for (i, s) in objects(sh) {
                                if truth.objects.iter().all(|o| s.bbox.iou(&o.bbox) < max_iou) {
                                    jobs.push((
                                        JobMask::Label(i as u16 + 1),
                                        s.bbox,
                                        BACKGROUND.to_string(),
                                        i as u32 + 1,
                                    ));
                                }
                            }
                        }
                    }
                    (None, None) => {}
                }
            }
            // Segmented whole frames (not crops, whose objects come with the dataset's masks
            // and no surroundings) that gave background: the live balance.
            let scene = background.is_some() && out.segments.is_some();
            let clean = &out.clean;
            let seg_labels: &[u16] = out.segments.as_ref().map_or(&[], |(_, l)| l.as_slice());
            let t0 = Instant::now();
            let feats: Vec<_> = jobs
                .par_iter()
                .map(|(m, bbox, _, _)| {
                    let mask = match m {
                        JobMask::Bytes(m) => {
                            debug_assert_eq!(m.len(), npix);
                            Mask::Bytes(m)
                        }
                        &JobMask::Label(label) => Mask::Labels {
                            labels: seg_labels,
                            label,
                        },
                    };
                    untrained.patch_features(&ObjectView {
                        width: h.width,
                        height: h.height,
                        depth: clean,
                        depth_unit_m: h.depth_unit_m,
                        intrinsics: h.intrinsics(),
                        mask,
                        bbox: *bbox,
                    })
                })
                .collect();
            offline.times.descriptor_s += t0.elapsed().as_secs_f64();
            for ((_, _, class, seg), pf) in jobs.into_iter().zip(feats) {
                match pf {
                    Ok(pf) => samples.push(Sample {
                        class,
                        instance: frame.meta.instance.clone().unwrap_or_default(),
                        video: frame.meta.video.map(|v| v.to_string()).unwrap_or_default(),
                        frame: frame
                            .meta
                            .frame
                            .map(|v| v.to_string())
                            .unwrap_or_else(|| h.stem()),
                        segment: seg,
                        pf,
                        synthetic: spec.starts_with("synthetic:"),
                        scene,
                    }),
                    Err(e) => tracing::debug!("{}: object left out: {e}", h.stem()),
                }
            }
        }
        pb.finish_and_clear();
        if skipped > 0 {
            eprintln!("{spec}: {skipped} frame(s) skipped (see warnings)");
        }
        if unlabelled > 0 {
            eprintln!("{spec}: {unlabelled} frame(s) without an object segment to label");
        }
        if samples.len() == before {
            // Most often a Scenes v1 folder whose .mat was not found: say so rather than
            // train quietly without it.
            eprintln!("{spec}: no labelled object gave a training sample ({SCENE_BOXES_HINT})");
        } else {
            let added = &samples[before..];
            let bg = added.iter().filter(|s| s.class == BACKGROUND).count();
            println!(
                "{spec}: {} objects, {bg} background segments",
                added.len() - bg
            );
        }
    }
    t.stages.add(&offline.times);
    Ok(samples)
}

/// Codebooks from (a subset of) the samples; deterministic.
pub fn learn_descriptor(cfg: &TrainConfig, samples: &[&Sample]) -> anyhow::Result<DescriptorModel> {
    let limit = cfg.codebook_samples.unwrap_or(1500).max(1);
    let step = samples.len().div_ceil(limit).max(1);
    let pfs: Vec<PatchFeatures> = samples.iter().step_by(step).map(|s| s.pf.clone()).collect();
    learn(cfg.descriptor.clone(), &pfs, cfg.seed).with_context(|| {
        format!(
            "learning the codebooks from {} objects (more objects, or a smaller \
             `descriptor.codebook_size` in the training --config)",
            pfs.len()
        )
    })
}

/// Pooled descriptors of the samples, row-major.
pub fn pool_all(ex: &Extractor, samples: &[&Sample]) -> anyhow::Result<Vec<f32>> {
    let rows: Vec<_> = samples.par_iter().map(|s| ex.pool(&s.pf)).collect();
    let mut x = Vec::with_capacity(rows.len() * ex.model().dim());
    for (r, s) in rows.into_iter().zip(samples) {
        x.extend(r.with_context(|| format!("pool {} {}", s.class, s.frame))?);
    }
    Ok(x)
}

/// Seconds per step of one fit or evaluation: the graph's stages (`stages`, flattened in the
/// report: `ingest_s` reading the datasets' frames, `preprocess_s`, `segment_s` on whole
/// scenes, `descriptor_s` every object's patch features and their pooling through the
/// codebooks, `reduce_s` the out-of-sample embedding, `classify_s`; `frames` run through
/// the graph), and fitting the codebooks, Isomap (with the training set's embedding) and
/// the classifiers.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings {
    #[serde(flatten)]
    pub stages: StageTimes,
    pub codebook_s: f64,
    pub isomap_s: f64,
    pub classifier_s: f64,
}

impl Timings {
    /// Adds `o`'s seconds to these.
    pub fn add(&mut self, o: &Timings) {
        self.stages.add(&o.stages);
        self.codebook_s += o.codebook_s;
        self.isomap_s += o.isomap_s;
        self.classifier_s += o.classifier_s;
    }

    /// One line for the terminal.
    pub fn summary(&self) -> String {
        let fits = [
            ("codebooks", self.codebook_s),
            ("isomap", self.isomap_s),
            ("classifier fit", self.classifier_s),
        ];
        let parts: Vec<String> = self
            .stages
            .named()
            .into_iter()
            .chain(fits)
            .filter(|&(_, s)| s > 0.0)
            .map(|(name, s)| format!("{name} {s:.1} s"))
            .collect();
        parts.join(", ")
    }
}

/// Group of each sample for [`LandmarkIsomap::calibrate_novelty`]: its recording (instance and
/// video; a synthetic or Scenes video holds all of its objects), so that a sample's neighbours
/// from the same turntable sweep do not count.
fn novelty_groups(train: &[&Sample]) -> Vec<u32> {
    let mut ids: BTreeMap<(&str, &str), u32> = BTreeMap::new();
    train
        .iter()
        .map(|s| {
            let n = ids.len() as u32;
            *ids.entry((s.instance.as_str(), s.video.as_str()))
                .or_insert(n)
        })
        .collect()
}

/// Isomap with the configured number of components, or as many as the training set has:
/// a few dozen objects (a user's first recordings of their own objects) span fewer
/// dimensions than the default embedding asks for, and the fit says how many.
fn fit_isomap(
    x: &[f32],
    dim: usize,
    cfg: &IsomapConfig,
) -> anyhow::Result<(LandmarkIsomap, Vec<f32>)> {
    let mut cfg = cfg.clone();
    loop {
        let fewer = match LandmarkIsomap::fit(x, dim, &cfg) {
            Err(ReduceError::Degenerate { positive, .. }) if positive > 0 => positive,
            Err(ReduceError::TooFewLandmarks { landmarks, .. }) if landmarks > 1 => landmarks - 1,
            r => return Ok(r?),
        };
        if fewer >= cfg.components {
            anyhow::bail!("isomap: cannot fit {} components", cfg.components);
        }
        eprintln!(
            "isomap: {} training objects span {fewer} components, not the {} configured; using {fewer}",
            x.len() / dim.max(1),
            cfg.components
        );
        cfg.components = fewer;
    }
}

/// Fits descriptor codebooks, Isomap and the classifier on `train`, and the background
/// gate on `train` against `background` (none when empty or disabled).
pub fn fit(
    cfg: &TrainConfig,
    train: &[&Sample],
    background: &[&Sample],
    class_names: &[String],
    info: TrainingInfo,
    t: &mut Timings,
) -> anyhow::Result<DepthflowModel> {
    let t0 = Instant::now();
    let dm = learn_descriptor(cfg, train)?;
    t.codebook_s += t0.elapsed().as_secs_f64();
    let ex = Extractor::new(dm.clone())?;
    let t0 = Instant::now();
    let x = pool_all(&ex, train)?;
    t.stages.descriptor_s += t0.elapsed().as_secs_f64();
    let dim = ex.model().dim();
    let t0 = Instant::now();
    let (mut isomap, emb) = fit_isomap(&x, dim, &cfg.isomap)?;
    isomap.calibrate_novelty(&novelty_groups(train))?;
    let isomap = isomap.with_passthrough(dm.global_indices())?;
    let emb = isomap.extend_embedding(&x, &emb);
    t.isomap_s += t0.elapsed().as_secs_f64();
    let y: Vec<usize> = train
        .iter()
        .map(|s| class_names.iter().position(|c| *c == s.class).unwrap_or(0))
        .collect();
    let t0 = Instant::now();
    let train_shown = |x: &[f32], y: &[usize], n: usize, what: &str| {
        let pb = progress(0, what);
        let c = Classifier::train(x, isomap.out_dim(), y, n, &cfg.classifier, &mut |d, t| {
            pb.set_length(t as u64);
            pb.set_position(d as u64);
        });
        pb.finish_and_clear();
        c
    };
    let classifier = train_shown(&emb, &y, class_names.len(), "classifier")?;
    let with_gate = cfg.background.enabled && !background.is_empty();
    let calibrate = cfg.calibration.enabled;
    // Embedded as the live reduce stage embeds (out of sample), objects and background
    // alike: what the gate learns from and the calibration predicts.
    let (e_obj, e_bg, bg_novelty) = if with_gate || calibrate {
        let xb = pool_all(&ex, background)?;
        let mut eb = vec![0f32; background.len() * isomap.out_dim()];
        let mut nb = vec![0f32; background.len()];
        eb.par_chunks_mut(isomap.out_dim().max(1))
            .zip(xb.par_chunks(dim.max(1)))
            .zip(nb.par_iter_mut())
            .try_for_each(|((e, x), n)| -> anyhow::Result<()> {
                *n = isomap.transform_into(x, e)?;
                Ok(())
            })?;
        (isomap.transform_batch(&x)?, eb, nb)
    } else {
        Default::default()
    };
    let gate_of =
        |objects: &[usize], bg: &[usize], what: &str| -> anyhow::Result<Option<Classifier>> {
            if !with_gate {
                return Ok(None);
            }
            let o = isomap.out_dim();
            let mut e = Vec::with_capacity((objects.len() + bg.len()) * o);
            for &i in objects {
                e.extend_from_slice(&e_obj[i * o..(i + 1) * o]);
            }
            for &j in bg {
                e.extend_from_slice(&e_bg[j * o..(j + 1) * o]);
            }
            let mut yg = vec![0usize; objects.len()];
            yg.resize(objects.len() + bg.len(), 1);
            Ok(Some(train_shown(&e, &yg, 2, what)?))
        };
    let all_objects: Vec<usize> = (0..train.len()).collect();
    let all_bg: Vec<usize> = (0..background.len()).collect();
    let gate = gate_of(&all_objects, &all_bg, "background")?;
    // The size family's global values (extents, sqrt(area)) as the reduction passes them
    // through: the same in the fitted and the out-of-sample embedding.
    let size_dims: Vec<u32> = dm
        .layout()
        .iter()
        .filter(|f| f.family == depthflow_contract::FAMILY_SIZE)
        .flat_map(|f| f.start + f.len - SIZE_EXTRA as u32..f.start + f.len)
        .filter_map(|i| isomap.passthrough().iter().position(|&p| p == i))
        .map(|p| (isomap.components() + p) as u32)
        .collect();
    let sizes_of = |objects: &[usize]| -> anyhow::Result<Option<SizeGate>> {
        if !cfg.sizes.enabled || size_dims.is_empty() {
            return Ok(None);
        }
        let o = isomap.out_dim();
        let mut e = Vec::with_capacity(objects.len() * o);
        let mut ys = Vec::with_capacity(objects.len());
        for &i in objects {
            e.extend_from_slice(&emb[i * o..(i + 1) * o]);
            ys.push(y[i]);
        }
        let mut g = SizeGate::fit(
            &e,
            o,
            &ys,
            class_names.len(),
            size_dims.clone(),
            [cfg.sizes.below, cfg.sizes.above],
        )?;
        for c in 0..class_names.len() {
            if !objects.iter().any(|&i| y[i] == c && train[i].synthetic) {
                g.open_class(c);
            }
        }
        Ok(Some(g))
    };
    let sizes = sizes_of(&all_objects)?;
    let calibrator = if calibrate {
        let groups = novelty_groups(train);
        let novelty = isomap.foreign_novelty(&groups)?;
        let folds = calibration_folds(train, background, &cfg.calibration);
        let k = cfg.calibration.folds;
        let o = isomap.out_dim();
        let (mut rows, mut right, mut is_bg) = (Vec::new(), Vec::new(), Vec::new());
        for f in 0..k {
            let (tr_o, te_o): (Vec<usize>, Vec<usize>) =
                all_objects.iter().partition(|&&i| folds.0[i] != f);
            let (tr_b, te_b): (Vec<usize>, Vec<usize>) =
                all_bg.iter().partition(|&&j| folds.1[j] != f);
            let classes: BTreeSet<usize> = tr_o.iter().map(|&i| y[i]).collect();
            if (te_o.is_empty() && te_b.is_empty()) || classes.len() < 2 {
                continue;
            }
            let mut ef = Vec::with_capacity(tr_o.len() * o);
            let mut yf = Vec::with_capacity(tr_o.len());
            for &i in &tr_o {
                ef.extend_from_slice(&emb[i * o..(i + 1) * o]);
                yf.push(y[i]);
            }
            let g = Gated {
                main: train_shown(&ef, &yf, class_names.len(), "calibration")?,
                gate: gate_of(&tr_o, &tr_b, "calibration")?,
                margin: cfg.background.margin,
                sizes: sizes_of(&tr_o)?,
                calibrator: None,
            };
            let tests = te_o
                .iter()
                .map(|&i| (&e_obj[i * o..(i + 1) * o], novelty[i], Some(y[i])))
                .chain(
                    te_b.iter()
                        .map(|&j| (&e_bg[j * o..(j + 1) * o], bg_novelty[j], None)),
                );
            for (xe, nov, truth) in tests {
                let p = g.main.predict(xe)?;
                // Without novelty the input is a constant, which the fit weighs 0.
                let nov = if cfg.calibration.novelty { nov } else { 0.0 };
                rows.push(g.evidence(xe, &p, nov)?);
                right.push(truth == Some(p.best as usize));
                is_bg.push(truth.is_none());
            }
        }
        if rows.is_empty() {
            None
        } else {
            let share = background_share(&cfg.calibration, train, background)?;
            let weight = calibration_weights(&is_bg, share);
            let c = Calibrator::fit(&rows, &right, &weight, cfg.calibration.l2)?;
            let fitted = depthflow_score::Calibration::of(
                rows.iter()
                    .zip(&right)
                    .map(|(r, &ok)| (c.probability(r) as f64, ok)),
                10,
            );
            let share_text = share.map_or("as sampled".to_string(), |s| format!("{s:.3}"));
            eprintln!(
                "calibration: {} out-of-fold predictions in {k} folds ({} right, {} background, weighted to a background share of {share_text}), weights {:?} (top, lead, gate, novelty, size) bias {:.3}, calibration error on them {:.4}",
                c.samples,
                c.right,
                background.len(),
                c.weights,
                c.bias,
                fitted.ece
            );
            Some(c)
        }
    } else {
        None
    };
    let classifier = if gate.is_some() || sizes.is_some() || calibrator.is_some() {
        Classifier::Gated(Box::new(Gated {
            main: classifier,
            gate,
            margin: cfg.background.margin,
            sizes,
            calibrator,
        }))
    } else {
        classifier
    };
    t.classifier_s += t0.elapsed().as_secs_f64();
    let layout = dm
        .layout()
        .iter()
        .map(|f| (f.family, f.start, f.len))
        .collect();
    Ok(Model {
        created_by: format!("depthflow {}", env!("CARGO_PKG_VERSION")),
        training: info,
        class_names: class_names.to_vec(),
        layout,
        descriptor: dm,
        isomap,
        classifier,
    })
}

/// The background share the calibration is weighted to ([`CalibrationConfig::background_share`]).
fn background_share(
    cfg: &CalibrationConfig,
    train: &[&Sample],
    background: &[&Sample],
) -> anyhow::Result<Option<f64>> {
    if let Some(s) = cfg.background_share {
        if !(s.is_finite() && s > 0.0 && s < 1.0) {
            return Err(anyhow!(
                "calibration.background_share {s} must be between 0 and 1 (exclusive)"
            ));
        }
        return Ok(Some(s));
    }
    let share = |real: bool| {
        let o = train
            .iter()
            .filter(|s| s.scene && (!real || !s.synthetic))
            .count();
        let b = background
            .iter()
            .filter(|s| s.scene && (!real || !s.synthetic))
            .count();
        (o > 0 && b > 0).then(|| b as f64 / (o + b) as f64)
    };
    Ok(share(true).or_else(|| share(false)))
}

/// Per calibration sample: its weight, so that background makes up `share` of the total.
fn calibration_weights(is_bg: &[bool], share: Option<f64>) -> Vec<f64> {
    let b = is_bg.iter().filter(|&&x| x).count();
    let o = is_bg.len() - b;
    match share {
        Some(s) if b > 0 && o > 0 => {
            // b * wb / (b * wb + o) = s
            let wb = s * o as f64 / ((1.0 - s) * b as f64);
            is_bg.iter().map(|&x| if x { wb } else { 1.0 }).collect()
        }
        _ => vec![1.0; is_bg.len()],
    }
}

/// Which calibration fold each object (`.0`) and background sample (`.1`) falls in: the
/// blocks of `block_frames` consecutive frames of each recording (instance and video, in
/// the order read), dealt round the folds in turn.
fn calibration_folds(
    train: &[&Sample],
    background: &[&Sample],
    cfg: &CalibrationConfig,
) -> (Vec<usize>, Vec<usize>) {
    let k = cfg.folds.max(1);
    let block = cfg.block_frames.max(1);
    // Per recording: frames seen so far (in order) and the block each frame fell in.
    let mut frames: BTreeMap<(String, String), BTreeMap<String, usize>> = BTreeMap::new();
    let mut blocks: BTreeMap<(String, String, usize), usize> = BTreeMap::new();
    let mut fold_of = |s: &Sample| {
        let rec = (s.instance.clone(), s.video.clone());
        let seen = frames.entry(rec.clone()).or_default();
        let n = seen.len();
        let index = *seen.entry(s.frame.clone()).or_insert(n);
        let nb = blocks.len();
        *blocks.entry((rec.0, rec.1, index / block)).or_insert(nb) % k
    };
    let a = train.iter().map(|s| fold_of(s)).collect();
    let b = background.iter().map(|s| fold_of(s)).collect();
    (a, b)
}

/// Per sample: the class the classify stage publishes (-1 unknown), its best class and its
/// score, decided as the live stage decides ([`Classifier::decide`] with `score_min`; the
/// novelty of each sample from its out-of-sample embedding).
pub fn predict(
    model: &DepthflowModel,
    samples: &[&Sample],
    score_min: f32,
    t: &mut Timings,
) -> anyhow::Result<Vec<depthflow_classify::Decision>> {
    let ex = Extractor::new(model.descriptor.clone())?;
    let t0 = Instant::now();
    let x = pool_all(&ex, samples)?;
    t.stages.descriptor_s += t0.elapsed().as_secs_f64();
    let dim = ex.model().dim();
    let t0 = Instant::now();
    let embedded = x
        .par_chunks(dim.max(1))
        .map(|row| -> anyhow::Result<(Vec<f32>, f32)> {
            let mut e = vec![0f32; model.isomap.out_dim()];
            let novelty = model.isomap.transform_into(row, &mut e)?;
            Ok((e, novelty))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    t.stages.reduce_s += t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let decisions = embedded
        .par_iter()
        .map(|(e, novelty)| Ok(model.classifier.decide(e, *novelty, score_min)?))
        .collect();
    t.stages.classify_s += t0.elapsed().as_secs_f64();
    decisions
}

pub fn class_names(samples: &[Sample]) -> Vec<String> {
    samples
        .iter()
        .map(|s| s.class.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// One evaluation split: its name, training indices, test indices.
pub type Split = (String, Vec<usize>, Vec<usize>);

/// Folds: (name, train indices, test indices).
pub fn splits(
    samples: &[Sample],
    folds: Option<usize>,
    leave_instance_out: bool,
    leave_video_out: bool,
    seed: u64,
) -> anyhow::Result<Vec<Split>> {
    if leave_instance_out || leave_video_out {
        let groups: Vec<String> = samples
            .iter()
            .map(|s| {
                if leave_video_out {
                    format!("{}/{}", s.instance, s.video)
                } else {
                    s.instance.clone()
                }
            })
            .collect();
        let g = depthflow_classify::leave_group_out(&groups);
        if g.len() < 2 {
            bail!("need at least two groups to leave out (found {})", g.len());
        }
        return Ok(g);
    }
    let k = folds.unwrap_or(10);
    let f = depthflow_classify::kfold(samples.len(), k, seed);
    if f.is_empty() {
        bail!("not enough samples for {k} folds");
    }
    Ok(f.into_iter()
        .enumerate()
        .map(|(i, (a, b))| (format!("fold {}", i + 1), a, b))
        .collect())
}

/// Cross-validation results: truth and predictions of the evaluated test samples.
#[derive(Debug, Default)]
pub struct CvResult {
    pub truth: Vec<usize>,
    pub preds: Vec<i32>,
    /// Per test sample: the best class and its score (see [`predict`]).
    pub best: Vec<u32>,
    pub scores: Vec<f32>,
    pub timings: Timings,
    /// Test samples left out per class because the split's training part has no sample of
    /// their class (e.g. the only video of a class, held out): no classifier can name a
    /// class it was never shown, so counting them would measure the split, not the model.
    pub not_evaluable: BTreeMap<String, usize>,
}

/// Evaluates by cross-validation.
pub fn cross_validate(
    cfg: &TrainConfig,
    samples: &[Sample],
    class_names: &[String],
    splits: &[Split],
) -> anyhow::Result<CvResult> {
    let mut truth = Vec::new();
    let mut preds = Vec::new();
    let (mut best, mut scores) = (Vec::new(), Vec::new());
    let mut t = Timings::default();
    let mut not_evaluable = BTreeMap::new();
    for (name, train, test) in splits {
        let tr: Vec<&Sample> = train.iter().filter_map(|&i| samples.get(i)).collect();
        let classes_in_train: BTreeSet<&str> = tr.iter().map(|s| s.class.as_str()).collect();
        let mut te: Vec<&Sample> = Vec::new();
        for s in test.iter().filter_map(|&i| samples.get(i)) {
            if classes_in_train.contains(s.class.as_str()) {
                te.push(s);
            } else {
                *not_evaluable.entry(s.class.clone()).or_insert(0) += 1;
            }
        }
        if te.len() < test.len() {
            eprintln!(
                "{name}: {} test samples of classes absent from its training part are not evaluated",
                test.len() - te.len()
            );
        }
        if classes_in_train.len() < 2 || te.is_empty() {
            tracing::warn!("{name}: fewer than two classes in training or no test sample; skipped");
            continue;
        }
        let model = fit(cfg, &tr, &[], class_names, TrainingInfo::default(), &mut t)?;
        let score_min =
            depthflow_classify::ClassifyConfig::default().score_min(&model.classifier)?;
        let d = predict(&model, &te, score_min, &mut t)?;
        best.extend(d.iter().map(|d| d.best));
        scores.extend(d.iter().map(|d| d.score));
        let p: Vec<i32> = d.iter().map(|d| d.class).collect();
        let acc = p
            .iter()
            .zip(&te)
            .filter(|(p, s)| {
                usize::try_from(**p).ok().and_then(|c| class_names.get(c)) == Some(&s.class)
            })
            .count() as f64
            / te.len().max(1) as f64;
        eprintln!(
            "{name}: {} test samples, accuracy {:.2} %",
            te.len(),
            100.0 * acc
        );
        truth.extend(
            te.iter()
                .map(|s| class_names.iter().position(|c| *c == s.class).unwrap_or(0)),
        );
        preds.extend(p);
    }
    if truth.is_empty() {
        return Err(anyhow!("no fold could be evaluated"));
    }
    Ok(CvResult {
        truth,
        preds,
        best,
        scores,
        timings: t,
        not_evaluable,
    })
}

#[cfg(test)]
mod tests {
    use super::MaskMode;

    #[test]
    fn mask_modes_pick_the_outline_source() {
        // (cropped, has per-pixel instances) -> segment stage?
        let cases = [(false, true), (true, true), (false, false), (true, false)];
        let pick = |m: MaskMode| cases.map(|(c, i)| m.use_segments(c, i));
        // boxes-only data (no instances) always goes through the segment stage
        assert_eq!(pick(MaskMode::Dataset), [false, false, true, true]);
        assert_eq!(pick(MaskMode::Segment), [true, true, true, true]);
        // whole scenes through the segment stage, crops keep their masks
        assert_eq!(pick(MaskMode::Auto), [true, false, true, true]);
    }

    /// The training configuration's descriptor settings reach the patch features the
    /// codebooks are learnt from (they were the library default's, whatever the
    /// configuration said, while the model then described with the configuration's).
    #[test]
    fn collect_describes_with_the_given_configuration() {
        let manifest = crate::launch::default_manifest().unwrap();
        let spec = ["synthetic:4?frames=2".to_string()];
        let run = |cfg: &depthflow_descriptor::DescriptorConfig| {
            let mut t = super::Timings::default();
            super::collect(&spec, None, MaskMode::Auto, &manifest, None, cfg, &mut t).unwrap()
        };
        let full = run(&Default::default());
        let mut cfg = depthflow_descriptor::DescriptorConfig::default();
        cfg.families.kpca = false;
        cfg.curvature = false;
        let lean = run(&cfg);
        assert!(full.len() >= 4, "{} objects", full.len());
        assert_eq!(full.len(), lean.len());
        for (f, l) in full.iter().zip(&lean) {
            assert_eq!(f.pf.kpca.len(), depthflow_descriptor::KPCA_COUNT);
            assert!(l.pf.kpca.is_empty());
            assert_eq!(l.pf.curvatures, [0.0, 0.0]);
            assert_eq!(f.pf.gradient.values, l.pf.gradient.values);
        }
    }
}
