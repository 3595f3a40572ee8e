//! The descriptor process: segments joined with their clean depth by frame sequence (neither
//! is copied), one depth-kernel-descriptor vector per object segment out.

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run::<depthflow_descriptor::DescriptorStage>()
}
