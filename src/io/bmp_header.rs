//! What a BMP the decoder refused holds, from its headers: the variants
//! that the image crate does not read, in words a user can act on.

use std::io::{Read, Seek};

/// The unsupported variant the file and DIB headers of the BMP in `reader`
/// (read from its start) name; `None` when they show none (the decoder's
/// own message then stands).
pub(crate) fn unsupported(reader: &mut (impl Read + Seek)) -> Option<String> {
    reader.rewind().ok()?;
    let mut head = [0u8; 34];
    reader.take(34).read_exact(&mut head).ok()?;
    let dib_size = u32::from_le_bytes(head[14..18].try_into().ok()?);
    let compression = u32::from_le_bytes(head[30..34].try_into().ok()?);
    const RESAVE: &str = "save it as a Windows BMP (a 40-byte or later header) or a PNG";
    match (dib_size, compression) {
        (16 | 64, _) => Some(format!("OS/2 2.x BMP headers are not supported; {RESAVE}")),
        (_, 4) => Some(format!(
            "a BMP that holds a JPEG is not supported; {RESAVE}"
        )),
        (_, 5) => Some(format!("a BMP that holds a PNG is not supported; {RESAVE}")),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use crate::io::image::load_image;
    use crate::testing::TempDir;

    /// A 2x2 24-bit BMP whose DIB header is `dib_size` bytes with `compression`.
    fn bmp(dib_size: u32, compression: u32) -> Vec<u8> {
        let mut dib = vec![0u8; dib_size as usize];
        dib[..4].copy_from_slice(&dib_size.to_le_bytes());
        if dib_size >= 16 {
            dib[4..8].copy_from_slice(&2u32.to_le_bytes());
            dib[8..12].copy_from_slice(&2u32.to_le_bytes());
            dib[12..14].copy_from_slice(&1u16.to_le_bytes());
            dib[14..16].copy_from_slice(&24u16.to_le_bytes());
        }
        if dib_size >= 20 {
            dib[16..20].copy_from_slice(&compression.to_le_bytes());
        }
        let pixels = [7u8; 16];
        let start = 14 + dib.len() as u32;
        let mut out = b"BM".to_vec();
        out.extend((start + 16).to_le_bytes());
        out.extend([0; 4]);
        out.extend(start.to_le_bytes());
        [out, dib, pixels.to_vec()].concat()
    }

    #[test]
    fn unsupported_bmp_variants_are_named_with_what_to_do() {
        let dir = TempDir::new("bmp-header");
        let cases = [
            (
                64,
                0,
                "OS/2 2.x BMP headers are not supported; save it as a Windows BMP",
            ),
            (16, 0, "OS/2 2.x BMP headers are not supported"),
            (40, 4, "a BMP that holds a JPEG is not supported"),
            (40, 5, "a BMP that holds a PNG is not supported"),
        ];
        for (n, (dib_size, compression, expected)) in cases.into_iter().enumerate() {
            let path = dir.join(format!("b{n}.bmp"));
            std::fs::write(&path, bmp(dib_size, compression)).unwrap();
            let e = load_image(&path).unwrap_err().to_string();
            assert!(
                e.contains(expected) && e.contains(&format!("b{n}.bmp")),
                "{e}"
            );
        }
        let plain = dir.join("plain.bmp");
        std::fs::write(&plain, bmp(40, 0)).unwrap();
        assert_eq!(load_image(&plain).unwrap().at(1, 1, 1), 7.0);
    }
}
