//! The preprocess stage: raw depth in, hole-filled and low-pass filtered depth out. The same
//! value runs in the stage process and in the offline commands.

use crate::{PreprocessConfig, Preprocessor};
use depthflow_contract::{FrameHeader, StageId};
use depthflow_runtime::port::{CleanDepth, Frame, RawDepth};

pub struct PreprocessStage {
    pre: Preprocessor,
}

impl depthflow_runtime::Stage for PreprocessStage {
    const ID: StageId = StageId::Preprocess;
    type Config = PreprocessConfig;
    type Input = RawDepth;
    type Output = CleanDepth;

    fn new(config: PreprocessConfig) -> anyhow::Result<Self> {
        config.validate()?;
        Ok(PreprocessStage {
            pre: Preprocessor::new(config),
        })
    }

    fn output_len(&mut self, input: &Frame<'_, RawDepth>) -> anyhow::Result<usize> {
        Ok(input.frame().pixel_count())
    }

    fn process(
        &mut self,
        input: Frame<'_, RawDepth>,
        _header: &mut FrameHeader,
        output: &mut [u16],
    ) -> anyhow::Result<()> {
        let h = input.frame();
        self.pre.process(h.width, h.height, input.payload, output)?;
        Ok(())
    }
}
