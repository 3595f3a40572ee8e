//! The segment process: clean depth in, label image and segment table out.

fn main() -> anyhow::Result<()> {
    depthflow_runtime::run::<depthflow_segment::SegmentStage>()
}
