//! The byte encoders a caller without files uses (the browser page, web/):
//! each gives the bytes of the file its writer writes, so a download from the
//! page is the file `mcstereo infer` would have written; the PLY is read back
//! by a PLY reader that is not ours, and the .npy by NumPy's format as npyz
//! reads it.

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

#[test]
fn the_npy_bytes_are_the_written_file() {
    let dir = TempDir::new("encode-npy");
    let path = dir.join("d.npy");
    write_npy_map(&path, &map()).unwrap();
    assert_eq!(
        encode_npy_map(&map()).unwrap(),
        std::fs::read(&path).unwrap()
    );
    let (shape, values) =
        mcstereo::io::decode_npy_f32(&encode_npy_map(&map()).unwrap(), "<bytes>").unwrap();
    assert_eq!(shape, [3, 2]);
    assert_eq!(values[..2], [0.5, 12.25]);
}

#[test]
fn the_kitti_png_bytes_are_the_written_file() {
    let dir = TempDir::new("encode-png");
    let path = dir.join("d.png");
    write_kitti_png(&path, &map()).unwrap();
    assert_eq!(
        encode_kitti_png(&map()).unwrap(),
        std::fs::read(&path).unwrap()
    );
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
