//! The reduce stage's per-frame step, shared by the live process and the offline commands.

use crate::{LandmarkIsomap, ReduceError};
use depthflow_contract::{StageId, VectorsHeader};
use depthflow_model::{Part, StageModelConfig};
use depthflow_runtime::Stage;
use depthflow_runtime::port::{Descriptors, Embeddings, Frame};

/// Embeds every descriptor row of `input` into `out_data` (a loaned sample in the live
/// stage: `count * components` values) and copies the segment references into `out`, each
/// with its novelty (see [`LandmarkIsomap::transform_into`]).
pub fn embed_into(
    isomap: &LandmarkIsomap,
    input: &VectorsHeader,
    data: &[f32],
    out: &mut VectorsHeader,
    out_data: &mut [f32],
) -> Result<(), ReduceError> {
    let (d, k) = (isomap.dim(), isomap.out_dim());
    let n = input.count as usize;
    if n > 0 && input.dim as usize != d {
        return Err(ReduceError::DimMismatch {
            expected: d,
            got: input.dim as usize,
        });
    }
    out.set_records(input.records(), k, &[]);
    for (i, r) in out.records.iter_mut().take(n).enumerate() {
        let (Some(x), Some(y)) = (
            data.get(i * d..(i + 1) * d),
            out_data.get_mut(i * k..(i + 1) * k),
        ) else {
            return Err(ReduceError::DimMismatch {
                expected: n * d,
                got: data.len(),
            });
        };
        r.novelty = isomap.transform_into(x, y)?;
    }
    Ok(())
}

/// The reduce stage: descriptors in, Isomap embeddings out (out of sample, by landmarks).
/// The same value runs in the stage process and in the offline commands.
pub struct ReduceStage {
    isomap: LandmarkIsomap,
}

impl ReduceStage {
    /// The stage for a model's Isomap (the model file's, or one in memory), checked.
    pub fn from_model(isomap: LandmarkIsomap) -> anyhow::Result<Self> {
        isomap
            .validate()
            .map_err(|e| anyhow::anyhow!("the model's isomap: {e}"))?;
        Ok(ReduceStage { isomap })
    }
}

impl Stage for ReduceStage {
    const ID: StageId = StageId::Reduce;
    type Config = StageModelConfig;
    type Input = Descriptors;
    type Output = Embeddings;

    fn new(config: StageModelConfig) -> anyhow::Result<Self> {
        let (_, isomap): (_, LandmarkIsomap) = config.load_part(Part::Isomap)?;
        Self::from_model(isomap)
    }

    fn output_hint(&self) -> usize {
        64 * self.isomap.out_dim()
    }

    fn output_len(&mut self, input: &Frame<'_, Descriptors>) -> anyhow::Result<usize> {
        Ok(input.header.count as usize * self.isomap.out_dim())
    }

    fn process(
        &mut self,
        input: Frame<'_, Descriptors>,
        header: &mut VectorsHeader,
        output: &mut [f32],
    ) -> anyhow::Result<()> {
        embed_into(&self.isomap, input.header, input.payload, header, output)?;
        Ok(())
    }
}
