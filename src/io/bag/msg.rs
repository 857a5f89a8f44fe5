//! The ROS 2 messages read and written, field for field as their `.msg`
//! files declare them (see [`super::schema`]), with their CDR layouts.

use super::cdr::{CdrReader, CdrResult, CdrWriter};

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch of the clock that stamped it.
    pub fn nanos(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut CdrReader) -> CdrResult<Self> {
        let stamp = Time {
            sec: r.i32("header.stamp.sec")?,
            nanosec: r.u32("header.stamp.nanosec")?,
        };
        Ok(Header {
            stamp,
            frame_id: r.string("header.frame_id")?,
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
    }
}

/// `sensor_msgs/Image`: `height` rows of `step` bytes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: Vec<u8>,
}

impl Image {
    pub fn decode(message: &[u8]) -> CdrResult<Self> {
        let r = &mut CdrReader::new(message)?;
        Ok(Image {
            header: Header::read(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.bytes("data")?.to_vec(),
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.bytes(&self.data);
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::default();
        self.write(&mut w);
        w.finish()
    }
}

/// `sensor_msgs/CompressedImage`: a JPEG or PNG file in `data`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

impl CompressedImage {
    pub fn decode(message: &[u8]) -> CdrResult<Self> {
        let r = &mut CdrReader::new(message)?;
        Ok(CompressedImage {
            header: Header::read(r)?,
            format: r.string("format")?,
            data: r.bytes("data")?.to_vec(),
        })
    }
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

impl RegionOfInterest {
    fn read(r: &mut CdrReader) -> CdrResult<Self> {
        Ok(RegionOfInterest {
            x_offset: r.u32("roi.x_offset")?,
            y_offset: r.u32("roi.y_offset")?,
            height: r.u32("roi.height")?,
            width: r.u32("roi.width")?,
            do_rectify: r.bool("roi.do_rectify")?,
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        for v in [self.x_offset, self.y_offset, self.height, self.width] {
            w.u32(v);
        }
        w.bool(self.do_rectify);
    }
}

/// `sensor_msgs/CameraInfo` (row-major `k`, `r`, `p`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    pub fn decode(message: &[u8]) -> CdrResult<Self> {
        let r = &mut CdrReader::new(message)?;
        Ok(CameraInfo {
            header: Header::read(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            distortion_model: r.string("distortion_model")?,
            d: r.f64_seq("d")?,
            k: r.f64_array("k")?,
            r: r.f64_array("r")?,
            p: r.f64_array("p")?,
            binning_x: r.u32("binning_x")?,
            binning_y: r.u32("binning_y")?,
            roi: RegionOfInterest::read(r)?,
        })
    }

    pub fn encode(&self) -> Vec<u8> {
        let w = &mut CdrWriter::default();
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.count(self.d.len());
        w.f64s(&self.d);
        w.f64s(&self.k);
        w.f64s(&self.r);
        w.f64s(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        self.roi.write(w);
        std::mem::take(w).finish()
    }
}

/// `stereo_msgs/DisparityImage`: depth is `f * t / d`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DisparityImage {
    pub header: Header,
    pub image: Image,
    pub f: f32,
    pub t: f32,
    pub valid_window: RegionOfInterest,
    pub min_disparity: f32,
    pub max_disparity: f32,
    pub delta_d: f32,
}

impl DisparityImage {
    pub fn encode(&self) -> Vec<u8> {
        let w = &mut CdrWriter::default();
        self.header.write(w);
        self.image.write(w);
        w.f32(self.f);
        w.f32(self.t);
        self.valid_window.write(w);
        w.f32(self.min_disparity);
        w.f32(self.max_disparity);
        w.f32(self.delta_d);
        std::mem::take(w).finish()
    }
}

/// `sensor_msgs/PointField`: a float32 field is datatype 7.
#[derive(Debug, Clone, PartialEq)]
pub struct PointField {
    pub name: &'static str,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

pub const FLOAT32: u8 = 7;

/// `sensor_msgs/PointCloud2`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud2 {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    pub is_dense: bool,
}

impl PointCloud2 {
    pub fn encode(&self) -> Vec<u8> {
        let w = &mut CdrWriter::default();
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        w.count(self.fields.len());
        for field in &self.fields {
            w.string(field.name);
            w.u32(field.offset);
            w.u8(field.datatype);
            w.u32(field.count);
        }
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(&self.data);
        w.bool(self.is_dense);
        std::mem::take(w).finish()
    }
}
