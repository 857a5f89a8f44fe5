//! Every reader reads bytes as it reads a file: the same map, image,
//! calibration or tensors from the bytes as from the path, and errors that
//! name the source the caller gives (`<bytes>` here) as a path reader's
//! name the file. Every file is crafted here, or is a parity fixture.

mod common;

use std::io::Cursor;
use std::path::Path;

use candle_core::{Device, Tensor};
use common::pickle::write_stored_zip;
use mcstereo::checkpoint::weights::{decode_state_dict, read_state_dict, StateDict};
use mcstereo::geometry::Calibration;
use mcstereo::io::{
    decode_disparity, decode_image, decode_image_header, decode_npy_f32, decode_npy_i64,
    load_image, read_disparity, read_image_header, read_npy_f32, read_npy_i64, write_map,
    write_npy_f32, FloatMap, Size,
};
use mcstereo::testing::TempDir;
use mcstereo::{Error, MCStereo};

const SOURCE: &str = "<bytes>";

fn bytes_of(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

/// The error's message, which must name `<bytes>`.
fn names_source<T: std::fmt::Debug>(result: mcstereo::Result<T>) -> String {
    let text = result.expect_err("refused").to_string();
    assert!(text.contains(SOURCE), "does not name {SOURCE}: {text}");
    text
}

/// A 5x3 RGB image with distinct values, saved in each input format.
#[test]
fn images_from_bytes_and_from_files_are_the_same() {
    let dir = TempDir::new("bytes-images");
    let image =
        ::image::RgbImage::from_fn(5, 3, |x, y| ::image::Rgb([x as u8 * 40, y as u8 * 80, 7]));
    let formats = [
        ("a.png", ::image::ImageFormat::Png),
        ("a.jpg", ::image::ImageFormat::Jpeg),
        ("a.bmp", ::image::ImageFormat::Bmp),
        ("a.tif", ::image::ImageFormat::Tiff),
        ("a.ppm", ::image::ImageFormat::Pnm),
    ];
    for (name, format) in formats {
        let path = dir.join(name);
        image.save_with_format(&path, format).unwrap();
        let from_file = load_image(&path).unwrap();
        assert_eq!(from_file.size, Size::new(3, 5), "{name}");
        let bytes = bytes_of(&path);
        assert_eq!(
            decode_image(Cursor::new(&bytes), SOURCE).unwrap(),
            from_file,
            "{name}"
        );
        // Any reader that seeks, an open file too.
        let file = std::fs::File::open(&path).unwrap();
        assert_eq!(decode_image(file, SOURCE).unwrap(), from_file, "{name}");
        assert_eq!(
            decode_image_header(Cursor::new(&bytes), SOURCE).unwrap(),
            read_image_header(&path).unwrap(),
            "{name}"
        );
    }
}

#[test]
fn image_errors_from_bytes_name_the_source() {
    let text = names_source(decode_image(Cursor::new(b"not an image"), SOURCE));
    assert!(
        text.contains("not an image in a supported format"),
        "{text}"
    );
    // Cut inside its pixel data: refused from bytes as from a file.
    let dir = TempDir::new("bytes-image-cut");
    let path = dir.join("cut.png");
    ::image::RgbImage::from_pixel(64, 64, ::image::Rgb([9, 8, 7]))
        .save(&path)
        .unwrap();
    let bytes = bytes_of(&path);
    let cut = &bytes[..bytes.len() - 30];
    std::fs::write(&path, cut).unwrap();
    let from_file = load_image(&path).unwrap_err().to_string();
    let from_bytes = names_source(decode_image(Cursor::new(cut), SOURCE));
    let path_text = path.display().to_string();
    assert_eq!(from_bytes.replace(SOURCE, &path_text), from_file);
}

fn disparity() -> FloatMap {
    let data = vec![0.5, 1.0, 2.25, 3.0, 64.5, 100.0];
    FloatMap::disparity(Size::new(2, 3), data).unwrap()
}

/// `.npy`, `.pfm` and KITTI `.png`, told apart by their first bytes.
#[test]
fn disparity_maps_from_bytes_and_from_files_are_the_same() {
    let dir = TempDir::new("bytes-maps");
    for ext in ["npy", "pfm", "png"] {
        let path = dir.join(format!("d.{ext}"));
        write_map(&path, &disparity()).unwrap();
        let from_file = read_disparity(&path).unwrap();
        assert_eq!(from_file, disparity(), "{ext}");
        assert_eq!(
            decode_disparity(&bytes_of(&path), SOURCE).unwrap(),
            from_file,
            "{ext}"
        );
    }
    let text = names_source(decode_disparity(b"P6 not a map", SOURCE));
    assert!(text.contains(".npy, .pfm or .png"), "{text}");
    // A PFM cut short is refused from bytes with the file's words.
    let path = dir.join("d.pfm");
    let bytes = bytes_of(&path);
    let text = names_source(decode_disparity(&bytes[..bytes.len() - 4], SOURCE));
    assert!(
        text.contains("truncated") || text.contains("data"),
        "{text}"
    );
}

#[test]
fn npy_arrays_from_bytes_and_from_files_are_the_same() {
    let dir = TempDir::new("bytes-npy");
    let path = dir.join("a.npy");
    write_npy_f32(&path, &[2, 1, 2], &[1.5, -2.0, 3.25, 4.0]).unwrap();
    let bytes = bytes_of(&path);
    assert_eq!(
        decode_npy_f32(&bytes, SOURCE).unwrap(),
        read_npy_f32(&path).unwrap()
    );
    let text = names_source(decode_npy_i64(&bytes, SOURCE));
    assert_eq!(
        text.replace(SOURCE, &path.display().to_string()),
        read_npy_i64(&path).unwrap_err().to_string()
    );
}

const MIDDLEBURY: &str = "cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]\n\
    cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]\n\
    doffs=124.343\nbaseline=193.001\nwidth=2964\nheight=1988\nndisp=270\n";

const KITTI: &str = "S_rect_02: 1.242000e+03 3.750000e+02\n\
    P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n\
    P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n";

#[test]
fn calibrations_from_bytes_and_from_files_are_the_same() {
    let dir = TempDir::new("bytes-calib");
    for (name, text) in [("calib.txt", MIDDLEBURY), ("calib_cam_to_cam.txt", KITTI)] {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let from_file = Calibration::read(&path).unwrap();
        assert_eq!(
            Calibration::decode(text.as_bytes(), SOURCE).unwrap(),
            from_file,
            "{name}"
        );
    }
    assert_eq!(
        Calibration::decode(MIDDLEBURY.as_bytes(), SOURCE)
            .unwrap()
            .focal,
        3979.911
    );
    let text = names_source(Calibration::decode(b"cam0=[1 0 2; 0 1 3; 0 0 1]\n", SOURCE));
    assert!(
        text.contains("doffs") || text.contains("baseline"),
        "{text}"
    );
    let text = names_source(Calibration::decode(b"doffs=1\xff\n", SOURCE));
    assert!(text.contains("is not UTF-8 text"), "{text}");
}

/// The tensor's bytes as stored, through candle's safetensors view of it.
fn bits(t: &Tensor) -> Vec<u8> {
    safetensors::View::data(t).into_owned()
}

fn assert_same_tensors(a: &StateDict, b: &StateDict) {
    assert_eq!(a.len(), b.len());
    for (name, tensor) in a {
        let other = &b[name];
        assert_eq!(
            (tensor.dtype(), tensor.dims()),
            (other.dtype(), other.dims()),
            "{name}"
        );
        assert_eq!(bits(tensor), bits(other), "{name}");
    }
}

/// The parity checkpoint as a `.pth` and as a `.safetensors`, read from
/// bytes and from files, tensor for tensor, bit for bit; and a model loaded
/// from each.
#[test]
fn checkpoints_from_bytes_and_from_files_are_the_same() {
    let pth = common::fixture_path("case-a", "checkpoint.pth");
    let from_file = read_state_dict(&pth, &Device::Cpu).unwrap();
    let pth_bytes = bytes_of(&pth);
    assert_same_tensors(
        &decode_state_dict(&pth_bytes, SOURCE, &Device::Cpu).unwrap(),
        &from_file,
    );
    let dir = TempDir::new_in(Path::new(env!("CARGO_TARGET_TMPDIR")), "bytes-ckpt");
    let st = dir.join("model.safetensors");
    candle_core::safetensors::save(&from_file, &st).unwrap();
    let st_bytes = bytes_of(&st);
    assert_same_tensors(&read_state_dict(&st, &Device::Cpu).unwrap(), &from_file);
    assert_same_tensors(
        &decode_state_dict(&st_bytes, SOURCE, &Device::Cpu).unwrap(),
        &from_file,
    );
    for bytes in [&pth_bytes, &st_bytes] {
        let model = MCStereo::builder().load_bytes(bytes, SOURCE);
        assert!(model.is_ok(), "{:?}", model.err());
    }
}

/// The checks of a file apply to bytes: non-finite weights, the zip's
/// layout, a legacy pickle, a safetensors header that lies.
#[test]
fn checkpoint_refusals_from_bytes_name_the_source() {
    let pth = common::fixture_path("case-a", "checkpoint.pth");
    let mut sd = read_state_dict(&pth, &Device::Cpu).unwrap();
    let stem = "fnet.backbone.stem_0.weight";
    let t = &sd[stem];
    let mut values = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    values[0] = f32::NAN;
    let nan = Tensor::from_vec(values, t.dims(), &Device::Cpu).unwrap();
    sd.insert(stem.to_string(), nan);
    let dir = TempDir::new_in(Path::new(env!("CARGO_TARGET_TMPDIR")), "bytes-ckpt-bad");
    let path = dir.join("nan.safetensors");
    candle_core::safetensors::save(&sd, &path).unwrap();
    let bytes = bytes_of(&path);
    let e = MCStereo::builder()
        .load_bytes(&bytes, SOURCE)
        .expect_err("refused");
    assert!(matches!(e, Error::Weights { .. }), "{e:?}");
    let text = e.to_string();
    assert!(
        text.contains(SOURCE) && text.contains(&format!("{stem} holds 1 NaN")),
        "{text}"
    );
    let allowed = MCStereo::builder()
        .allow_nonfinite(true)
        .load_bytes(&bytes, SOURCE);
    assert!(allowed.is_ok(), "{:?}", allowed.err());

    let lying = [&40u64.to_le_bytes()[..], b"{}"].concat();
    let text = names_source(decode_state_dict(&lying, SOURCE, &Device::Cpu));
    assert!(text.contains("not a valid safetensors file"), "{text}");
    let text = names_source(decode_state_dict(b"\x80\x02}q\x00.", SOURCE, &Device::Cpu));
    assert!(text.contains("legacy (non-zip) PyTorch pickle"), "{text}");
    let script = dir.join("script.pt");
    write_stored_zip(
        &script,
        [("m/data.pkl", &b"."[..]), ("m/constants.pkl", &b"."[..])],
    );
    let text = names_source(decode_state_dict(&bytes_of(&script), SOURCE, &Device::Cpu));
    assert!(text.contains("TorchScript archive"), "{text}");
}
