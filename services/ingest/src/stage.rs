//! The ingest stage: reads a source and publishes raw depth frames (and, for sources with
//! per-pixel ground truth, the ground truth on its side service).

use crate::{GroundTruth, Source, SourceOptions};
use anyhow::Context;
use depthflow_contract::{
    Edge, FLAG_HAS_GROUND_TRUTH, FrameHeader, GroundTruthHeader, GroundTruthObject, MAX_GT_PLANES,
    MAX_SEGMENTS, StageId,
};
use depthflow_runtime::{Output, Pacer, SourceStage, StageProcess, mono_ns, wall_ns};

/// The ingest stage's configuration. `depthflow up` fills it from the manifest's
/// `[stage.config]`, `pipeline.source` and its own flags (`--source`, `--frames`, `--loop`,
/// `--rate`, `--realtime`, `--depth-scale`), and sets `first_sequence` when it restarts a
/// killed source. Unknown keys are errors (`up` checks the manifest's table before anything
/// starts), so a key put there by mistake is not ignored.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// Source spec `FORMAT:PATH[?k=v&...]`.
    pub source: String,
    /// Publish this many frames, then finish.
    pub frames: Option<u64>,
    /// Start the source again at its end.
    #[serde(rename = "loop")]
    pub looping: bool,
    /// `max` (as fast as downstream takes) or frames per second (a string or a number).
    #[serde(deserialize_with = "rate")]
    pub rate: Option<String>,
    /// Pace by the recording's own time stamps.
    pub realtime: bool,
    /// Metres per count for `images:` sources.
    pub depth_scale: Option<f64>,
    /// The first frame's sequence: the launcher restarting a killed source passes the next
    /// one, and a recording goes on from that position too (modulo its length).
    pub first_sequence: u64,
}

/// `rate = "max"`, `rate = "30"` and `rate = 30` alike.
fn rate<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Rate {
        Text(String),
        Int(i64),
        Float(f64),
    }
    Ok(Some(match <Rate as serde::Deserialize>::deserialize(d)? {
        Rate::Text(s) => s,
        Rate::Int(i) => i.to_string(),
        Rate::Float(f) => f.to_string(),
    }))
}

pub struct IngestStage {
    config: IngestConfig,
    source: Box<dyn Source>,
    output: Output<u16, FrameHeader>,
    truth: Output<u16, GroundTruthHeader>,
    pacer: Pacer,
    sequence: u64,
    in_pass: u64,
}

impl SourceStage for IngestStage {
    const ID: StageId = StageId::Ingest;
    type Config = IngestConfig;

    fn new(config: IngestConfig, process: &StageProcess) -> anyhow::Result<Self> {
        if config.source.is_empty() {
            anyhow::bail!("no source: set `source = \"FORMAT:PATH\"` (up: --source)");
        }
        let opts = SourceOptions {
            depth_scale: config.depth_scale,
        };
        let mut source = crate::open(&config.source, &opts)
            .with_context(|| format!("open source {}", config.source))?;
        let output = process.output::<u16, FrameHeader>(Edge::RawDepth, 640 * 480)?;
        let truth = process.output::<u16, GroundTruthHeader>(Edge::GroundTruth, 640 * 480)?;
        let pacer = Pacer::new(config.rate.as_deref(), config.realtime)?;
        let sequence = config.first_sequence;
        let in_pass = crate::resume(source.as_mut(), sequence, config.looping);
        Ok(IngestStage {
            source,
            output,
            truth,
            pacer,
            sequence,
            in_pass,
            config,
        })
    }

    fn produce(&mut self, stage: &mut StageProcess) -> anyhow::Result<bool> {
        if self.config.frames.is_some_and(|n| self.sequence >= n) {
            return Ok(false);
        }
        let t0 = mono_ns();
        let frame = match self.source.next_frame() {
            None => {
                if self.config.looping && self.in_pass > 0 && self.source.rewind() {
                    self.in_pass = 0;
                    self.pacer.restart();
                    return Ok(true);
                }
                return Ok(false);
            }
            Some(Err(crate::SourceError::Idle)) => return Ok(true),
            Some(Err(e)) => {
                tracing::warn!("skipped: {e}");
                stage.stats_mut().rejected += 1;
                return Ok(true);
            }
            Some(Ok(f)) => f,
        };
        self.in_pass += 1;
        let mut header = frame.header;
        if let Err(e) = header.validate_depth(frame.depth.len()) {
            tracing::warn!("skipped {}: {e}", header.stem());
            stage.stats_mut().rejected += 1;
            return Ok(true);
        }
        // Pacing is the source's idle time, not work: a frame counts as captured when the
        // pacer releases it, minus the time spent reading it. Otherwise a 15 Hz replay would
        // add up to 66 ms of sleep to the ingest latency and to every end-to-end figure.
        let read_ns = mono_ns().saturating_sub(t0);
        if !self.pacer.wait(stage, frame.meta.timestamp_ns) {
            return Ok(false);
        }
        // A live sensor knows when the frame arrived; a file is captured when it is read.
        let t0 = match header.capture_mono_ns {
            0 => mono_ns().saturating_sub(read_ns),
            arrived => arrived,
        };
        header.sequence = self.sequence;
        // A frame from another host was captured before it arrived here.
        header.capture_mono_ns = t0.saturating_sub(frame.meta.capture_age_ns.unwrap_or(0));
        if header.capture_wall_ns == 0 {
            header.capture_wall_ns = wall_ns();
        }
        if let Some(gt) = &frame.truth {
            header.flags |= FLAG_HAS_GROUND_TRUTH;
            if let Some(instance) = &gt.instance {
                let gh = ground_truth_header(&header, gt);
                // A side service, not a frame of the stream: not counted in the stats.
                self.truth
                    .send_untracked(&header, instance.len(), |h, out| {
                        let frame = h.frame;
                        *h = gh;
                        h.frame = frame;
                        out.copy_from_slice(instance);
                    })?;
            }
        }
        self.output
            .send_with(stage, &header, t0, frame.depth.len(), |_, out| {
                out.copy_from_slice(&frame.depth);
                Ok::<(), std::convert::Infallible>(())
            })?;
        self.sequence += 1;
        Ok(true)
    }
}

/// The contract's fixed-size form of a frame's ground truth (objects beyond
/// [`MAX_SEGMENTS`] and planes beyond [`MAX_GT_PLANES`] are left out).
pub fn ground_truth_header(frame: &FrameHeader, gt: &GroundTruth) -> GroundTruthHeader {
    let mut h = GroundTruthHeader {
        frame: *frame,
        ..Default::default()
    };
    for (slot, o) in h
        .objects
        .iter_mut()
        .zip(gt.objects.iter().take(MAX_SEGMENTS))
    {
        let mut g = GroundTruthObject {
            instance: o.instance as u32,
            class_id: depthflow_synth::class_id(&o.class_name).unwrap_or(-1),
            bbox: o.bbox,
            center: o.center.unwrap_or_default(),
            size: o.size.unwrap_or_default(),
            yaw: o.yaw.unwrap_or_default(),
            ..Default::default()
        };
        depthflow_contract::write_fixed_str(&mut g.class_name, &o.class_name);
        *slot = g;
        h.object_count += 1;
    }
    for (i, p) in gt.planes.iter().take(MAX_GT_PLANES).enumerate() {
        h.planes[i] = p.coeffs.map(|c| c as f32);
        h.plane_kinds[i] = match p.kind.as_str() {
            "floor" => 0,
            "table" => 1,
            _ => 2,
        };
        h.plane_count += 1;
    }
    h
}
