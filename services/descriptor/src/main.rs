//! The descriptor process: joins clean depth and segments by frame sequence (neither is
//! copied: both samples are held in shared memory until their partner arrives) and publishes
//! one depth-kernel-descriptor vector per object segment.

use anyhow::Context;
use clap::Parser;
use depthflow_contract::{Edge, FrameHeader, SegmentsHeader, StageId, VectorsHeader};
use depthflow_runtime::{Received, Stage, StageArgs, init_tracing};
use std::collections::BTreeMap;

#[derive(Parser)]
#[command(name = "depthflow-descriptor", about = "depthflow descriptor stage")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
}

/// Clean-depth samples held while their segments are on the way. Must stay below the edge's
/// `borrowed` limit (4).
const MAX_HELD: usize = 3;

/// A held sample whose partner was lost (a segment process killed with the frame in hand)
/// waits for ever; enough of them fill the hold, the stage stops taking depth and the graph
/// stands still. A full hold in which no pair has completed for this long is taken for such
/// a stall: the held samples older than the newest completed pair (or the oldest one) are
/// dropped and counted as rejected. (Replicas upstream deliver out of order, and a slow one
/// may keep a partner waiting for a while: a time, not the order, tells a lost one.)
const STALL_NS: u64 = 2_000_000_000;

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
    let mut held_depth: BTreeMap<u64, Received<u16, FrameHeader>> = BTreeMap::new();
    let mut held_segments: BTreeMap<u64, Received<u16, SegmentsHeader>> = BTreeMap::new();
    let mut newest_done: Option<u64> = None;
    let mut last_pair_ns = depthflow_runtime::mono_ns();
    let latest = args.stage.qos_in == depthflow_contract::Qos::Latest;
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
                last_pair_ns = depthflow_runtime::mono_ns();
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
            // drop held samples older than the newest completed pair.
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
            let full = held_depth.len() >= MAX_HELD || held_segments.len() >= MAX_HELD;
            let now = depthflow_runtime::mono_ns();
            if !latest && full && now.saturating_sub(last_pair_ns) > STALL_NS {
                let before = held_depth.len() + held_segments.len();
                let oldest = held_depth
                    .keys()
                    .chain(held_segments.keys())
                    .min()
                    .copied()
                    .unwrap_or(0);
                let done = newest_done.filter(|&d| d > oldest).unwrap_or(oldest + 1);
                held_depth.retain(|&k, _| k >= done);
                held_segments.retain(|&k, _| k >= done);
                let dropped = before - held_depth.len() - held_segments.len();
                tracing::warn!(
                    "no pair for {:.1} s with the hold full: {dropped} held sample(s) whose \
                     partner never came dropped",
                    now.saturating_sub(last_pair_ns) as f64 / 1e9
                );
                stage.stats_mut().rejected += dropped as u64;
                last_pair_ns = now;
                progressed = true;
            }
            if !progressed {
                return Ok(());
            }
        }
    })
}
