//! The ingest process: reads a source and publishes raw depth frames (and, for sources with
//! per-pixel ground truth, the ground truth on the side service).

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run_source::<depthflow_ingest::IngestStage>()
}
