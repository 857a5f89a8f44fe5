//! PyTorch `torch.save` checkpoints: a zip holding `archive/data.pkl` (the pickled
//! dict) and one entry per storage. Candle's pickle reader does the decoding; this
//! module recognises the other things people call a `.pth` and says what they are.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use candle_core::pickle::{Object, PthTensors, Stack, TensorInfo};
use candle_core::{Device, Tensor};

use crate::error::{Error, Result};

/// Keys under which training scripts commonly nest the state dict.
const NESTING_KEYS: [&str; 2] = ["state_dict", "model"];

/// Reads every tensor of a zip-format checkpoint. A state dict nested under
/// `state_dict` or `model` is accepted, with a `log` warning naming the key.
pub fn read_pth(path: &Path, device: &Device) -> Result<Vec<(String, Tensor)>> {
    let (key, entries) = inspect_zip(path)?;
    if let Some(key) = key {
        log::warn!(
            "{}: using the state dict nested under '{key}'",
            path.display()
        );
    }
    let pth = guarded(path, || PthTensors::new(path, key))?
        .map_err(|e| Error::weights(path, format!("cannot read the checkpoint: {e}")))?;
    let mut names: Vec<String> = pth.tensor_infos().keys().cloned().collect();
    if names.is_empty() {
        return Err(Error::weights(
            path,
            "holds no tensors (is it a state dict?)",
        ));
    }
    names.sort();
    names
        .into_iter()
        .map(|name| {
            if let Some(info) = pth.tensor_infos().get(&name) {
                check_layout(&name, info, &entries).map_err(|m| Error::weights(path, m))?;
            }
            let tensor = guarded(path, || pth.get(&name))?
                .map_err(|e| Error::weights(path, format!("tensor {name}: {e}")))?
                .ok_or_else(|| Error::weights(path, format!("tensor {name} vanished")))?;
            Ok((name, tensor.to_device(device)?))
        })
        .collect()
}

/// Runs candle's pickle code, which indexes argument tuples unchecked: a panic on
/// a malformed pickle becomes an error naming the file.
fn guarded<T>(path: &Path, f: impl FnOnce() -> T) -> Result<T> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|panic| {
        let detail = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Error::weights(
            path,
            format!("corrupt checkpoint: the pickle reader failed on it ({detail})"),
        )
    })
}

/// Refuses a tensor whose shape does not fit its storage entry before candle
/// allocates it: a corrupt shape would otherwise abort the process.
fn check_layout(
    name: &str,
    info: &TensorInfo,
    entries: &HashMap<String, u64>,
) -> std::result::Result<(), String> {
    let Some(&size) = entries.get(&info.path) else {
        return Err(format!(
            "tensor {name}: its storage {} is not in the archive",
            info.path
        ));
    };
    let (dims, stride) = (info.layout.dims(), info.layout.stride());
    if dims.len() != stride.len() {
        return Err(format!(
            "tensor {name}: shape {dims:?} and stride {stride:?} have different ranks"
        ));
    }
    let needed = dims
        .iter()
        .try_fold(info.dtype.size_in_bytes() as u64, |n, &d| {
            n.checked_mul(d as u64)
        })
        .and_then(|n| n.checked_add(info.layout.start_offset() as u64));
    match needed {
        Some(needed) if needed <= size => Ok(()),
        _ => Err(format!(
            "tensor {name} of shape {dims:?} needs {} bytes but its storage {} holds {size} (truncated or corrupt)",
            needed.map_or_else(|| "more than 2^64".to_owned(), |n| n.to_string()),
            info.path
        )),
    }
}

/// Opens the zip, refuses what is not a plain pickled dict, checks every entry's
/// CRC (candle reads storages without reaching the end, where the zip reader
/// checks it), and finds out whether the tensors sit at the top level or under
/// one of `NESTING_KEYS`. Also returns the size of every entry.
fn inspect_zip(path: &Path) -> Result<(Option<&'static str>, HashMap<String, u64>)> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut zip = match zip::ZipArchive::new(BufReader::new(file)) {
        Ok(zip) => zip,
        Err(_) => return Err(not_a_zip(path)?),
    };
    let names: Vec<String> = zip
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| Error::weights(path, format!("corrupt zip directory: {e}")))?;
    if names
        .iter()
        .any(|n| n.ends_with("/constants.pkl") || n.contains("/code/"))
    {
        return Err(Error::weights(
            path,
            "is a TorchScript archive; save the model's state_dict() with torch.save instead",
        ));
    }
    let pkl = names
        .iter()
        .find(|n| n.ends_with("data.pkl"))
        .ok_or_else(|| {
            Error::weights(
                path,
                "is a zip but has no data.pkl: not a PyTorch checkpoint",
            )
        })?
        .clone();
    let mut bytes = Vec::new();
    zip.by_name(&pkl)
        .and_then(|mut f| f.read_to_end(&mut bytes).map_err(Into::into))
        .map_err(|e| Error::weights(path, format!("cannot read {pkl}: {e}")))?;
    let mut stack = Stack::empty();
    let root = guarded(path, || {
        stack
            .read_loop(&mut bytes.as_slice())
            .and_then(|_| stack.finalize())
    })?
    .map_err(|e| Error::weights(path, format!("corrupt pickle in {pkl}: {e}")))?;
    let mut sizes = HashMap::new();
    for (i, name) in names.iter().enumerate() {
        let size = zip
            .by_index(i)
            .and_then(|mut f| Ok(std::io::copy(&mut f, &mut std::io::sink())?))
            .map_err(|e| Error::weights(path, format!("cannot read {name}: {e} (corrupt?)")))?;
        sizes.insert(name.clone(), size);
    }
    Ok((top_level_key(&root), sizes))
}

fn top_level_key(root: &Object) -> Option<&'static str> {
    let Object::Dict(entries) = root else {
        return None;
    };
    NESTING_KEYS.into_iter().find(|key| {
        entries
            .iter()
            .any(|(k, _)| *k == Object::Unicode((*key).to_owned()))
    })
}

/// Explains a file that is not a zip: a legacy (pre-1.6) pickle, or not a checkpoint.
fn not_a_zip(path: &Path) -> Result<Error> {
    let mut head = [0u8; 2];
    let n = File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(|e| Error::io(path, e))?;
    let message = if n == 2 && head[0] == 0x80 {
        "is a legacy (non-zip) PyTorch pickle; re-save it with torch.save(obj, path) from torch >= 1.6"
    } else {
        "is not a zip-format PyTorch checkpoint (truncated or corrupt?)"
    };
    Ok(Error::weights(path, message))
}
