//! The preprocess process: raw depth in, hole-filled and low-pass filtered depth out.

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run::<depthflow_preprocess::PreprocessStage>()
}
