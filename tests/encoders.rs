//! The byte encoders a caller without files uses (the browser page, web/):
//! each gives the bytes of the file its writer writes, so a download from the
//! page is the file `mcstereo infer` would have written. The PLY is read back
//! by a PLY reader that is not ours; the .npy and the PNG by the library's
//! readers, against values worked out by hand (the browser test reads the
//! page's .npy with NumPy).

use std::path::Path;

use mcstereo::geometry::{encode_ply, write_ply, Point};
use mcstereo::io::{encode_kitti_png, encode_npy_map, write_kitti_png, write_npy_map};
use mcstereo::io::{FloatMap, Size};
use mcstereo::testing::TempDir;
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{DefaultElement, Property};

/// A disparity 3 rows high and 2 wide, with an unknown pixel and one that saturates the KITTI range.
fn map() -> FloatMap {
    let data = vec![0.5, 12.25, f32::NAN, 300.0, 1e6, 0.001];
    FloatMap::disparity(Size::new(3, 2), data).unwrap()
}

/// The bytes of `encode(map)`, checked to be those of the file `write` writes.
fn encoded_as_written(
    name: &str,
    write: fn(&Path, &FloatMap) -> mcstereo::Result<()>,
    encode: fn(&FloatMap) -> mcstereo::Result<Vec<u8>>,
) -> Vec<u8> {
    let dir = TempDir::new("encode");
    let path = dir.join(name);
    write(&path, &map()).unwrap();
    let bytes = encode(&map()).unwrap();
    assert_eq!(bytes, std::fs::read(&path).unwrap(), "{name}");
    bytes
}

#[test]
fn the_npy_bytes_are_the_written_file() {
    let bytes = encoded_as_written("d.npy", |p, m| write_npy_map(p, m), encode_npy_map);
    let (shape, values) = mcstereo::io::decode_npy_f32(&bytes, "<bytes>").unwrap();
    assert_eq!(shape, [3, 2]);
    assert_eq!(values[..2], [0.5, 12.25]);
}

#[test]
fn the_kitti_png_bytes_are_the_written_file() {
    let bytes = encoded_as_written("d.png", |p, m| write_kitti_png(p, m), encode_kitti_png);
    let back = mcstereo::io::decode_kitti_png(&bytes, "<bytes>").unwrap();
    // round(d * 256) clamped to 1..=65535, 0 (read back as NaN) for unknown.
    let top = 65535.0 / 256.0;
    let want = [0.5, 12.25, f32::NAN, top, top, 1.0 / 256.0];
    assert_eq!(format!("{:?}", back.data), format!("{want:?}"));
}

#[test]
fn the_ply_bytes_are_the_written_file_and_read_back() {
    let points = [
        Point {
            position: [1.0, -2.5, 30.0],
            color: [255, 0, 7],
        },
        Point {
            position: [0.0, 0.25, 1e-3],
            color: [1, 2, 3],
        },
    ];
    let dir = TempDir::new("encode-ply");
    let path = dir.join("c.ply");
    write_ply(&path, &points).unwrap();
    let bytes = encode_ply(&points);
    assert_eq!(bytes, std::fs::read(&path).unwrap());
    let cloud = Parser::<DefaultElement>::new()
        .read_ply(&mut bytes.as_slice())
        .unwrap();
    let vertices = &cloud.payload["vertex"];
    assert_eq!(vertices.len(), 2);
    assert_eq!(vertices[0]["y"], Property::Float(-2.5));
    assert_eq!(vertices[1]["z"], Property::Float(1e-3));
    assert_eq!(vertices[0]["blue"], Property::UChar(7));
}

#[test]
fn an_invalid_map_is_refused_by_every_encoder() {
    let mut bad = map();
    bad.data.pop();
    assert!(encode_npy_map(&bad).is_err());
    assert!(encode_kitti_png(&bad).is_err());
}
