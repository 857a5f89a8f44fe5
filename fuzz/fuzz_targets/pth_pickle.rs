//! The pickle inside a `.pth`: the input becomes `archive/data.pkl` of a
//! well-formed zip that also holds a few small storages (`archive/data/0` to
//! `3`), so mutations reach the unpickler instead of the zip reader.
#![no_main]

use std::io::{Cursor, Write};

use mcstereo::candle::Device;
use libfuzzer_sys::fuzz_target;
use mcstereo::checkpoint::weights::read_state_dict;
use mcstereo_fuzz::{assert_names, write_input};
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

/// Bytes of each storage entry: room for 1024 float32 values.
const STORAGE_BYTES: usize = 4096;

fn checkpoint_zip(pickle: &[u8]) -> Vec<u8> {
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    let stored = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    let storage: Vec<u8> = (0..STORAGE_BYTES).map(|i| (i % 251) as u8).collect();
    let mut entries: Vec<(String, &[u8])> = vec![
        ("archive/data.pkl".into(), pickle),
        ("archive/version".into(), b"3\n"),
    ];
    for key in 0..4 {
        entries.push((format!("archive/data/{key}"), &storage));
    }
    for (name, bytes) in entries {
        zip.start_file(name, stored).expect("zip entry");
        zip.write_all(bytes).expect("zip entry bytes");
    }
    zip.finish().expect("zip").into_inner()
}

fuzz_target!(|data: &[u8]| {
    let path = write_input("pickle.pth", &checkpoint_zip(data));
    if let Err(e) = read_state_dict(&path, &Device::Cpu) {
        assert_names(&e, &path);
    }
});
