//! Writing PyTorch-style checkpoints by hand: a tiny pickle writer and the
//! stored zip around it, for crafted (and hostile) state dicts.

use std::fs::File;
use std::io::Write;
use std::path::Path;

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

/// Writes a zip of stored (uncompressed) entries with the `zip` crate.
pub fn write_stored_zip<'a>(path: &Path, entries: impl IntoIterator<Item = (&'a str, &'a [u8])>) {
    write_zip(path, entries, CompressionMethod::Stored);
}

/// Writes a zip whose every entry is compressed with `method`.
pub fn write_zip<'a>(
    path: &Path,
    entries: impl IntoIterator<Item = (&'a str, &'a [u8])>,
    method: CompressionMethod,
) {
    let mut zip = ZipWriter::new(File::create(path).unwrap());
    let options = SimpleFileOptions::default().compression_method(method);
    for (name, bytes) in entries {
        zip.start_file(name, options).unwrap();
        zip.write_all(bytes).unwrap();
    }
    zip.finish().unwrap();
}

pub struct Pickle(Vec<u8>);

impl Default for Pickle {
    fn default() -> Self {
        Self::new()
    }
}

impl Pickle {
    pub fn new() -> Self {
        Pickle(vec![0x80, 0x02])
    }
    pub fn op(&mut self, op: u8) -> &mut Self {
        self.0.push(op);
        self
    }
    pub fn unicode(&mut self, s: &str) -> &mut Self {
        self.0.push(b'X');
        self.0.extend((s.len() as u32).to_le_bytes());
        self.0.extend(s.as_bytes());
        self
    }
    pub fn int(&mut self, v: i32) -> &mut Self {
        self.0.push(b'J');
        self.0.extend(v.to_le_bytes());
        self
    }
    /// BININT where `v` fits 32 bits, else LONG1 (8 bytes, two's complement).
    pub fn long(&mut self, v: i64) -> &mut Self {
        match i32::try_from(v) {
            Ok(v) => self.int(v),
            Err(_) => {
                self.0.extend([0x8a, 8]);
                self.0.extend(v.to_le_bytes());
                self
            }
        }
    }
    pub fn ints(&mut self, vs: &[i64]) -> &mut Self {
        self.op(b'(');
        for &v in vs {
            self.long(v);
        }
        self.op(b't')
    }
    pub fn global(&mut self, module: &str, name: &str) -> &mut Self {
        self.0.push(b'c');
        self.0.extend(module.as_bytes());
        self.0.push(b'\n');
        self.0.extend(name.as_bytes());
        self.0.push(b'\n');
        self
    }
    pub fn bytes(&mut self, raw: &[u8]) -> &mut Self {
        self.0.extend(raw);
        self
    }
    pub fn finish(&mut self) -> Vec<u8> {
        self.0.push(b'.');
        std::mem::take(&mut self.0)
    }
}

/// How one crafted tensor entry is pickled.
pub struct Crafted<'a> {
    pub name: &'a str,
    pub storage_class: &'a str,
    pub storage_key: &'a str,
    pub numel: i32,
    pub shape: &'a [i64],
    pub stride: &'a [i64],
    /// Elements of the persistent id tuple kept (5 is torch's).
    pub persistent_len: usize,
    /// Arguments of `_rebuild_tensor_v2` kept (6 is torch's).
    pub rebuild_len: usize,
    /// Where the tensor starts in its storage, in elements.
    pub offset: i32,
}

impl Default for Crafted<'_> {
    fn default() -> Self {
        Crafted {
            name: "module.w",
            storage_class: "FloatStorage",
            storage_key: "0",
            numel: 6,
            shape: &[2, 3],
            stride: &[3, 1],
            persistent_len: 5,
            rebuild_len: 6,
            offset: 0,
        }
    }
}

/// `{name: tensor}` as torch pickles it (protocol 2).
pub fn crafted_pickle(t: &Crafted) -> Vec<u8> {
    crafted_dict(std::slice::from_ref(t))
}

/// `{name: tensor, ...}` of every tensor in `tensors`, as torch pickles it.
pub fn crafted_dict(tensors: &[Crafted]) -> Vec<u8> {
    let mut p = Pickle::new();
    p.op(b'}');
    for t in tensors {
        push_entry(&mut p, t);
    }
    p.finish()
}

/// One `name: tensor` item, set into the dict on the stack.
fn push_entry(p: &mut Pickle, t: &Crafted) {
    p.unicode(t.name);
    p.global("torch._utils", "_rebuild_tensor_v2").op(b'(');
    let mut args = 0;
    let mut arg = |p: &mut Pickle, f: &dyn Fn(&mut Pickle)| {
        if args < t.rebuild_len {
            f(p);
        }
        args += 1;
    };
    arg(p, &|p| {
        p.op(b'(');
        let fields: [&dyn Fn(&mut Pickle); 5] = [
            &|p| {
                p.unicode("storage");
            },
            &|p| {
                p.global("torch", t.storage_class);
            },
            &|p| {
                p.unicode(t.storage_key);
            },
            &|p| {
                p.unicode("cpu");
            },
            &|p| {
                p.int(t.numel);
            },
        ];
        for f in fields.iter().take(t.persistent_len) {
            f(p);
        }
        p.op(b't').op(b'Q');
    });
    arg(p, &|p| {
        p.int(t.offset);
    });
    arg(p, &|p| {
        p.ints(t.shape);
    });
    arg(p, &|p| {
        p.ints(t.stride);
    });
    arg(p, &|p| {
        p.op(0x89);
    });
    arg(p, &|p| {
        p.global("collections", "OrderedDict").op(b')').op(b'R');
    });
    p.op(b't').op(b'R').op(b's');
}

/// A `.pth` zip holding `pickle` and one storage `archive/data/0` of `storage` bytes.
pub fn write_pth(path: &Path, pickle: &[u8], storage: &[u8]) {
    write_stored_zip(
        path,
        [
            ("archive/data.pkl", pickle),
            ("archive/byteorder", b"little".as_slice()),
            ("archive/data/0", storage),
            ("archive/version", b"3\n".as_slice()),
        ],
    );
}
