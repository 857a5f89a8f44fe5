//! NumPy `.npy` arrays: disparity output (float32, C order) and test fixtures.
//!
//! Reading checks the header against the file length before npyz parses it, so
//! a forged shape cannot make it allocate (or overflow) beyond what the file
//! holds. Fortran-order arrays are returned in C order.

use std::io::Write;
use std::path::Path;

use npyz::{DType, NpyFile, NpyHeader, Order, TypeChar, WriteOptions, WriterBuilder};

use super::{io_err, write_atomic, FloatMap, Size};
use crate::error::{Error, Result};

/// numpy itself refuses headers above 10 000 bytes by default; allow more, but
/// bounded, so a garbage length cannot reach the parser.
const MAX_HEADER_LEN: usize = 1 << 16;

/// Writes `data` (C order) with the given shape as a float32 `.npy`.
pub fn write_npy_f32(path: impl AsRef<Path>, shape: &[usize], data: &[f32]) -> Result<()> {
    let path = path.as_ref();
    let shape = npy_shape(shape, data)?;
    write_atomic(path, |w| npy_into(w, &shape, data, path))
}

/// Writes a float map as a (H, W) float32 `.npy`.
pub fn write_npy_map(path: impl AsRef<Path>, map: &FloatMap) -> Result<()> {
    map.validate()?;
    write_npy_f32(path, &[map.size.height, map.size.width], &map.data)
}

/// The bytes [`write_npy_map`] writes, for a caller without files (a browser).
pub fn encode_npy_map(map: &FloatMap) -> Result<Vec<u8>> {
    map.validate()?;
    let shape = npy_shape(&[map.size.height, map.size.width], &map.data)?;
    let mut out = Vec::new();
    npy_into(&mut out, &shape, &map.data, Path::new("<bytes>"))?;
    Ok(out)
}

/// The shape as npyz takes it, if it holds `data` exactly.
fn npy_shape(shape: &[usize], data: &[f32]) -> Result<Vec<u64>> {
    let n = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
    if n != Some(data.len()) {
        return Err(Error::input(format!(
            "npy shape {shape:?} does not match {} values",
            data.len()
        )));
    }
    Ok(shape.iter().map(|&d| d as u64).collect())
}

fn npy_into(w: &mut impl Write, shape: &[u64], data: &[f32], path: &Path) -> Result<()> {
    let mut writer = WriteOptions::<f32>::new()
        .default_dtype()
        .shape(shape)
        .writer(w)
        .begin_nd()
        .map_err(io_err(path))?;
    writer.extend(data.iter().copied()).map_err(io_err(path))?;
    writer.finish().map_err(io_err(path))
}

/// Reads a float array of any rank (float32, or float64 narrowed to f32):
/// its shape and its values in C order.
pub fn read_npy_f32(path: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<f32>)> {
    let path = path.as_ref();
    decode_npy_f32(&super::read_bytes(path, super::MAX_DATA_FILE_BYTES)?, path)
}

/// [`read_npy_f32`] of `.npy` bytes; `source` names them in errors.
pub fn decode_npy_f32(bytes: &[u8], source: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<f32>)> {
    let path = source.as_ref();
    let (npy, shape, order) = open_checked(bytes, path)?;
    let ty = plain_type(&npy, path)?;
    let bad = |e: std::io::Error| Error::format(path, format!("cannot read npy data: {e}"));
    let values = match (ty.0, ty.1) {
        (TypeChar::Float, 4) => npy.into_vec::<f32>().map_err(bad)?,
        (TypeChar::Float, 8) => npy
            .into_vec::<f64>()
            .map_err(bad)?
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        _ => return Err(refused(path, &ty.2, "float32 or float64")),
    };
    let values = to_c_order(&shape, values, order);
    Ok((shape, values))
}

/// The values of a narrower integer array as i64.
fn widen<T: npyz::Deserialize + Into<i64>>(npy: npyz::NpyFile<&[u8]>) -> std::io::Result<Vec<i64>> {
    Ok(npy.into_vec::<T>()?.into_iter().map(Into::into).collect())
}

/// Reads an integer array of any rank (any signed width, or unsigned up to
/// 64 bits if the values fit) as i64: its shape and its values in C order.
pub fn read_npy_i64(path: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<i64>)> {
    let path = path.as_ref();
    decode_npy_i64(&super::read_bytes(path, super::MAX_DATA_FILE_BYTES)?, path)
}

/// [`read_npy_i64`] of `.npy` bytes; `source` names them in errors.
pub fn decode_npy_i64(bytes: &[u8], source: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<i64>)> {
    let path = source.as_ref();
    let (npy, shape, order) = open_checked(bytes, path)?;
    let ty = plain_type(&npy, path)?;
    let bad = |e: std::io::Error| Error::format(path, format!("cannot read npy data: {e}"));
    let values = match (ty.0, ty.1) {
        (TypeChar::Int, 1) => widen::<i8>(npy).map_err(bad)?,
        (TypeChar::Int, 2) => widen::<i16>(npy).map_err(bad)?,
        (TypeChar::Int, 4) => widen::<i32>(npy).map_err(bad)?,
        (TypeChar::Int, 8) => npy.into_vec::<i64>().map_err(bad)?,
        (TypeChar::Uint, 1) => widen::<u8>(npy).map_err(bad)?,
        (TypeChar::Uint, 2) => widen::<u16>(npy).map_err(bad)?,
        (TypeChar::Uint, 4) => widen::<u32>(npy).map_err(bad)?,
        (TypeChar::Uint, 8) => {
            let v = npy.into_vec::<u64>().map_err(bad)?;
            v.into_iter()
                .map(|x| {
                    i64::try_from(x).map_err(|_| {
                        Error::format(path, format!("uint64 value {x} does not fit in int64"))
                    })
                })
                .collect::<Result<_>>()?
        }
        _ => return Err(refused(path, &ty.2, "an integer type")),
    };
    let values = to_c_order(&shape, values, order);
    Ok((shape, values))
}

/// Reads a 2-D float array as a disparity map (see [`super::read_map`] for
/// the other kinds); leading axes of size 1 are allowed ((1, H, W),
/// (1, 1, H, W)), as models and scripts often save them.
pub fn read_npy_map(path: impl AsRef<Path>) -> Result<FloatMap> {
    let path = path.as_ref();
    decode_npy_map(&super::read_bytes(path, super::MAX_DATA_FILE_BYTES)?, path)
}

/// [`read_npy_map`] of `.npy` bytes; `source` names them in errors.
pub fn decode_npy_map(bytes: &[u8], source: impl AsRef<Path>) -> Result<FloatMap> {
    let path = source.as_ref();
    let (shape, data) = decode_npy_f32(bytes, path)?;
    let (lead, hw) = shape.split_at(shape.len().saturating_sub(2));
    if hw.len() != 2 || lead.iter().any(|&d| d != 1) {
        return Err(Error::format(
            path,
            format!("expected a (H, W) float map, found shape {shape:?}"),
        ));
    }
    FloatMap::disparity(Size::new(hw[0], hw[1]), data)
        .map_err(|e| Error::format(path, e.to_string()))
}

/// An npyz reader over the data, with the shape and storage order.
type Checked<'a> = (NpyFile<&'a [u8]>, Vec<usize>, Order);

/// Validates the file prelude and shape against the length, then hands the
/// header to npyz. Returns the reader over the data, the shape and the order.
fn open_checked<'a>(bytes: &'a [u8], path: &Path) -> Result<Checked<'a>> {
    super::check_len(bytes.len() as u64, super::MAX_DATA_FILE_BYTES, path)?;
    let bad = |m: String| Error::format(path, format!("not a valid .npy file: {m}"));
    let (header_text, data_len) = prelude(bytes).map_err(bad)?;
    check_shapes(header_text, data_len).map_err(bad)?;
    let mut reader = bytes;
    let header = NpyHeader::from_reader(&mut reader).map_err(|e| bad(e.to_string()))?;
    let shape: Vec<usize> = header.shape().iter().map(|&d| d as usize).collect();
    let item = header
        .dtype()
        .num_bytes()
        .ok_or_else(|| bad("element type has no fixed size".into()))?;
    let expected = (header.len() as u128) * item as u128;
    if expected != reader.len() as u128 {
        let what = if expected > reader.len() as u128 {
            "truncated"
        } else {
            "too long"
        };
        return Err(bad(format!(
            "{what}: shape {shape:?} needs {expected} data bytes, found {}",
            reader.len()
        )));
    }
    let order = header.order();
    Ok((NpyFile::with_header(header, reader), shape, order))
}

/// Magic, version and header length; returns the header text and how many
/// bytes follow it.
fn prelude(bytes: &[u8]) -> std::result::Result<(&str, usize), String> {
    if bytes.get(..6) != Some(b"\x93NUMPY".as_slice()) {
        return Err("missing the \\x93NUMPY magic".into());
    }
    let (len, start) = match bytes.get(6) {
        Some(1) => (
            bytes
                .get(8..10)
                .map(|b| u16::from_le_bytes([b[0], b[1]]) as usize),
            10,
        ),
        Some(2) | Some(3) => (
            bytes
                .get(8..12)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize),
            12,
        ),
        Some(v) => return Err(format!("unsupported format version {v}")),
        None => return Err("file ends inside the prelude".into()),
    };
    let len = len.ok_or("file ends inside the prelude")?;
    if len > MAX_HEADER_LEN {
        return Err(format!(
            "header length {len} exceeds {MAX_HEADER_LEN} bytes"
        ));
    }
    let text = bytes
        .get(start..start + len)
        .ok_or("file ends inside the header")?;
    let text = std::str::from_utf8(text).map_err(|_| "header is not text".to_string())?;
    Ok((text, bytes.len() - start - len))
}

/// Checks every `shape` entry of the header (a forged header may repeat the
/// key) against the data length, computing products without overflow (npyz
/// multiplies unchecked), and rejects the deep nesting a real header never has.
fn check_shapes(header: &str, data_len: usize) -> std::result::Result<(), String> {
    let mut depth = 0usize;
    for b in header.bytes() {
        match b {
            b'(' | b'[' | b'{' => depth += 1,
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
        if depth > 4 {
            return Err("header nests too deeply".into());
        }
    }
    let mut found = false;
    for (at, _) in header.match_indices("shape") {
        found = true;
        let claimed = shape_product(&header[at + 5..])?;
        if claimed > data_len as u128 {
            return Err(format!(
                "header claims {claimed} elements but only {data_len} data bytes follow"
            ));
        }
    }
    if found {
        Ok(())
    } else {
        Err("header has no 'shape'".into())
    }
}

/// Product of the tuple that follows a `shape` key.
fn shape_product(rest: &str) -> std::result::Result<u128, String> {
    let open = rest.find('(').ok_or("'shape' is not a tuple")?;
    let close = rest[open..].find(')').ok_or("'shape' is not a tuple")? + open;
    let mut product: u128 = 1;
    for part in rest[open + 1..close]
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
    {
        let d: u64 = part
            .parse()
            .map_err(|_| format!("shape entry {part:?} is not a size"))?;
        product = product
            .checked_mul(d as u128)
            .ok_or("shape is impossibly large")?;
    }
    Ok(product)
}

/// The element kind, size and descriptor text of a plain dtype.
fn plain_type<R: std::io::Read>(npy: &NpyFile<R>, path: &Path) -> Result<(TypeChar, u64, String)> {
    match npy.dtype() {
        DType::Plain(ts) => Ok((ts.type_char(), ts.size_field(), ts.to_string())),
        other => Err(refused(path, &other.descr(), "a plain numeric dtype")),
    }
}

fn refused(path: &Path, descr: &str, wanted: &str) -> Error {
    Error::format(
        path,
        format!("npy dtype {descr} is refused: expected {wanted}"),
    )
}

/// Fortran-order values (first axis fastest) rearranged to C order.
fn to_c_order<T: Copy>(shape: &[usize], values: Vec<T>, order: Order) -> Vec<T> {
    if order == Order::C || shape.len() < 2 {
        return values;
    }
    // Fortran strides: axis 0 has stride 1.
    let strides: Vec<usize> = shape
        .iter()
        .scan(1usize, |s, &d| Some(std::mem::replace(s, *s * d)))
        .collect();
    let mut index = vec![0usize; shape.len()];
    let mut out = Vec::with_capacity(values.len());
    for _ in 0..values.len() {
        out.push(
            values[index
                .iter()
                .zip(&strides)
                .map(|(i, s)| i * s)
                .sum::<usize>()],
        );
        // Advance the C-order index: last axis fastest.
        for axis in (0..shape.len()).rev() {
            index[axis] += 1;
            if index[axis] < shape[axis] {
                break;
            }
            index[axis] = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fuzz_iters, Rng, TempDir};

    /// A v1.0 file built by hand, as numpy lays it out (header padded to 64).
    fn hand_made(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut text = format!(
            "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
            if fortran { "True" } else { "False" }
        );
        while (10 + text.len() + 1) % 64 != 0 {
            text.push(' ');
        }
        text.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend((text.len() as u16).to_le_bytes());
        bytes.extend(text.as_bytes());
        bytes.extend(data);
        bytes
    }

    fn write_file(dir: &TempDir, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    }

    #[test]
    fn f32_round_trip() {
        let dir = TempDir::new("npy-rt");
        let path = dir.join("d.npy");
        let map = FloatMap::disparity(
            Size::new(2, 3),
            vec![1.0, f32::INFINITY, -2.5, 0.0, f32::NAN, 6.0],
        )
        .unwrap();
        write_npy_map(&path, &map).unwrap();
        let (shape, data) = read_npy_f32(&path).unwrap();
        assert_eq!(shape, vec![2, 3]);
        assert!(map
            .data
            .iter()
            .zip(&data)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(read_npy_map(&path).unwrap().size.width, 3);
        // The header must say float32, C order, as numpy expects.
        let bytes = std::fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes[10..]);
        assert!(
            text.contains("'descr': '<f4'") && text.contains("'fortran_order': False"),
            "{text}"
        );
        assert_eq!(dir.entries(), vec!["d.npy".to_string()]);
    }

    #[test]
    fn any_rank_and_f64() {
        let dir = TempDir::new("npy-rank");
        let path = dir.join("r3.npy");
        let data: Vec<f32> = (0..24).map(|i| i as f32).collect();
        write_npy_f32(&path, &[2, 3, 4], &data).unwrap();
        assert_eq!(read_npy_f32(&path).unwrap(), (vec![2, 3, 4], data));
        let f64_bytes: Vec<u8> = [1.5f64, -2.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let path = write_file(&dir, "f8.npy", &hand_made("<f8", false, "(2,)", &f64_bytes));
        assert_eq!(read_npy_f32(&path).unwrap(), (vec![2], vec![1.5, -2.0]));
        let be: Vec<u8> = [3.0f32].iter().flat_map(|v| v.to_be_bytes()).collect();
        let path = write_file(&dir, "be.npy", &hand_made(">f4", false, "()", &be));
        assert_eq!(read_npy_f32(&path).unwrap(), (vec![], vec![3.0]));
        assert!(write_npy_f32(dir.join("x.npy"), &[2, 2], &[0.0; 3]).is_err());
    }

    #[test]
    fn fortran_order_becomes_c_order() {
        let dir = TempDir::new("npy-f");
        // C-order [[0, 1, 2], [3, 4, 5]] stored column-major: 0 3 1 4 2 5.
        let bytes: Vec<u8> = [0i64, 3, 1, 4, 2, 5]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let path = write_file(&dir, "f.npy", &hand_made("<i8", true, "(2, 3)", &bytes));
        assert_eq!(
            read_npy_i64(&path).unwrap(),
            (vec![2, 3], vec![0, 1, 2, 3, 4, 5])
        );
        let s: Vec<usize> = vec![2, 3, 4];
        let c: Vec<usize> = (0..24).collect();
        // Build the Fortran layout of c and convert back.
        let mut f = vec![0; 24];
        for (i, &v) in c.iter().enumerate() {
            let (a, b, k) = (i / 12, (i / 4) % 3, i % 4);
            f[a + 2 * (b + 3 * k)] = v;
        }
        assert_eq!(to_c_order(&s, f, Order::Fortran), c);
    }

    #[test]
    fn integer_widths() {
        let dir = TempDir::new("npy-int");
        let cases: Vec<(&str, Vec<u8>)> = vec![
            (
                "<i8",
                [-5i64, 7].iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            (
                "<i4",
                [-5i32, 7].iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            ("|i1", vec![0xFB, 7]),
            (
                "<u2",
                [5u16, 7].iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
        ];
        for (descr, data) in cases {
            let path = write_file(&dir, "i.npy", &hand_made(descr, false, "(2,)", &data));
            let expect = if descr.contains('u') {
                vec![5, 7]
            } else {
                vec![-5, 7]
            };
            assert_eq!(read_npy_i64(&path).unwrap(), (vec![2], expect), "{descr}");
        }
        let path = write_file(
            &dir,
            "u8.npy",
            &hand_made("<u8", false, "(1,)", &u64::MAX.to_le_bytes()),
        );
        assert!(read_npy_i64(&path)
            .unwrap_err()
            .to_string()
            .contains("does not fit"));
        let path = write_file(&dir, "f.npy", &hand_made("<f4", false, "(1,)", &[0; 4]));
        assert!(read_npy_i64(&path)
            .unwrap_err()
            .to_string()
            .contains("refused"));
        let path = write_file(&dir, "i.npy", &hand_made("<i4", false, "(1,)", &[0; 4]));
        assert!(read_npy_f32(&path)
            .unwrap_err()
            .to_string()
            .contains("refused"));
    }

    #[test]
    fn malformed_files_are_errors() {
        let dir = TempDir::new("npy-bad");
        let f4 = |n: usize| vec![0u8; 4 * n];
        let mut huge_len = b"\x93NUMPY\x02\x00".to_vec();
        huge_len.extend(u32::MAX.to_le_bytes());
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("empty", vec![]),
            ("garbage", b"hello world, not numpy".to_vec()),
            ("magic only", b"\x93NUMPY".to_vec()),
            ("bad version", b"\x93NUMPY\x09\x00\x00\x00".to_vec()),
            ("huge header len", huge_len),
            ("truncated", hand_made("<f4", false, "(2, 3)", &f4(5))),
            ("too long", hand_made("<f4", false, "(2, 3)", &f4(7))),
            (
                "huge shape",
                hand_made("<f4", false, "(100000000, 100000000)", &f4(1)),
            ),
            (
                "overflow shape",
                hand_made(
                    "<f4",
                    false,
                    "(18446744073709551615, 18446744073709551615, 4)",
                    &f4(1),
                ),
            ),
            ("negative shape", hand_made("<f4", false, "(-1, 2)", &f4(2))),
            (
                "no shape",
                hand_made("<f4", false, "None", &f4(1))
                    .iter()
                    .map(|&b| if b == b's' { b'x' } else { b })
                    .collect(),
            ),
            (
                "duplicate shape",
                hand_made(
                    "<f4",
                    false,
                    "(1,), 'shape': (4294967296, 4294967296, 4294967296)",
                    &f4(1),
                ),
            ),
            (
                "nested",
                hand_made("<f4", false, "((((((1,),),),),),)", &f4(1)),
            ),
            ("bad dtype", hand_made("<q9", false, "(1,)", &f4(1))),
            (
                "record dtype",
                hand_made("[('a', '<f4')]", false, "(1,)", &f4(1)),
            ),
        ];
        for (what, bytes) in cases {
            let path = write_file(&dir, "bad.npy", &bytes);
            let err = read_npy_f32(&path).expect_err(what);
            assert!(err.to_string().contains("bad.npy"), "{what}: {err}");
            assert!(read_npy_i64(&path).is_err(), "{what}");
        }
        let err = read_npy_f32(dir.join("missing.npy")).unwrap_err();
        assert!(matches!(err, Error::Io { .. }));
    }

    #[test]
    fn disparity_shape_checks() {
        let dir = TempDir::new("npy-disp");
        let path = dir.join("a.npy");
        write_npy_f32(&path, &[1, 1, 2, 3], &[0.0; 6]).unwrap();
        let map = read_npy_map(&path).unwrap();
        assert_eq!(map.size, Size::new(2, 3));
        write_npy_f32(&path, &[2, 2, 3], &[0.0; 12]).unwrap();
        assert!(read_npy_map(&path).is_err());
        write_npy_f32(&path, &[6], &[0.0; 6]).unwrap();
        assert!(read_npy_map(&path).is_err());
    }

    #[test]
    fn generated_inputs_never_panic() {
        let dir = TempDir::new("npy-fuzz");
        let base = hand_made("<f4", false, "(2, 3)", &[0u8; 24]);
        let mut rng = Rng::new(77);
        let path = dir.join("fuzz.npy");
        for _ in 0..fuzz_iters(500) {
            std::fs::write(&path, rng.mutate(&base)).unwrap();
            if let Ok((shape, data)) = read_npy_f32(&path) {
                assert_eq!(shape.iter().product::<usize>(), data.len());
            }
        }
    }
}
