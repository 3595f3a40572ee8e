//! The reduce process: descriptors in, Isomap embeddings out (out of sample, by landmarks).

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run::<depthflow_reduce::ReduceStage>()
}
