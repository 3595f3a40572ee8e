//! The graph run in one process, frame by frame: the stage values the stage processes run
//! (`depthflow_runtime::Stage` implementations), held as trait objects and stepped in graph
//! order (`depthflow process`, `features`, `train`, `eval`). Live and offline results are
//! therefore the same bytes, and each stage's time is measured in one place.

use crate::outputs;
use anyhow::{Context, anyhow};
use depthflow_classify::{ClassifyConfig, ClassifyStage};
use depthflow_contract::{
    Detection, DetectionsHeader, Edge, FrameHeader, SegmentRecord, SegmentsHeader, StageId,
    VectorsHeader,
};
use depthflow_descriptor::DescriptorStage;
use depthflow_ingest::Frame;
use depthflow_preprocess::PreprocessStage;
use depthflow_reduce::ReduceStage;
use depthflow_runtime::manifest::Manifest;
use depthflow_runtime::port::{
    CleanDepth, Descriptors, Detections, Embeddings, RawDepth, Segments,
};
use depthflow_runtime::{EdgeStore, OfflineStage, Stage};
use depthflow_segment::SegmentStage;
use std::path::Path;
use std::time::Instant;

/// The model file's concrete type.
pub type DepthflowModel = depthflow_model::Model<
    depthflow_descriptor::DescriptorModel,
    depthflow_reduce::LandmarkIsomap,
    depthflow_classify::Classifier,
>;

/// A stage's `[stage.config]` table parsed as the stage process parses it (unknown keys are
/// errors naming the key and the stage's keys).
pub fn stage_config<T: serde::de::DeserializeOwned>(
    manifest: &Manifest,
    stage: StageId,
) -> anyhow::Result<T> {
    let table = manifest
        .stages
        .iter()
        .find(|s| s.name == stage.name())
        .map(|s| s.config.clone())
        .unwrap_or_default();
    crate::configs::parse(stage, &table)
}

/// Outputs of one frame, as far as the graph was run.
#[derive(Default)]
pub struct FrameOutputs {
    pub clean: Vec<u16>,
    pub segments: Option<(SegmentsHeader, Vec<u16>)>,
    pub descriptors: Option<(VectorsHeader, Vec<f32>)>,
    pub embeddings: Option<(VectorsHeader, Vec<f32>)>,
    pub detections: Option<(DetectionsHeader, Vec<Detection>)>,
}

pub struct Offline {
    /// Preprocess and segment; with a model also descriptor, reduce and classify.
    stages: Vec<Box<dyn OfflineStage>>,
    edges: EdgeStore,
    /// The classify stage's published-score threshold for the model (0 without one).
    pub score_min: f32,
    /// Time in each stage's step, summed over the frames [`Offline::run`] ran.
    pub times: StageTimes,
}

/// Seconds spent per stage of the graph, summed over frames; `ingest_s` (reading and
/// decoding the source's files) is added by the caller, which owns the source.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StageTimes {
    pub frames: u64,
    pub ingest_s: f64,
    pub preprocess_s: f64,
    pub segment_s: f64,
    pub descriptor_s: f64,
    pub reduce_s: f64,
    pub classify_s: f64,
}

impl StageTimes {
    /// Adds `o`'s frames and seconds to these.
    pub fn add(&mut self, o: &StageTimes) {
        self.frames += o.frames;
        for (id, s) in o.by_stage() {
            *self.seconds_mut(id) += s;
        }
    }

    /// The seconds of `stage`.
    pub fn seconds_mut(&mut self, stage: StageId) -> &mut f64 {
        match stage {
            StageId::Ingest | StageId::External => &mut self.ingest_s,
            StageId::Preprocess => &mut self.preprocess_s,
            StageId::Segment => &mut self.segment_s,
            StageId::Descriptor => &mut self.descriptor_s,
            StageId::Reduce => &mut self.reduce_s,
            StageId::Classify => &mut self.classify_s,
        }
    }

    fn by_stage(&self) -> [(StageId, f64); 6] {
        [
            (StageId::Ingest, self.ingest_s),
            (StageId::Preprocess, self.preprocess_s),
            (StageId::Segment, self.segment_s),
            (StageId::Descriptor, self.descriptor_s),
            (StageId::Reduce, self.reduce_s),
            (StageId::Classify, self.classify_s),
        ]
    }

    /// Each stage's name and seconds, in graph order.
    pub fn named(&self) -> [(&'static str, f64); 6] {
        self.by_stage().map(|(id, s)| (id.name(), s))
    }

    /// `s` seconds as milliseconds per frame run.
    pub fn per_frame_ms(&self, s: f64) -> f64 {
        if self.frames > 0 {
            1e3 * s / self.frames as f64
        } else {
            0.0
        }
    }

    /// The totals and, per stage, the mean milliseconds per frame.
    pub fn to_json(&self) -> serde_json::Value {
        let named = self.named();
        let seconds: serde_json::Map<_, _> = named
            .iter()
            .map(|&(n, s)| (n.to_string(), serde_json::json!(s)))
            .collect();
        let per_frame: serde_json::Map<_, _> = named
            .iter()
            .map(|&(n, s)| (n.to_string(), serde_json::json!(self.per_frame_ms(s))))
            .collect();
        serde_json::json!({"frames": self.frames, "seconds": seconds, "ms_per_frame": per_frame})
    }
}

/// A stage's place in graph order.
fn rank(stage: StageId) -> usize {
    StageId::PIPELINE
        .iter()
        .position(|&s| s == stage)
        .unwrap_or(usize::MAX)
}

impl Offline {
    /// The manifest's stages with their `[stage.config]` tables, as the stage processes build
    /// them; descriptor, reduce and classify from `model` (the stage processes load the same
    /// parts from its file).
    pub fn new(manifest: &Manifest, model: Option<DepthflowModel>) -> anyhow::Result<Offline> {
        crate::configs::check_manifest(manifest)?;
        if let Some(s) = manifest.stages.iter().find(|s| s.command.is_some()) {
            return Err(anyhow!(
                "stage `{}` of this manifest is the program {:?}: the offline commands run the \
                 library's stages, not other programs (run that graph with `depthflow up`)",
                s.name,
                s.command.as_deref().unwrap_or_default()
            ));
        }
        let pre = PreprocessStage::new(stage_config(manifest, StageId::Preprocess)?)
            .context("preprocess stage")?;
        let seg = SegmentStage::new(stage_config(manifest, StageId::Segment)?)
            .context("segment stage")?;
        let cls: ClassifyConfig = stage_config(manifest, StageId::Classify)?;
        let mut stages: Vec<Box<dyn OfflineStage>> = vec![Box::new(pre), Box::new(seg)];
        let mut score_min = 0.0;
        if let Some(m) = model {
            score_min = cls.score_min(&m.classifier).context("classify config")?;
            stages.push(Box::new(
                DescriptorStage::from_model(m.descriptor).context("descriptor stage")?,
            ));
            stages.push(Box::new(
                ReduceStage::from_model(m.isomap).context("reduce stage")?,
            ));
            stages.push(Box::new(
                ClassifyStage::from_model(m.classifier, m.class_names, score_min)
                    .context("classify stage")?,
            ));
        }
        Ok(Offline {
            stages,
            edges: EdgeStore::default(),
            score_min,
            times: StageTimes::default(),
        })
    }

    /// Runs one frame up to `until`. Errors name the frame; the caller counts and goes on.
    pub fn run(
        &mut self,
        header: &FrameHeader,
        depth: &[u16],
        until: StageId,
    ) -> anyhow::Result<FrameOutputs> {
        let stem = header.stem();
        self.times.frames += 1;
        self.edges.clear();
        self.edges.put::<RawDepth>(*header, depth.to_vec());
        if rank(until) > rank(StageId::Segment) && self.stages.len() <= 2 {
            return Err(anyhow!("the descriptor stage needs a model (--model FILE)"));
        }
        for stage in self.stages.iter_mut() {
            let id = stage.id();
            if rank(id) > rank(until) {
                break;
            }
            let t0 = Instant::now();
            let r = stage.step(&mut self.edges);
            *self.times.seconds_mut(id) += t0.elapsed().as_secs_f64();
            r.map_err(|e| anyhow!("{stem}: {}: {e:#}", id.name()))?;
        }
        let e = &mut self.edges;
        let clean = match e.take::<CleanDepth>() {
            Some((_, c)) => c,
            None => e.take::<RawDepth>().map(|(_, d)| d).unwrap_or_default(),
        };
        Ok(FrameOutputs {
            clean,
            segments: e.take::<Segments>(),
            descriptors: e.take::<Descriptors>(),
            embeddings: e.take::<Embeddings>(),
            detections: e.take::<Detections>().map(|(h, mut d)| {
                d.truncate(h.count as usize);
                (h, d)
            }),
        })
    }
}

/// Writes the outputs of the last stage run, in the files `up --out` writes.
pub fn write_outputs(
    dir: &Path,
    header: &FrameHeader,
    until: StageId,
    o: &FrameOutputs,
) -> anyhow::Result<()> {
    match until {
        StageId::Ingest => outputs::write_depth(dir, Edge::RawDepth, header, &o.clean),
        StageId::Preprocess => outputs::write_depth(dir, Edge::CleanDepth, header, &o.clean),
        StageId::Segment => {
            let (h, l) = o.segments.as_ref().ok_or_else(|| anyhow!("no segments"))?;
            outputs::write_segments(dir, h, l)
        }
        StageId::Descriptor => {
            let (h, v) = o
                .descriptors
                .as_ref()
                .ok_or_else(|| anyhow!("no descriptors"))?;
            outputs::write_vectors(dir, Edge::Descriptors, h, v)
        }
        StageId::Reduce => {
            let (h, v) = o
                .embeddings
                .as_ref()
                .ok_or_else(|| anyhow!("no embeddings"))?;
            outputs::write_vectors(dir, Edge::Embeddings, h, v)
        }
        StageId::Classify | StageId::External => {
            let (h, d) = o
                .detections
                .as_ref()
                .ok_or_else(|| anyhow!("no detections"))?;
            outputs::write_detections(dir, h, d)
        }
    }
}

/// The header a frame gets on the raw depth edge (sequence = position among the frames the
/// source delivered, as ingest assigns it).
pub fn frame_header(frame: &Frame, sequence: u64) -> FrameHeader {
    let mut h = frame.header;
    h.sequence = sequence;
    h
}

/// Object segments of a frame (planes left out).
pub fn objects(h: &SegmentsHeader) -> impl Iterator<Item = (usize, &SegmentRecord)> {
    h.segments()
        .iter()
        .enumerate()
        .filter(|(_, s)| s.kind == depthflow_contract::SEGMENT_OBJECT)
}

/// The object segment a labelled recording (`?label=`) names: the one whose box centre lies
/// nearest the image centre, where the camera is pointed, the larger on ties (the rule of the
/// segment stage's turntable mode, `single_object`).
pub fn centred_object(h: &SegmentsHeader) -> Option<usize> {
    let (cu, cv) = (h.frame.width as f64 * 0.5, h.frame.height as f64 * 0.5);
    let d = |s: &SegmentRecord| {
        let du = (s.bbox.x0 + s.bbox.x1) as f64 * 0.5 - cu;
        let dv = (s.bbox.y0 + s.bbox.y1) as f64 * 0.5 - cv;
        du * du + dv * dv
    };
    objects(h)
        .min_by(|(ia, a), (ib, b)| {
            d(a).total_cmp(&d(b))
                .then(b.pixel_count.cmp(&a.pixel_count))
                .then(ia.cmp(ib))
        })
        .map(|(i, _)| i)
}

/// The object segment that best matches a labelled object by `score` (its mask or box IoU
/// with segment `i`), when that reaches 0.5; ties go to the later segment. `train` samples
/// this segment for the object, and `eval` scores what the graph called it.
pub fn best_match(
    h: &SegmentsHeader,
    score: impl Fn(usize, &SegmentRecord) -> f64,
) -> Option<usize> {
    objects(h)
        .map(|(i, s)| (score(i, s), i))
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .filter(|&(v, _)| v >= 0.5)
        .map(|(_, i)| i)
}
