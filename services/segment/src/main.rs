//! The segment process: clean depth in, label image and segment table out.

use clap::Parser;
use depthflow_contract::{Edge, FrameHeader, SegmentsHeader, StageId};
use depthflow_runtime::{Stage, StageCli, init_tracing};
use depthflow_segment::{SegmentConfig, Segmenter};

#[derive(Parser)]
#[command(name = "depthflow-segment", about = "depthflow segment stage")]
struct Args {
    #[command(flatten)]
    stage: StageCli,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Segment, &args.stage.resolve()?)?;
    let mut segmenter = Segmenter::new(stage.config::<SegmentConfig>()?);
    let input = stage.input::<u16, FrameHeader>(Edge::CleanDepth)?;
    let output = stage.output::<u16, SegmentsHeader>(Edge::Segments, 640 * 480)?;
    stage.run(&[input.listener()], |stage| {
        while let Some(frame) = input.receive(stage)? {
            let h = *frame.frame();
            output.send_with(
                stage,
                &h,
                frame.received_ns,
                h.pixel_count(),
                |out, labels| {
                    depthflow_segment::segment_into(
                        &mut segmenter,
                        &h,
                        frame.payload(),
                        out,
                        labels,
                    )
                },
            )?;
        }
        Ok(())
    })
}
