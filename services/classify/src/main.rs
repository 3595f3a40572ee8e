//! The classify process: embeddings in, detections (class, score, box, 3-D centroid) out.

use anyhow::Context;
use clap::Parser;
use depthflow_classify::{Classifier, ClassifyConfig};
use depthflow_contract::{Detection, DetectionsHeader, Edge, StageId, VectorsHeader};
use depthflow_model::Part;
use depthflow_runtime::{Stage, StageArgs, init_tracing};

#[derive(Parser)]
#[command(name = "depthflow-classify", about = "depthflow classify stage")]
struct Args {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() -> anyhow::Result<()> {
    init_tracing();
    let args = Args::parse();
    let mut stage = Stage::new(StageId::Classify, &args.stage)?;
    let cfg: ClassifyConfig = stage.config()?;
    let (meta, classifier): (_, Classifier) = cfg
        .model_config()
        .load_part(Part::Classifier)
        .context("classify stage")?;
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
    let score_min = cfg.score_min(&classifier).context("classify stage")?;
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
                        score_min,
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
