//! The reduce stage's per-frame step, shared by the live process and the offline commands.

use crate::{LandmarkIsomap, ReduceError};
use depthflow_contract::VectorsHeader;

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
