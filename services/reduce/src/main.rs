//! The reduce process: descriptors in, Isomap embeddings out (out-of-sample, by landmarks).

use anyhow::Context;
use clap::Parser;
use depthflow_contract::{Edge, StageId, VectorsHeader};
use depthflow_model::{Part, StageModelConfig};
use depthflow_reduce::LandmarkIsomap;
use depthflow_runtime::{Stage, StageCli, init_tracing};

#[derive(Parser)]
#[command(name = "depthflow-reduce", about = "depthflow reduce stage")]
struct Args {
    #[command(flatten)]
    stage: StageCli,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Reduce, &args.stage.resolve()?)?;
    let cfg: StageModelConfig = stage.config()?;
    let (_, isomap): (_, LandmarkIsomap) = cfg.load_part(Part::Isomap).context("reduce stage")?;
    isomap
        .validate()
        .context("reduce stage: the model's isomap")?;
    let isomap = &isomap;
    let input = stage.input::<f32, VectorsHeader>(Edge::Descriptors)?;
    let output = stage.output::<f32, VectorsHeader>(Edge::Embeddings, 64 * isomap.out_dim())?;
    stage.run(&[input.listener()], |stage| {
        while let Some(frame) = input.receive(stage)? {
            let h = *frame.header();
            let n = h.count as usize * isomap.out_dim();
            output.send_with(stage, &h.frame, frame.received_ns, n, |out, emb| {
                depthflow_reduce::embed_into(isomap, &h, frame.payload(), out, emb)
            })?;
        }
        Ok(())
    })
}
