//! PFM (portable float map), the format of Middlebury, ETH3D and Scene Flow
//! disparities.
//!
//! Layout: `Pf` (one channel) or `PF` (three), whitespace, width, whitespace,
//! height, whitespace, scale, one whitespace byte, then `width * height *
//! channels` 32-bit floats, rows stored bottom to top. A negative scale means
//! little-endian, a positive one big-endian; its magnitude is ignored (the
//! datasets use 1, and the original Python reader ignores it too). Values pass
//! through unchanged, so Middlebury's `inf` (unknown) stays `inf`.

use std::path::Path;

use super::{write_all, write_atomic, FloatMap, Size};
use crate::error::{Error, Result};

/// The header must end within this many bytes; real headers are ~20 bytes.
const MAX_HEADER_LEN: usize = 256;

/// Reads a PFM file as a disparity map (see [`super::read_map`] for the
/// other kinds); colour (`PF`) files give their first channel.
pub fn read_pfm(path: impl AsRef<Path>) -> Result<FloatMap> {
    let path = path.as_ref();
    let bytes = super::read_bytes(path, super::MAX_DATA_FILE_BYTES)?;
    decode_pfm(&bytes, path)
}

/// Decodes PFM bytes, as [`read_pfm`] reads a file; `source` names them in
/// errors (a file name, or `<bytes>`).
pub fn decode_pfm(bytes: &[u8], source: impl AsRef<Path>) -> Result<FloatMap> {
    let path = source.as_ref();
    super::check_len(bytes.len() as u64, super::MAX_DATA_FILE_BYTES, path)?;
    let header = parse_header(bytes)
        .map_err(|m| Error::format(path, format!("not a valid PFM file: {m}")))?;
    let data = &bytes[header.data_offset..];
    check_data_len(&header, data.len()).map_err(|m| Error::format(path, m))?;
    let (w, h, c) = (header.width, header.height, header.channels);
    let mut out = Vec::with_capacity(w * h);
    // Stored bottom row first; emit top row first.
    for stored_row in (0..h).rev() {
        let row = &data[stored_row * w * c * 4..(stored_row + 1) * w * c * 4];
        out.extend(row.chunks_exact(c * 4).map(|px| {
            let b = [px[0], px[1], px[2], px[3]];
            if header.little_endian {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            }
        }));
    }
    FloatMap::disparity(Size::new(h, w), out).map_err(|e| Error::format(path, e.to_string()))
}

/// Writes a one-channel little-endian PFM (scale -1.0), rows bottom to top.
pub fn write_pfm(path: impl AsRef<Path>, map: &FloatMap) -> Result<()> {
    let path = path.as_ref();
    map.validate()?;
    let Size { height, width } = map.size;
    write_atomic(path, |w| {
        write_all(w, format!("Pf\n{width} {height}\n-1.0\n").as_bytes(), path)?;
        let mut row_bytes = Vec::with_capacity(width * 4);
        for y in (0..height).rev() {
            row_bytes.clear();
            row_bytes.extend(map.row(y).iter().flat_map(|v| v.to_le_bytes()));
            write_all(w, &row_bytes, path)?;
        }
        Ok(())
    })
}

struct Header {
    channels: usize,
    width: usize,
    height: usize,
    little_endian: bool,
    data_offset: usize,
}

/// Parses the text header; the error string says what is wrong.
fn parse_header(bytes: &[u8]) -> std::result::Result<Header, String> {
    let channels = match bytes.get(..2) {
        Some(b"Pf") => 1,
        Some(b"PF") => 3,
        _ => return Err("does not start with \"Pf\" or \"PF\"".into()),
    };
    let mut pos = 2;
    if !bytes.get(pos).is_some_and(u8::is_ascii_whitespace) {
        return Err("no whitespace after the \"Pf\"/\"PF\" magic".into());
    }
    let width = parse_dim(next_token(bytes, &mut pos, "width")?, "width")?;
    let height = parse_dim(next_token(bytes, &mut pos, "height")?, "height")?;
    let scale = parse_scale(next_token(bytes, &mut pos, "scale")?)?;
    // Exactly one whitespace byte separates the scale from binary data, which
    // may itself start with a whitespace-looking byte.
    if !bytes.get(pos).is_some_and(u8::is_ascii_whitespace) {
        return Err("header does not end with a newline after the scale".into());
    }
    Ok(Header {
        channels,
        width,
        height,
        little_endian: scale < 0.0,
        data_offset: pos + 1,
    })
}

/// The next whitespace-separated ASCII token of the header.
fn next_token<'a>(
    bytes: &'a [u8],
    pos: &mut usize,
    what: &str,
) -> std::result::Result<&'a str, String> {
    while bytes.get(*pos).is_some_and(u8::is_ascii_whitespace) && *pos < MAX_HEADER_LEN {
        *pos += 1;
    }
    let start = *pos;
    while bytes.get(*pos).is_some_and(|b| !b.is_ascii_whitespace()) && *pos < MAX_HEADER_LEN {
        *pos += 1;
    }
    if *pos >= MAX_HEADER_LEN {
        return Err(format!(
            "header longer than {MAX_HEADER_LEN} bytes while reading the {what}"
        ));
    }
    if start == *pos {
        return Err(format!("header ends before the {what}"));
    }
    std::str::from_utf8(&bytes[start..*pos]).map_err(|_| format!("{what} is not text"))
}

fn parse_dim(token: &str, what: &str) -> std::result::Result<usize, String> {
    // Digits only: usize::from_str would also take a leading '+'.
    if !token.bytes().all(|b| b.is_ascii_digit()) {
        return Err(format!("{what} {token:?} is not a positive integer"));
    }
    match token.parse::<usize>() {
        Ok(0) => Err(format!("{what} is zero")),
        Ok(v) => Ok(v),
        Err(_) => Err(format!("{what} {token:?} is too large")),
    }
}

fn parse_scale(token: &str) -> std::result::Result<f64, String> {
    match token.parse::<f64>() {
        Ok(s) if s.is_finite() && s != 0.0 => Ok(s),
        _ => Err(format!("scale {token:?} is not a finite non-zero number")),
    }
}

/// Compares the pixel data length with the header before anything is allocated.
fn check_data_len(h: &Header, found: usize) -> std::result::Result<(), String> {
    let expected = h
        .width
        .checked_mul(h.height)
        .and_then(|n| n.checked_mul(h.channels * 4));
    let dims = format!("{}x{}x{}", h.width, h.height, h.channels);
    match expected {
        None => Err(format!("header size {dims} is impossibly large")),
        Some(e) if found < e => Err(format!(
            "truncated: {dims} floats need {e} bytes of pixel data, found {found}"
        )),
        Some(e) if found > e => Err(format!(
            "{found} bytes of pixel data but {dims} floats need {e} (wrong size in header?)"
        )),
        Some(_) => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fuzz_iters, Rng, TempDir};

    fn decode(bytes: &[u8]) -> Result<FloatMap> {
        decode_pfm(bytes, Path::new("test.pfm"))
    }

    /// A 2x2 file written by hand: bottom row (3, 4) first, then top row (1, 2).
    fn hand_made(little_endian: bool) -> Vec<u8> {
        let mut bytes = if little_endian {
            b"Pf\n2 2\n-1.0\n".to_vec()
        } else {
            b"Pf\n2 2\n1.0\n".to_vec()
        };
        for v in [3.0f32, 4.0, 1.0, 2.0] {
            bytes.extend(if little_endian {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
        bytes
    }

    #[test]
    fn rows_are_stored_bottom_to_top() {
        for le in [true, false] {
            let map = decode(&hand_made(le)).unwrap();
            assert_eq!(map.size, Size::new(2, 2));
            assert_eq!(map.data, vec![1.0, 2.0, 3.0, 4.0], "little_endian={le}");
        }
    }

    #[test]
    fn writer_produces_the_hand_made_bytes() {
        let dir = TempDir::new("pfm-bytes");
        let path = dir.join("a.pfm");
        let map = FloatMap::disparity(Size::new(2, 2), vec![1.0, 2.0, 3.0, 4.0]).unwrap();
        write_pfm(&path, &map).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), hand_made(true));
    }

    #[test]
    fn round_trip_keeps_inf_and_nan() {
        let dir = TempDir::new("pfm-rt");
        let path = dir.join("b.pfm");
        let data = vec![0.5, f32::INFINITY, -3.25, 1e-30, f32::NAN, 7.0];
        let map = FloatMap::disparity(Size::new(2, 3), data.clone()).unwrap();
        write_pfm(&path, &map).unwrap();
        let back = read_pfm(&path).unwrap();
        assert_eq!(back.size, Size::new(2, 3));
        for (a, b) in data.iter().zip(&back.data) {
            assert!(a.to_bits() == b.to_bits(), "{a} vs {b}");
        }
        assert_eq!(dir.entries(), vec!["b.pfm".to_string()]);
    }

    #[test]
    fn colour_file_gives_first_channel() {
        let mut bytes = b"PF\n1 2\n-1\n".to_vec();
        for v in [5.0f32, 50.0, 500.0, 6.0, 60.0, 600.0] {
            bytes.extend(v.to_le_bytes());
        }
        assert_eq!(decode(&bytes).unwrap().data, vec![6.0, 5.0]);
    }

    #[test]
    fn tolerant_whitespace_in_header() {
        let mut bytes = b"Pf 1\t1  -1.000000\n".to_vec();
        bytes.extend(2.5f32.to_le_bytes());
        assert_eq!(decode(&bytes).unwrap().data, vec![2.5]);
    }

    #[test]
    fn malformed_headers_are_errors() {
        let cases: &[&[u8]] = &[
            b"",
            b"P",
            b"P6\n1 1\n255\n",
            b"Pf",
            b"Pf1 1\n-1\n\0\0\0\0",
            b"Pf\n",
            b"Pf\n1\n",
            b"Pf\n1 1\n",
            b"Pf\n1 1\n-1",
            b"Pf\n-1 1\n-1\n\0\0\0\0",
            b"Pf\n+1 1\n-1\n\0\0\0\0",
            b"Pf\n0 1\n-1\n",
            b"Pf\n1 1\n0\n\0\0\0\0",
            b"Pf\n1 1\nnan\n\0\0\0\0",
            b"Pf\n1 1\ninf\n\0\0\0\0",
            b"Pf\nx 1\n-1\n\0\0\0\0",
            b"Pf\n1 1\n-1\n\0\0\0",
            b"Pf\n1 1\n-1\n\0\0\0\0\0",
            b"Pf\n99999999999999999999999 1\n-1\n",
            b"Pf\n18446744073709551615 18446744073709551615\n-1\n",
            b"Pf\n100000 100000\n-1\n\0\0\0\0",
        ];
        for case in cases {
            let err =
                decode(case).expect_err(&format!("accepted {:?}", String::from_utf8_lossy(case)));
            let text = err.to_string();
            assert!(text.starts_with("test.pfm: "), "{text}");
        }
    }

    #[test]
    fn long_whitespace_header_is_refused() {
        let mut bytes = b"Pf\n".to_vec();
        bytes.extend(vec![b' '; 10_000]);
        bytes.extend(b"1 1\n-1\n\0\0\0\0");
        assert!(decode(&bytes)
            .unwrap_err()
            .to_string()
            .contains("header longer"));
    }

    #[test]
    fn truncated_data_says_so() {
        let mut bytes = hand_made(true);
        bytes.pop();
        let text = decode(&bytes).unwrap_err().to_string();
        assert!(text.contains("truncated"), "{text}");
    }

    #[test]
    fn missing_file_is_io_error_naming_path() {
        let err = read_pfm("/nonexistent/dir/x.pfm").unwrap_err();
        assert!(matches!(err, Error::Io { .. }));
        assert!(err.to_string().contains("/nonexistent/dir/x.pfm"));
    }

    #[test]
    fn generated_inputs_never_panic() {
        let mut rng = Rng::new(0x5EED_0F9F);
        let base = hand_made(true);
        let headers: [&[u8]; 4] = [b"Pf\n", b"PF\n", b"Pf\n3 2\n-1\n", b"PF\n1 1\n1\n"];
        let start = std::time::Instant::now();
        let iters = fuzz_iters(4000);
        for i in 0..iters {
            let bytes = match i % 3 {
                0 => rng.mutate(&base),
                1 => {
                    let mut b = headers[rng.below(headers.len())].to_vec();
                    let n = rng.below(64);
                    b.extend(rng.bytes(n));
                    b
                }
                _ => {
                    let n = rng.below(48);
                    rng.bytes(n)
                }
            };
            if let Ok(map) = decode(&bytes) {
                assert_eq!(Some(map.data.len()), map.size.pixels());
            }
        }
        // Generous bound, scaled for longer runs by hand; catches pathological slow paths.
        let budget = 10.0 * (iters as f64 / 4000.0).max(1.0);
        assert!(start.elapsed().as_secs_f64() < budget, "fuzz loop too slow");
    }

    #[test]
    fn real_middlebury_motorcycle() {
        let data = crate::testing::data_dir();
        let path = crate::testing::fixture(data, "middlebury/Motorcycle/disp0GT.pfm").unwrap();
        let map = read_pfm(&path).unwrap();
        assert_eq!(map.size, Size::new(500, 741));
        let inf = map.data.iter().filter(|v| v.is_infinite()).count();
        let frac = inf as f64 / map.data.len() as f64;
        assert!((0.06..0.085).contains(&frac), "inf fraction {frac}");
        assert!(map.data.iter().all(|v| !v.is_nan()));
        let (lo, hi) = map.finite_range().unwrap();
        assert!(
            (7.0..7.5).contains(&lo) && (59.5..60.0).contains(&hi),
            "range {lo}..{hi}"
        );
    }
}
