//! The classify process: embeddings in, detections (class, score, box, 3-D centroid) out.

use anyhow::Context;
use clap::Parser;
use depthflow_classify::Classifier;
use depthflow_contract::{Detection, DetectionsHeader, Edge, StageId, VectorsHeader};
use depthflow_model::{Part, StageModelConfig};
use depthflow_runtime::{Stage, StageCli, init_tracing};

#[derive(Parser)]
#[command(name = "depthflow-classify", about = "depthflow classify stage")]
struct Args {
    #[command(flatten)]
    stage: StageCli,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Classify, &args.stage.resolve()?)?;
    let cfg: StageModelConfig = stage.config()?;
    let (meta, classifier): (_, Classifier) =
        cfg.load_part(Part::Classifier).context("classify stage")?;
    classifier
        .validate()
        .context("classify stage: the model's classifier")?;
    if classifier.n_classes() != meta.class_names.len() {
        anyhow::bail!(
            "classify stage: the model has {} class names for {} classes",
            meta.class_names.len(),
            classifier.n_classes()
        );
    }
    let input = stage.input::<f32, VectorsHeader>(Edge::Embeddings)?;
    let output = stage.output::<Detection, DetectionsHeader>(Edge::Detections, 64)?;
    stage.run(&[input.listener()], |stage| {
        while let Some(frame) = input.receive(stage)? {
            let h = *frame.header();
            output.send_with(
                stage,
                &h.frame,
                frame.received_ns,
                h.count as usize,
                |out, dets| {
                    depthflow_classify::classify_into(
                        &classifier,
                        &meta.class_names,
                        &h,
                        frame.payload(),
                        out,
                        dets,
                    )
                },
            )?;
        }
        Ok(())
    })
}
