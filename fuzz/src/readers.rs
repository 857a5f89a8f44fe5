//! The bodies of the fuzz targets of the library's readers, one function a
//! target, each given the fuzz input's bytes. The fuzz binaries call them,
//! and so does `tests/fuzz_replay.rs` (which includes this file by path), so
//! that `cargo test` replays the seeds and the crash inputs through the
//! same code. Every reader that has a byte form is called in it, on the
//! bytes; only the model folder is written to files.

use std::io::{Cursor, Write};

use candle_core::Device;
use mcstereo::checkpoint::pretrained::{CONFIG_FILE, WEIGHTS_FILE};
use mcstereo::checkpoint::weights::decode_state_dict;
use mcstereo::geometry::{Calibration, Rig};
use mcstereo::io::{
    decode_image, decode_image_header, decode_kitti_png, decode_npy_f32, decode_npy_i64,
    decode_npy_map, decode_pfm,
};
use mcstereo::MCStereo;
use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipWriter};

use super::support::{assert_names, write_input, SOURCE};

/// A `.pth` (or `.safetensors`) checkpoint as it arrives from a stranger:
/// any bytes, read by `checkpoint::weights::decode_state_dict`.
pub fn pth(data: &[u8]) {
    if let Err(e) = decode_state_dict(data, SOURCE, &Device::Cpu) {
        assert_names(&e, SOURCE);
    }
}

/// The pickle inside a `.pth`: the input becomes `archive/data.pkl` of a
/// well-formed zip that also holds a few small storages, so mutations reach
/// the unpickler instead of the zip reader.
pub fn pth_pickle(data: &[u8]) {
    pth(&checkpoint_zip(data));
}

/// Bytes of each storage entry of [`checkpoint_zip`]: room for 1024 float32 values.
const STORAGE_BYTES: usize = 4096;

/// A stored zip of `pickle` as `archive/data.pkl`, `archive/version` and
/// storages `archive/data/0` to `3`.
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

/// A converted model folder, loaded by `MCStereo::from_pretrained`: the
/// input is the config, a NUL byte, then the safetensors file (JSON holds no
/// NUL; without one the weights are empty). A folder is read from files.
pub fn pretrained_folder(data: &[u8]) {
    let (config, weights) = match data.iter().position(|&b| b == 0) {
        Some(nul) => (&data[..nul], &data[nul + 1..]),
        None => (data, &[][..]),
    };
    let config_path = write_input(&format!("model/{CONFIG_FILE}"), config);
    write_input(&format!("model/{WEIGHTS_FILE}"), weights);
    let folder = config_path.parent().expect("the model folder");
    let source = folder.to_str().expect("a UTF-8 scratch path");
    if let Err(e) = MCStereo::from_pretrained(source, &Device::Cpu) {
        assert_names(&e, folder);
    }
}

/// An input image (PNG, JPEG, BMP, TIFF, PNM, told apart by content): its
/// header alone (`io::decode_image_header`, what a run checks before any
/// decoding), then the whole image (`io::decode_image`), both with their limits.
pub fn image(data: &[u8]) {
    if let Err(e) = decode_image_header(Cursor::new(data), SOURCE) {
        assert_names(&e, SOURCE);
    }
    if let Err(e) = decode_image(Cursor::new(data), SOURCE) {
        assert_names(&e, SOURCE);
    }
}

/// A PFM disparity file (Middlebury, Scene Flow ground truth): `io::decode_pfm`.
pub fn pfm(data: &[u8]) {
    if let Err(e) = decode_pfm(data, SOURCE) {
        assert_names(&e, SOURCE);
    }
}

/// A `.npy` array read as a disparity map and as float32 and int64 arrays.
pub fn npy(data: &[u8]) {
    if let Err(e) = decode_npy_map(data, SOURCE) {
        assert_names(&e, SOURCE);
    }
    if let Err(e) = decode_npy_f32(data, SOURCE) {
        assert_names(&e, SOURCE);
    }
    if let Err(e) = decode_npy_i64(data, SOURCE) {
        assert_names(&e, SOURCE);
    }
}

/// A KITTI 16-bit disparity PNG: `io::decode_kitti_png`.
pub fn kitti_png(data: &[u8]) {
    if let Err(e) = decode_kitti_png(data, SOURCE) {
        assert_names(&e, SOURCE);
    }
}

/// A calibration file (Middlebury `calib.txt` or KITTI
/// `calib_cam_to_cam.txt`): `geometry::Calibration::decode`.
pub fn calib(data: &[u8]) {
    if let Err(e) = Calibration::decode(data, SOURCE) {
        assert_names(&e, SOURCE);
    }
}

/// A raw rig's calibration (OpenCV FileStorage YAML or XML, KITTI raw,
/// Kalibr): `geometry::Rig::decode`, alone and as both files of a ROS pair.
pub fn rig(data: &[u8]) {
    let source = std::path::Path::new(SOURCE);
    for right in [None, Some((data, source))] {
        if let Err(e) = Rig::decode(data, SOURCE, right) {
            assert_names(&e, SOURCE);
        }
    }
}
