//! PyTorch `torch.save` checkpoints: a zip holding `<name>/data.pkl` (the
//! pickled dict) and one entry `<name>/data/<key>` per storage.
//!
//! The pickle is read by [`pickle`], which refuses anything but
//! a state dict. Every tensor it describes is then checked against the archive
//! before a byte of it is allocated: its shape, stride and offset must fit its
//! storage, and the bytes materialised in all stay within
//! [`MAX_EXPANSION`] times the file's size. This module also recognises the
//! other things people call a `.pth` and says what they are.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use zip::read::ZipReadOptions;

use super::pickle::{self, PickleErrorKind, TensorRef, Value};
use crate::error::{Error, Result};

/// Keys under which training scripts commonly nest the state dict.
const NESTING_KEYS: [&str; 2] = ["state_dict", "model"];

/// The bytes read from storages plus those of the tensors built from them may
/// reach this many times the file's size. A state dict reads each storage once
/// and builds a tensor of the same size (2x); aliases such as `norm3` and
/// `downsample.1` add a little. A stride-0 view of a tiny storage that claims
/// gigabytes is refused.
pub const MAX_EXPANSION: u64 = 4;

type Zip<R> = zip::ZipArchive<BufReader<R>>;

/// Reads every tensor of a zip-format checkpoint. A state dict nested under
/// `state_dict` or `model` is accepted, with a `log` warning naming the key.
pub fn read_pth(path: &Path, device: &Device) -> Result<Vec<(String, Tensor)>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    decode_pth(file, path, device)
}

/// [`read_pth`] of a checkpoint in `reader` (read from its start); `source`
/// names it in errors (a file name, or `<bytes>`).
pub fn decode_pth<R: Read + Seek>(
    reader: R,
    source: impl AsRef<Path>,
    device: &Device,
) -> Result<Vec<(String, Tensor)>> {
    let path = source.as_ref();
    let fail = |m: String| Error::weights(path, m);
    let mut reader = BufReader::new(reader);
    let (file_size, head) = size_and_head(&mut reader).map_err(|e| Error::io(path, e))?;
    let mut zip = match zip::ZipArchive::new(reader) {
        Ok(zip) => zip,
        Err(_) => return Err(not_a_zip(&head, path)),
    };
    if zip.has_duplicate_names() {
        return Err(fail(
            "its zip directory lists an entry name twice; readers disagree on which copy counts (corrupt or tampered?)".into(),
        ));
    }
    let prefix = archive_prefix(&zip).map_err(fail)?;
    check_byte_order(&mut zip, &prefix).map_err(fail)?;
    let pkl = format!("{prefix}data.pkl");
    let bytes = read_entry(&mut zip, &pkl, pickle::MAX_PICKLE_BYTES).map_err(fail)?;
    let root = pickle::parse(&bytes).map_err(|e| match e.kind {
        PickleErrorKind::Corrupt => fail(format!("corrupt pickle in {pkl}: {e}")),
        _ => fail(format!("{pkl}: {e}")),
    })?;
    let tensors = state_dict(path, &root)?;
    let mut budget = Budget {
        left: file_size.saturating_mul(MAX_EXPANSION),
        file_size,
    };
    let mut built = Vec::with_capacity(tensors.len());
    for (key, views) in by_storage(&tensors).map_err(fail)? {
        // Every view is checked and charged before its storage is read.
        let checked = views
            .iter()
            .map(|&(name, t)| {
                let view = View::of(t, &mut budget);
                view.map_err(|m| fail(format!("tensor {name}: {m}")))
            })
            .collect::<Result<Vec<View>>>()?;
        let entry = format!("{prefix}data/{key}");
        let (first, t) = views[0];
        let bytes = read_storage(&mut zip, &entry, t, &mut budget)
            .map_err(|m| fail(format!("tensor {first}: {m}")))?;
        for ((name, _), view) in views.iter().zip(checked) {
            let tensor = view
                .build(&bytes, device)
                .map_err(|m| fail(format!("tensor {name}: {m}")))?;
            built.push((name.to_string(), tensor));
        }
    }
    built.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(built)
}

/// Storage key -> the (name, tensor) of every tensor that views it.
type Views<'a> = BTreeMap<&'a str, Vec<(&'a String, &'a TensorRef)>>;

/// The tensors grouped by the storage they view, so that each storage is read
/// and charged once however many tensors view it (torch can save a whole
/// model as views of one flat storage). Every view must agree on what the
/// storage is.
fn by_storage(tensors: &[(String, TensorRef)]) -> std::result::Result<Views<'_>, String> {
    let mut groups = Views::new();
    for (name, t) in tensors {
        let views = groups.entry(t.storage.key.as_str()).or_default();
        if let Some((first, seen)) = views.first() {
            let (a, b) = (&seen.storage, &t.storage);
            if a.kind != b.kind || a.numel != b.numel {
                return Err(format!(
                    "tensors {first} and {name} see storage {} differently (torch.{} of {} elements, torch.{} of {})",
                    a.key,
                    a.kind.class_name(),
                    a.numel,
                    b.kind.class_name(),
                    b.numel
                ));
            }
        }
        views.push((name, t));
    }
    Ok(groups)
}

/// The folder every entry sits in (`archive/` for most files; torch names it
/// after the file). Refuses TorchScript archives and zips without a pickle.
fn archive_prefix<R: Read + Seek>(zip: &Zip<R>) -> std::result::Result<String, String> {
    let names: Vec<String> = zip
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| format!("corrupt zip directory: {e}"))?;
    if names
        .iter()
        .any(|n| n.ends_with("/constants.pkl") || n.contains("/code/"))
    {
        return Err(
            "is a TorchScript archive; save the model's state_dict() with torch.save instead"
                .into(),
        );
    }
    let mut pickles = names.iter().filter_map(|n| n.strip_suffix("data.pkl"));
    match (pickles.next(), pickles.next()) {
        (Some(prefix), None) => Ok(prefix.to_owned()),
        (None, _) => Err("is a zip but has no data.pkl: not a PyTorch checkpoint".into()),
        (Some(_), Some(_)) => Err("holds more than one data.pkl: not a PyTorch checkpoint".into()),
    }
}

/// torch writes `byteorder` since 1.13; older files are little-endian.
fn check_byte_order<R: Read + Seek>(
    zip: &mut Zip<R>,
    prefix: &str,
) -> std::result::Result<(), String> {
    let name = format!("{prefix}byteorder");
    if zip.index_for_name(&name).is_none() {
        return Ok(());
    }
    match read_entry(zip, &name, 16)?.as_slice() {
        b"little" => Ok(()),
        other => Err(format!(
            "{name} says '{}': only little-endian checkpoints are supported",
            String::from_utf8_lossy(other)
        )),
    }
}

/// Reads a whole entry of at most `limit` bytes. Reading to the end, past
/// the last byte, is what makes the zip reader check the entry's CRC.
fn read_entry<R: Read + Seek>(
    zip: &mut Zip<R>,
    name: &str,
    limit: u64,
) -> std::result::Result<Vec<u8>, String> {
    // The local header must name the entry its central record names, as
    // Python's zipfile demands: otherwise the two readers see other files.
    let index = zip
        .index_for_name(name)
        .ok_or_else(|| format!("cannot read {name}: not in the archive"))?;
    let entry = zip
        .by_index_with_options(
            index,
            ZipReadOptions::new().enforce_header_consistency(true),
        )
        .map_err(|e| format!("cannot read {name}: {e}"))?;
    let size = entry.size();
    if size > limit {
        return Err(format!(
            "{name} is {size} bytes, more than the {limit} allowed"
        ));
    }
    let mut bytes = Vec::with_capacity(size as usize);
    entry
        .take(size + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read {name}: {e} (corrupt?)"))?;
    if bytes.len() as u64 != size {
        return Err(format!(
            "{name} holds {} bytes but its header says {size} (corrupt?)",
            bytes.len()
        ));
    }
    Ok(bytes)
}

/// The tensors of the state dict, sorted by name: the root dict's, or those of
/// a dict under one of [`NESTING_KEYS`].
fn state_dict(path: &Path, root: &Value) -> Result<Vec<(String, TensorRef)>> {
    let fail = |m: String| Error::weights(path, m);
    let Value::Dict(root) = root else {
        return Err(fail(format!(
            "holds a pickled {}, not a state dict",
            root.type_name()
        )));
    };
    let entries = root.items();
    let nested = entries.iter().find_map(|(k, v)| {
        let key = NESTING_KEYS.into_iter().find(|n| k.as_str() == Some(n))?;
        Some((key, v))
    });
    let dict = match nested {
        Some((key, Value::Dict(inner))) => {
            log::warn!(
                "{}: using the state dict nested under '{key}'",
                path.display()
            );
            inner.clone()
        }
        Some((key, other)) => {
            return Err(fail(format!(
                "its '{key}' entry is a {}, not a state dict",
                other.type_name()
            )))
        }
        None => root.clone(),
    };
    drop(entries);
    let mut tensors = Vec::new();
    for (key, value) in dict.items().iter() {
        let Value::Tensor(t) = value else { continue };
        let Some(name) = key.as_str() else {
            return Err(fail(format!(
                "a tensor is stored under a {} key, not a name",
                key.type_name()
            )));
        };
        tensors.push((name.to_owned(), TensorRef::clone(t)));
    }
    if tensors.is_empty() {
        return Err(fail("holds no tensors (is it a state dict?)".into()));
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    if let Some(pair) = tensors.windows(2).find(|p| p[0].0 == p[1].0) {
        return Err(fail(format!("tensor {} is stored twice", pair[0].0)));
    }
    Ok(tensors)
}

/// What is left of the bytes a checkpoint may materialise.
struct Budget {
    left: u64,
    file_size: u64,
}

impl Budget {
    fn spend(&mut self, bytes: u64, what: &str) -> std::result::Result<(), String> {
        self.left = self.left.checked_sub(bytes).ok_or_else(|| {
            format!(
                "{what} of {bytes} bytes would take the checkpoint past {MAX_EXPANSION}x its own {} bytes",
                self.file_size
            )
        })?;
        Ok(())
    }
}

/// The checked layout of one tensor, in elements of its storage.
struct Layout {
    dims: Vec<usize>,
    strides: Vec<usize>,
    offset: usize,
    numel: usize,
}

impl Layout {
    /// Checks `t` against its storage: no negative or overflowing value, and
    /// the last element it reaches inside the storage.
    fn of(t: &TensorRef) -> std::result::Result<Layout, String> {
        let to_usize =
            |v: i64, what: &str| usize::try_from(v).map_err(|_| format!("{what} {v} is negative"));
        if t.size.len() != t.stride.len() {
            return Err(format!(
                "shape {:?} and stride {:?} have different ranks",
                t.size, t.stride
            ));
        }
        let dims = t
            .size
            .iter()
            .map(|&d| to_usize(d, "dimension"))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let strides = t
            .stride
            .iter()
            .map(|&s| to_usize(s, "stride"))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let offset = to_usize(t.offset, "storage offset")?;
        let numel = dims
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(d))
            .ok_or_else(|| format!("shape {dims:?} has more than 2^64 elements"))?;
        let layout = Layout {
            dims,
            strides,
            offset,
            numel,
        };
        let storage = &t.storage;
        let capacity = u64::try_from(storage.numel).ok();
        let fits = matches!((layout.end(), capacity), (Some(end), Some(cap)) if end as u64 <= cap);
        if !fits {
            let elem = storage.kind.element_size() as i128;
            return Err(format!(
                "shape {:?}, stride {:?} and offset {} do not fit its storage {} of {} elements ({} bytes)",
                t.size,
                t.stride,
                t.offset,
                storage.key,
                storage.numel,
                storage.numel as i128 * elem
            ));
        }
        Ok(layout)
    }

    /// One past the last storage element read, or `None` on overflow.
    fn end(&self) -> Option<usize> {
        if self.numel == 0 {
            return Some(self.offset);
        }
        // Every dimension is at least 1 here, as the element count is not 0.
        self.dims
            .iter()
            .zip(&self.strides)
            .try_fold(self.offset.checked_add(1)?, |end, (&d, &s)| {
                end.checked_add((d - 1).checked_mul(s)?)
            })
    }

    fn is_contiguous(&self) -> bool {
        let mut expected = 1;
        for (&d, &s) in self.dims.iter().zip(&self.strides).rev() {
            if d != 1 && s != expected {
                return false;
            }
            expected *= d;
        }
        true
    }

    /// The tensor's elements in row-major order, gathered from `storage`
    /// (whose bounds [`Layout::of`] checked), `elem` bytes each.
    fn gather<'s>(&self, storage: &'s [u8], elem: usize) -> Cow<'s, [u8]> {
        if self.is_contiguous() {
            let start = self.offset * elem;
            return Cow::Borrowed(&storage[start..start + self.numel * elem]);
        }
        let mut out = Vec::with_capacity(self.numel * elem);
        let mut index = vec![0usize; self.dims.len()];
        for _ in 0..self.numel {
            let at = self.offset
                + index
                    .iter()
                    .zip(&self.strides)
                    .map(|(i, s)| i * s)
                    .sum::<usize>();
            out.extend_from_slice(&storage[at * elem..(at + 1) * elem]);
            for (i, &d) in index.iter_mut().zip(&self.dims).rev() {
                *i += 1;
                if *i < d {
                    break;
                }
                *i = 0;
            }
        }
        Cow::Owned(out)
    }
}

/// Reads the storage `entry` that `t` (its first view) describes, charging
/// its inflated size to the budget before a byte is inflated.
fn read_storage<R: Read + Seek>(
    zip: &mut Zip<R>,
    entry: &str,
    t: &TensorRef,
    budget: &mut Budget,
) -> std::result::Result<Vec<u8>, String> {
    let Some(index) = zip.index_for_name(entry) else {
        return Err(format!("its storage {entry} is not in the archive"));
    };
    let stored = zip
        .by_index(index)
        .map_err(|e| format!("cannot read {entry}: {e}"))?
        .size();
    // Each view's layout fits `numel` elements; the entry must hold them.
    let needed = u64::try_from(t.storage.numel)
        .unwrap_or(u64::MAX)
        .saturating_mul(t.storage.kind.element_size() as u64);
    if stored < needed {
        return Err(format!(
            "its storage {entry} should hold {needed} bytes but holds {stored} (truncated or corrupt)"
        ));
    }
    budget.spend(stored, &format!("its storage {entry}"))?;
    read_entry(zip, entry, stored)
}

/// A tensor whose dtype and layout are checked, its bytes charged.
struct View {
    dtype: DType,
    elem: usize,
    layout: Layout,
}

impl View {
    fn of(t: &TensorRef, budget: &mut Budget) -> std::result::Result<View, String> {
        let kind = t.storage.kind;
        let dtype = kind.dtype().ok_or_else(|| {
            format!(
                "its storage type torch.{} has no candle dtype",
                kind.class_name()
            )
        })?;
        let layout = Layout::of(t)?;
        let elem = kind.element_size();
        budget.spend((layout.numel * elem) as u64, "the tensor")?;
        Ok(View {
            dtype,
            elem,
            layout,
        })
    }

    /// The tensor, gathered from its storage's bytes.
    fn build(&self, storage: &[u8], device: &Device) -> std::result::Result<Tensor, String> {
        let data = self.layout.gather(storage, self.elem);
        Tensor::from_raw_buffer(&data, self.dtype, &self.layout.dims, device)
            .map_err(|e| e.to_string())
    }
}

/// The length of `reader` and its first two bytes (fewer if it is shorter);
/// `reader` is left at its start.
fn size_and_head(reader: &mut (impl Read + Seek)) -> std::io::Result<(u64, Vec<u8>)> {
    let size = reader.seek(SeekFrom::End(0))?;
    reader.rewind()?;
    let mut head = Vec::with_capacity(2);
    (&mut *reader).take(2).read_to_end(&mut head)?;
    reader.rewind()?;
    Ok((size, head))
}

/// Explains a file that is not a zip, from its first two bytes `head`: a
/// legacy (pre-1.6) pickle, or not a checkpoint.
fn not_a_zip(head: &[u8], path: &Path) -> Error {
    let message = if head.len() == 2 && head[0] == 0x80 {
        "is a legacy (non-zip) PyTorch pickle; re-save it with torch.save(obj, path) from torch >= 1.6"
    } else {
        "is not a zip-format PyTorch checkpoint (truncated or corrupt?)"
    };
    Error::weights(path, message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::pickle::PthTensors;

    /// Candle's own reader, kept as an oracle: on the checkpoint the original
    /// code wrote (both parity cases use it), both readers give the same
    /// tensors, bit for bit.
    #[test]
    fn same_tensors_as_candles_reader() {
        let path =
            crate::testing::fixture(crate::testing::parity_dir(), "case-a/checkpoint.pth").unwrap();
        let ours = read_pth(&path, &Device::Cpu).unwrap();
        let theirs = PthTensors::new(&path, None).unwrap();
        assert_eq!(ours.len(), theirs.tensor_infos().len());
        for (name, tensor) in &ours {
            let oracle = theirs.get(name).unwrap().unwrap();
            assert_eq!(tensor.dtype(), oracle.dtype(), "{name}");
            assert_eq!(tensor.dims(), oracle.dims(), "{name}");
            assert_eq!(bits(tensor), bits(&oracle), "{name}");
        }
    }

    fn bits(t: &Tensor) -> Vec<u64> {
        let flat = t.flatten_all().unwrap();
        match t.dtype() {
            candle_core::DType::F32 => flat
                .to_vec1::<f32>()
                .unwrap()
                .into_iter()
                .map(|v| v.to_bits().into())
                .collect(),
            candle_core::DType::I64 => flat
                .to_vec1::<i64>()
                .unwrap()
                .into_iter()
                .map(|v| v as u64)
                .collect(),
            other => panic!("the fixtures hold no {other:?} tensors"),
        }
    }

    #[test]
    fn strided_views_are_gathered_in_row_major_order() {
        // A transposed 2x3 view of a 6-element storage, starting at offset 0.
        let layout = Layout {
            dims: vec![3, 2],
            strides: vec![1, 3],
            offset: 0,
            numel: 6,
        };
        assert!(!layout.is_contiguous());
        let storage: Vec<u8> = (0u8..6).collect();
        assert_eq!(*layout.gather(&storage, 1), [0, 3, 1, 4, 2, 5]);
        assert_eq!(layout.end(), Some(6));
        // Size-1 dimensions do not break contiguity, whatever their stride.
        let layout = Layout {
            dims: vec![1, 4],
            strides: vec![99, 1],
            offset: 2,
            numel: 4,
        };
        assert!(layout.is_contiguous());
        assert_eq!(
            *layout.gather(&(0u8..8).collect::<Vec<_>>(), 1),
            [2, 3, 4, 5]
        );
    }
}
