//! The descriptor process: joins clean depth and segments by frame sequence (both samples
//! are held in shared memory until their partner arrives; a partner more than three frames
//! late is copied out, so the join never stops taking either input; see
//! [`depthflow_runtime::Joined`]) and publishes one depth-kernel-descriptor vector per
//! object segment.

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run::<depthflow_descriptor::DescriptorStage>()
}
