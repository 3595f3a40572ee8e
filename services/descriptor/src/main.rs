//! The descriptor process: joins clean depth and segments by frame sequence (neither is
//! copied: both samples are held in shared memory until their partner arrives) and publishes
//! one depth-kernel-descriptor vector per object segment.

use anyhow::Context;
use clap::Parser;
use depthflow_contract::{Edge, FrameHeader, SegmentsHeader, StageId, VectorsHeader};
use depthflow_runtime::{Received, Stage, StageCli, init_tracing};
use std::collections::BTreeMap;

#[derive(Parser)]
#[command(name = "depthflow-descriptor", about = "depthflow descriptor stage")]
struct Args {
    #[command(flatten)]
    stage: StageCli,
}

/// Clean-depth samples held while their segments are on the way. Must stay below the edge's
/// `borrowed` limit (4).
const MAX_HELD: usize = 3;

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Descriptor, &args.stage.resolve()?)?;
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
    let mut held_depth: BTreeMap<u64, Received<u16, FrameHeader>> = BTreeMap::new();
    let mut held_segments: BTreeMap<u64, Received<u16, SegmentsHeader>> = BTreeMap::new();
    let mut newest_done: Option<u64> = None;
    let latest = stage.args().qos_in == depthflow_contract::Qos::Latest;
    stage.run(&[segments.listener(), depth.listener()], |stage| {
        loop {
            let mut progressed = false;
            if held_depth.len() < MAX_HELD
                && let Some(d) = depth.receive(stage)?
            {
                held_depth.insert(d.frame().sequence, d);
                progressed = true;
            }
            if held_segments.len() < MAX_HELD
                && let Some(s) = segments.receive(stage)?
            {
                held_segments.insert(s.frame().sequence, s);
                progressed = true;
            }
            // Process every complete pair.
            let ready: Vec<u64> = held_segments
                .keys()
                .filter(|k| held_depth.contains_key(k))
                .copied()
                .collect();
            for seq in ready {
                let (Some(s), Some(d)) = (held_segments.remove(&seq), held_depth.remove(&seq))
                else {
                    continue;
                };
                progressed = true;
                newest_done = Some(newest_done.map_or(seq, |d: u64| d.max(seq)));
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
                output.send_with(stage, &sh.frame, s.received_ns, vectors.len(), |out, v| {
                    out.set_records(&refs, dim, &layout);
                    v.copy_from_slice(&vectors);
                    Ok::<(), std::convert::Infallible>(())
                })?;
            }
            // On `latest` edges a frame lost on one edge leaves its partner behind forever:
            // drop held samples older than the newest completed pair. (On lossless edges
            // every partner arrives, so nothing is dropped.)
            if latest
                && let Some(done) = newest_done
            {
                let before = held_depth.len() + held_segments.len();
                held_depth.retain(|&k, _| k > done);
                held_segments.retain(|&k, _| k > done);
                if held_depth.len() + held_segments.len() != before {
                    progressed = true;
                }
            }
            if !progressed {
                return Ok(());
            }
        }
    })
}
