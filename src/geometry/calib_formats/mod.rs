//! Calibration files of raw (not rectified) stereo rigs, read into a
//! [`Rig`]: OpenCV FileStorage (YAML as OpenCV 3, 4 and 5 write it, and
//! XML), a ROS `camera_info` pair, KITTI raw `calib_cam_to_cam.txt` and a
//! Kalibr `camchain.yaml`, told apart by their content.

mod distortion;
mod kalibr;
mod kitti_raw;
mod opencv;
mod rectified;
mod ros;
mod tree;
mod validate;
mod write;

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::rig::Rig;
use crate::io::image::MAX_IMAGE_SIDE;
use crate::io::{Size, MAX_TEXT_BYTES};

use tree::{Field, Node};

pub(crate) use rectified::rectified_calibration;
pub use rectified::RECTIFY_FIRST;
#[cfg(feature = "bag")]
pub(crate) use ros::{ros_rig, RosCamera};
pub use write::write_rectified_calib;

/// The formats, as content tells them apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    OpenCv,
    Ros,
    Kalibr,
    KittiRaw,
}

impl Rig {
    /// Reads a calibration file; `right` is the right camera's file of a
    /// ROS `camera_info` pair (`path` the left one's) and must be absent for
    /// the formats that hold both cameras. The rig is validated
    /// ([`Rig::validate`]); each error names the file and the key.
    pub fn read(path: impl AsRef<Path>, right: Option<&Path>) -> Result<Rig> {
        let path = path.as_ref();
        let bytes = crate::io::read_bytes(path, MAX_TEXT_BYTES)?;
        let right_bytes = match right {
            Some(r) => Some((crate::io::read_bytes(r, MAX_TEXT_BYTES)?, r)),
            None => None,
        };
        let right = right_bytes.as_ref().map(|(b, p)| (b.as_slice(), *p));
        Rig::decode(&bytes, path, right)
    }

    /// [`Rig::read`] of a file's bytes, UTF-8 text of at most
    /// [`MAX_TEXT_BYTES`]; `source` names them in errors.
    pub fn decode(
        bytes: &[u8],
        source: impl AsRef<Path>,
        right: Option<(&[u8], &Path)>,
    ) -> Result<Rig> {
        let path = source.as_ref();
        let text = text(bytes, path)?;
        // A file of no known key is read as OpenCV's, whose reader names the
        // keys it misses.
        match (detect(text).unwrap_or(Format::OpenCv), right) {
            (Format::Ros, Some((right_bytes, right_path))) => {
                ros::read(text, path, self::text(right_bytes, right_path)?, right_path)
            }
            (Format::Ros, None) => Err(Error::format(
                path,
                "a ROS camera_info file holds one camera: the right camera's file is needed too",
            )),
            (format, Some((_, right_path))) => Err(Error::format(
                right_path,
                format!(
                    "a right camera's file is only read beside a ROS camera_info file, \
                     but {} is {}, which holds both cameras",
                    path.display(),
                    format.name()
                ),
            )),
            (Format::OpenCv, None) => opencv::read(text, path),
            (Format::Kalibr, None) => kalibr::read(&Node::from_yaml(text, path)?, path),
            (Format::KittiRaw, None) => kitti_raw::read(text, path),
        }
    }
}

impl Format {
    fn name(self) -> &'static str {
        match self {
            Format::OpenCv => "an OpenCV FileStorage file",
            Format::Ros => "a ROS camera_info file",
            Format::Kalibr => "a Kalibr camchain.yaml",
            Format::KittiRaw => "a KITTI calib_cam_to_cam.txt",
        }
    }
}

/// The format by the first key that only it has; `None` where no line
/// starts with one (an XML file, a file of none of them).
fn detect(text: &str) -> Option<Format> {
    let line_keys = text
        .lines()
        .filter_map(|l| l.split_once(':').map(|(k, _)| k.trim()));
    for key in line_keys {
        match key {
            "calib_time" | "K_02" | "P_rect_02" | "S_02" => return Some(Format::KittiRaw),
            "camera_matrix" | "projection_matrix" => return Some(Format::Ros),
            "cam0" => return Some(Format::Kalibr),
            "M1" | "K1" | "cameraMatrix1" => return Some(Format::OpenCv),
            _ => {}
        }
    }
    None
}

/// Whether `text` is a calibration of a raw rig that [`Rig::read`] reads and
/// the rectified readers of [`crate::geometry::calib`] do not: OpenCV
/// FileStorage, ROS, Kalibr.
pub(crate) fn is_rig_file(text: &str) -> bool {
    let start = text.trim_start();
    start.starts_with('<')
        || start.starts_with("%YAML")
        || matches!(
            detect(text),
            Some(Format::OpenCv | Format::Ros | Format::Kalibr)
        )
}

/// UTF-8 text of at most [`MAX_TEXT_BYTES`], without a byte-order mark.
fn text<'a>(bytes: &'a [u8], path: &Path) -> Result<&'a str> {
    crate::io::check_len(bytes.len() as u64, MAX_TEXT_BYTES, path)?;
    let text = crate::bounded_read::utf8(bytes, path)?;
    Ok(text.strip_prefix('\u{feff}').unwrap_or(text))
}

/// An image size from a width and a height field, each a whole number in
/// 1..=[`MAX_IMAGE_SIDE`].
fn image_size(width: (f64, &Field), height: (f64, &Field)) -> Result<Size> {
    let side = |(v, field): (f64, &Field), what: &str| {
        let max = MAX_IMAGE_SIDE as f64;
        match v.fract() == 0.0 && (1.0..=max).contains(&v) {
            true => Ok(v as usize),
            false => Err(field.error(format_args!(
                "the image {what} {v} is not a whole number in 1..={MAX_IMAGE_SIDE}"
            ))),
        }
    };
    Ok(Size::new(side(height, "height")?, side(width, "width")?))
}

/// A size given as `[width, height]` in one field (OpenCV `imageSize`,
/// Kalibr `resolution`).
fn size_pair(field: &Field) -> Result<Size> {
    match field.vector()?[..] {
        [w, h] => image_size((w, field), (h, field)),
        ref v => Err(field.error(format_args!(
            "expected the image size as [width, height], got {} numbers",
            v.len()
        ))),
    }
}

/// A size given as two fields of one number each (`image_width`, `image_height`).
fn size_fields(width: &Field, height: &Field) -> Result<Size> {
    let one = |f: &Field| match f.numbers()?[..] {
        [v] => Ok(v),
        _ => Err(f.error("expected one number")),
    };
    image_size((one(width)?, width), (one(height)?, height))
}

/// A rig's refusal from [`Rig::check`], behind the file.
fn checked(rig: Rig, names: &validate::Names, path: &Path) -> Result<Rig> {
    rig.check(names).map_err(|m| Error::format(path, m))?;
    Ok(rig)
}
