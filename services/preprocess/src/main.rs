//! The preprocess process: raw depth in, hole-filled and low-pass filtered depth out.

use clap::Parser;
use depthflow_contract::{Edge, FrameHeader, StageId};
use depthflow_preprocess::{PreprocessConfig, Preprocessor};
use depthflow_runtime::{Stage, StageCli, init_tracing};

#[derive(Parser)]
#[command(name = "depthflow-preprocess", about = "depthflow preprocess stage")]
struct Args {
    #[command(flatten)]
    stage: StageCli,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Preprocess, &args.stage.resolve()?)?;
    let mut pre = Preprocessor::new(stage.config::<PreprocessConfig>()?);
    let input = stage.input::<u16, FrameHeader>(Edge::RawDepth)?;
    let output = stage.output::<u16, FrameHeader>(Edge::CleanDepth, 640 * 480)?;
    stage.run(&[input.listener()], |stage| {
        while let Some(frame) = input.receive(stage)? {
            let h = *frame.frame();
            output.send_with(stage, &h, frame.received_ns, h.pixel_count(), |_, out| {
                pre.process(h.width, h.height, frame.payload(), out)
                    .map(|_| ())
            })?;
        }
        Ok(())
    })
}
