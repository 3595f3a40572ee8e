//! The descriptor process: joins clean depth and segments by frame sequence (both samples
//! are held in shared memory until their partner arrives; a partner more than three frames
//! late is copied out, so the join never stops taking either input) and publishes one
//! depth-kernel-descriptor vector per object segment.

use anyhow::Context;
use clap::Parser;
use depthflow_contract::{Edge, FrameHeader, SegmentsHeader, StageId, VectorsHeader};
use depthflow_runtime::{Held, Join, Stage, StageArgs, init_tracing};

#[derive(Parser)]
#[command(name = "depthflow-descriptor", about = "depthflow descriptor stage")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
}

/// The join of segments and clean depth: see [`depthflow_runtime::Join`]. Three samples per
/// input stay in shared memory (the edges' `borrowed` limit is 4), later partners are copied
/// out. Two depth frames ahead of the newest pair hold the input back: the descriptor is the
/// slowest stage, so that (and the queue of 4) keeps its segments queue full, and a killed
/// descriptor loses no more than what it holds and its queues. 64 frames bound each side when
/// one input stops (8 replicas upstream, each a queue of 4 and a frame in hand, stay below).
/// A partner lost with a killed upstream process is dropped once 32 pairs have completed
/// since it came; a real one is never that far behind (a replica holding a frame stops its
/// lossless publisher four frames later).
const JOIN: depthflow_runtime::JoinLimits = depthflow_runtime::JoinLimits {
    max_shared: 3,
    max_ahead: 2,
    max_held: 64,
    overtaken: 32,
};

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Descriptor, &args.stage)?;
    let cfg: depthflow_model::StageModelConfig = stage.config()?;
    let (_, dm): (_, depthflow_descriptor::DescriptorModel) = cfg
        .load_part(depthflow_model::Part::Descriptor)
        .context("descriptor stage")?;
    let extractor = depthflow_descriptor::Extractor::new(dm).context("descriptor stage")?;
    let dim = extractor.model().dim();
    let layout = extractor.model().layout();
    let segments = stage.input::<u16, SegmentsHeader>(Edge::Segments)?;
    let depth = stage.side_input::<u16, FrameHeader>(Edge::CleanDepth)?;
    let output = stage.output::<f32, VectorsHeader>(Edge::Descriptors, 64 * dim)?;
    let mut join: Join<Held<u16, SegmentsHeader>, Held<u16, FrameHeader>> = Join::new(JOIN);
    let latest = args.stage.qos_in == depthflow_contract::Qos::Latest;
    stage.run(&[segments.listener(), depth.listener()], |stage| {
        loop {
            let mut progressed = false;
            let mut dropped = Vec::new();
            if join.wants_a()
                && let Some(s) = segments.receive(stage)?
            {
                dropped.extend(join.push_a(s.frame().sequence, s.into()));
                progressed = true;
            }
            if join.wants_b()
                && let Some(d) = depth.receive(stage)?
            {
                dropped.extend(join.push_b(d.frame().sequence, d.into()));
                progressed = true;
            }
            while let Some((seq, s, d)) = join.next_pair() {
                progressed = true;
                let sh = *s.header();
                if let Err(e) = sh.validate_labels(s.payload()) {
                    tracing::warn!(sequence = seq, stem = %sh.frame.stem(), "rejected segments: {e}");
                    stage.stats_mut().rejected += 1;
                    continue;
                }
                if d.frame().pixel_count() != sh.frame.pixel_count() {
                    tracing::warn!(sequence = seq, "depth and labels differ in size");
                    stage.stats_mut().rejected += 1;
                    continue;
                }
                let (refs, vectors) = depthflow_descriptor::describe_frame(
                    &extractor,
                    d.frame(),
                    d.payload(),
                    s.payload(),
                    sh.segments(),
                );
                output.send_with(stage, &sh.frame, s.received_ns(), vectors.len(), |out, v| {
                    out.set_records(&refs, dim, &layout);
                    v.copy_from_slice(&vectors);
                    Ok::<(), std::convert::Infallible>(())
                })?;
            }
            if !dropped.is_empty() {
                tracing::warn!(
                    sequences = ?dropped,
                    "join full ({} held): the oldest waiting sample(s) dropped",
                    JOIN.max_held
                );
            }
            // On `latest` edges a frame lost on one input leaves its partner behind for ever.
            let overtaken = if latest {
                join.drop_overtaken()
            } else {
                Vec::new()
            };
            let expired = join.expire();
            if !expired.is_empty() {
                tracing::warn!(
                    sequences = ?expired,
                    "no partner while {} newer frames paired: dropped",
                    JOIN.overtaken
                );
            }
            let lost = dropped.len() + overtaken.len() + expired.len();
            if lost > 0 {
                stage.stats_mut().rejected += lost as u64;
            }
            if !progressed {
                return Ok(());
            }
        }
    })
}
