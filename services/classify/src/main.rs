//! The classify process: embeddings in, detections (class, score, box, 3-D centroid) out.

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run::<depthflow_classify::ClassifyStage>()
}
