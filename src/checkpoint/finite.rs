//! Refusing weights that hold NaN or infinity. One such value in an early
//! convolution collapses every disparity without an error, so a checkpoint
//! must say so at load unless the caller insists.

use std::path::Path;

use candle_core::{DType, Device, Storage, Tensor};
use rayon::prelude::*;

use super::weights::StateDict;
use crate::error::{Error, Result};
use crate::message::cut_list;

/// The non-finite values of one tensor.
struct NonFinite {
    name: String,
    nan: usize,
    inf: usize,
    of: usize,
}

/// Refuses `tensors` if any float32 tensor holds a NaN or an infinity,
/// naming the tensors (the first few, then a count) and their counts.
pub fn check_finite(path: &Path, tensors: &StateDict) -> Result<()> {
    let mut bad = tensors
        .par_iter()
        .filter(|(_, t)| t.dtype() == DType::F32)
        .map(|(name, t)| Ok(count(t)?.map(|(nan, inf)| nonfinite(name, nan, inf, t))))
        .filter_map(|r| r.transpose())
        .collect::<Result<Vec<NonFinite>>>()?;
    if bad.is_empty() {
        return Ok(());
    }
    bad.sort_by(|a, b| a.name.cmp(&b.name));
    let each: Vec<String> = bad
        .iter()
        .map(|b| {
            format!(
                "{} holds {} NaN and {} inf of {} values",
                b.name, b.nan, b.inf, b.of
            )
        })
        .collect();
    Err(Error::weights(
        path,
        format!(
            "{} non-finite weights, which give wrong disparities without an error: {} \
             (allow_nonfinite loads them anyway)",
            match bad.len() {
                1 => "1 tensor holds".to_owned(),
                n => format!("{n} tensors hold"),
            },
            cut_list(&each, "; ")
        ),
    ))
}

fn nonfinite(name: &str, nan: usize, inf: usize, t: &Tensor) -> NonFinite {
    NonFinite {
        name: name.to_owned(),
        nan,
        inf,
        of: t.elem_count(),
    }
}

/// (NaN, inf) counts of a float32 tensor, or `None` when all are finite.
fn count(t: &Tensor) -> Result<Option<(usize, usize)>> {
    let (storage, layout) = t.storage_and_layout();
    let counts = match (&*storage, layout.contiguous_offsets()) {
        // A loaded tensor is contiguous on the CPU: read it in place.
        (Storage::Cpu(cpu), Some((start, end))) => count_slice(&cpu.as_slice::<f32>()?[start..end]),
        _ => {
            drop(storage);
            let flat = t.to_device(&Device::Cpu)?.flatten_all()?.to_vec1::<f32>()?;
            count_slice(&flat)
        }
    };
    Ok(counts)
}

fn count_slice(values: &[f32]) -> Option<(usize, usize)> {
    // The common case, all finite, costs one pass: a fold without an early
    // exit per chunk, which the compiler vectorises.
    let finite = |c: &[f32]| c.iter().fold(true, |ok, v| ok & v.is_finite());
    if values.chunks(4096).all(finite) {
        return None;
    }
    let nan = values.iter().filter(|v| v.is_nan()).count();
    let inf = values.iter().filter(|v| v.is_infinite()).count();
    Some((nan, inf))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_nan_and_inf_apart() {
        assert_eq!(count_slice(&[0.0, 1.0, -2.5]), None);
        let values = [f32::NAN, 1.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
        assert_eq!(count_slice(&values), Some((2, 2)));
    }
}
