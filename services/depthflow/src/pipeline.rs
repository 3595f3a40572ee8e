//! The graph run in one process, frame by frame, calling exactly the library functions the
//! stage processes call (`depthflow process`, `features`, `train`, `eval`). Live and offline
//! results are therefore the same bytes.

use crate::outputs;
use anyhow::{Context, anyhow};
use depthflow_classify::{ClassifyConfig, classify_into};
use depthflow_contract::{
    Detection, DetectionsHeader, Edge, FrameHeader, SegmentRecord, SegmentsHeader, StageId,
    VectorsHeader,
};
use depthflow_descriptor::{Extractor, describe_frame};
use depthflow_ingest::Frame;
use depthflow_preprocess::{PreprocessConfig, Preprocessor};
use depthflow_reduce::embed_into;
use depthflow_runtime::manifest::Manifest;
use depthflow_segment::{SegmentConfig, Segmenter, segment_into};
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
    pub preprocessor: Preprocessor,
    pub segmenter: Segmenter,
    pub extractor: Option<Extractor>,
    pub model: Option<DepthflowModel>,
    /// The classify stage's published-score threshold for `model`.
    pub score_min: f32,
    /// Time in each stage's library call, summed over the frames [`Offline::run`] ran.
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
        self.ingest_s += o.ingest_s;
        self.preprocess_s += o.preprocess_s;
        self.segment_s += o.segment_s;
        self.descriptor_s += o.descriptor_s;
        self.reduce_s += o.reduce_s;
        self.classify_s += o.classify_s;
    }

    /// Each stage's name and seconds, in graph order.
    pub fn named(&self) -> [(&'static str, f64); 6] {
        [
            ("ingest", self.ingest_s),
            ("preprocess", self.preprocess_s),
            ("segment", self.segment_s),
            ("descriptor", self.descriptor_s),
            ("reduce", self.reduce_s),
            ("classify", self.classify_s),
        ]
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

impl Offline {
    pub fn new(manifest: &Manifest, model: Option<DepthflowModel>) -> anyhow::Result<Offline> {
        crate::configs::check_manifest(manifest)?;
        let pre: PreprocessConfig = stage_config(manifest, StageId::Preprocess)?;
        let seg: SegmentConfig = stage_config(manifest, StageId::Segment)?;
        let cls: ClassifyConfig = stage_config(manifest, StageId::Classify)?;
        let extractor = match &model {
            Some(m) => Some(Extractor::new(m.descriptor.clone())?),
            None => None,
        };
        let score_min = match &model {
            Some(m) => cls.score_min(&m.classifier).context("classify config")?,
            None => 0.0,
        };
        Ok(Offline {
            preprocessor: Preprocessor::new(pre),
            segmenter: Segmenter::new(seg),
            extractor,
            model,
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
        let mut out = FrameOutputs::default();
        self.times.frames += 1;
        if until == StageId::Ingest {
            out.clean = depth.to_vec();
            return Ok(out);
        }
        let t0 = Instant::now();
        out.clean = vec![0u16; header.pixel_count()];
        let r = self
            .preprocessor
            .process(header.width, header.height, depth, &mut out.clean);
        self.times.preprocess_s += t0.elapsed().as_secs_f64();
        r.map_err(|e| anyhow!("{stem}: preprocess: {e}"))?;
        if until == StageId::Preprocess {
            return Ok(out);
        }
        let mut sh = SegmentsHeader {
            frame: *header,
            ..Default::default()
        };
        let t0 = Instant::now();
        let mut labels = vec![0u16; header.pixel_count()];
        let r = segment_into(
            &mut self.segmenter,
            header,
            &out.clean,
            &mut sh,
            &mut labels,
        );
        self.times.segment_s += t0.elapsed().as_secs_f64();
        r.map_err(|e| anyhow!("{stem}: segment: {e}"))?;
        out.segments = Some((sh, labels));
        if until == StageId::Segment {
            return Ok(out);
        }
        let ex = self
            .extractor
            .as_ref()
            .ok_or_else(|| anyhow!("the descriptor stage needs a model (--model FILE)"))?;
        let (sh, labels) = out
            .segments
            .as_ref()
            .ok_or_else(|| anyhow!("no segments"))?;
        let t0 = Instant::now();
        let (refs, vectors) = describe_frame(ex, header, &out.clean, labels, sh.segments());
        self.times.descriptor_s += t0.elapsed().as_secs_f64();
        let mut vh = VectorsHeader {
            frame: *header,
            ..Default::default()
        };
        vh.set_records(&refs, ex.model().dim(), &ex.model().layout());
        out.descriptors = Some((vh, vectors));
        if until == StageId::Descriptor {
            return Ok(out);
        }
        let model = self.model.as_ref().ok_or_else(|| anyhow!("no model"))?;
        let (vh, vectors) = out
            .descriptors
            .as_ref()
            .ok_or_else(|| anyhow!("no descriptors"))?;
        let mut eh = VectorsHeader {
            frame: *header,
            ..Default::default()
        };
        let t0 = Instant::now();
        let mut emb = vec![0f32; vh.count as usize * model.isomap.out_dim()];
        let r = embed_into(&model.isomap, vh, vectors, &mut eh, &mut emb);
        self.times.reduce_s += t0.elapsed().as_secs_f64();
        r.map_err(|e| anyhow!("{stem}: reduce: {e}"))?;
        out.embeddings = Some((eh, emb));
        if until == StageId::Reduce {
            return Ok(out);
        }
        let (eh, emb) = out
            .embeddings
            .as_ref()
            .ok_or_else(|| anyhow!("no embeddings"))?;
        let mut dh = DetectionsHeader {
            frame: *header,
            ..Default::default()
        };
        let t0 = Instant::now();
        let mut dets = vec![Detection::default(); eh.count as usize];
        let r = classify_into(
            &model.classifier,
            &model.class_names,
            self.score_min,
            eh,
            emb,
            &mut dh,
            &mut dets,
        );
        self.times.classify_s += t0.elapsed().as_secs_f64();
        r.map_err(|e| anyhow!("{stem}: classify: {e}"))?;
        dets.truncate(dh.count as usize);
        out.detections = Some((dh, dets));
        Ok(out)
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
