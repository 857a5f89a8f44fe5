//! `ros2msg` schemas: the text of a message's `.msg` definition, then each
//! type it uses after a line of 80 `=` and a `MSG: pkg/Type` line, as
//! rosbag2 writes them. Those of the messages written are below; those of the
//! messages read are parsed and their fields checked, because CDR carries no
//! field names: a schema with other fields would be decoded as garbage.

const SEPARATOR: &str =
    "================================================================================";

const TIME: &str = "int32 sec\nuint32 nanosec\n";
const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const IMAGE: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
                     uint8 is_bigendian\nuint32 step\nuint8[] data\n";
const ROI: &str =
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n";
const CAMERA_INFO: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
                           string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\n\
                           float64[12] p\nuint32 binning_x\nuint32 binning_y\n\
                           sensor_msgs/RegionOfInterest roi\n";
const DISPARITY_IMAGE: &str = "std_msgs/Header header\nsensor_msgs/Image image\nfloat32 f\n\
                               float32 t\nsensor_msgs/RegionOfInterest valid_window\n\
                               float32 min_disparity\nfloat32 max_disparity\nfloat32 delta_d\n";
const POINT_FIELD: &str = "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n\
                           uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n\
                           string name\nuint32 offset\nuint8 datatype\nuint32 count\n";
const POINT_CLOUD2: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
                            sensor_msgs/PointField[] fields\nbool is_bigendian\n\
                            uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n";

/// A message type written: its name and its full `ros2msg` schema.
pub struct Written {
    pub name: &'static str,
    top: &'static str,
    uses: &'static [(&'static str, &'static str)],
}

impl Written {
    pub fn schema(&self) -> String {
        let mut text = self.top.to_owned();
        for (name, body) in self.uses {
            text.push_str(&format!("{SEPARATOR}\nMSG: {name}\n{body}"));
        }
        text
    }
}

const HEADER_USES: [(&str, &str); 2] = [
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
];

pub const IMAGE_MSG: Written = Written {
    name: "sensor_msgs/msg/Image",
    top: IMAGE,
    uses: &HEADER_USES,
};

pub const CAMERA_INFO_MSG: Written = Written {
    name: "sensor_msgs/msg/CameraInfo",
    top: CAMERA_INFO,
    uses: &[
        HEADER_USES[0],
        HEADER_USES[1],
        ("sensor_msgs/RegionOfInterest", ROI),
    ],
};

pub const DISPARITY_IMAGE_MSG: Written = Written {
    name: "stereo_msgs/msg/DisparityImage",
    top: DISPARITY_IMAGE,
    uses: &[
        HEADER_USES[0],
        HEADER_USES[1],
        ("sensor_msgs/Image", IMAGE),
        ("sensor_msgs/RegionOfInterest", ROI),
    ],
};

pub const POINT_CLOUD2_MSG: Written = Written {
    name: "sensor_msgs/msg/PointCloud2",
    top: POINT_CLOUD2,
    uses: &[
        HEADER_USES[0],
        HEADER_USES[1],
        ("sensor_msgs/PointField", POINT_FIELD),
    ],
};

/// The message types read, and the fields their decoders expect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Read {
    Image,
    CompressedImage,
    CameraInfo,
}

impl Read {
    /// The type a schema name names (`sensor_msgs/msg/Image` or, as ROS 1
    /// tools write it, `sensor_msgs/Image`), if one read.
    pub fn from_name(name: &str) -> Option<Read> {
        match name.replace("/msg/", "/").as_str() {
            "sensor_msgs/Image" => Some(Read::Image),
            "sensor_msgs/CompressedImage" => Some(Read::CompressedImage),
            "sensor_msgs/CameraInfo" => Some(Read::CameraInfo),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Read::Image => "sensor_msgs/msg/Image",
            Read::CompressedImage => "sensor_msgs/msg/CompressedImage",
            Read::CameraInfo => "sensor_msgs/msg/CameraInfo",
        }
    }

    /// (type without its package, name) of each top-level field, in order.
    fn fields(self) -> &'static [(&'static str, &'static str)] {
        match self {
            Read::Image => &[
                ("Header", "header"),
                ("uint32", "height"),
                ("uint32", "width"),
                ("string", "encoding"),
                ("uint8", "is_bigendian"),
                ("uint32", "step"),
                ("uint8[]", "data"),
            ],
            Read::CompressedImage => &[
                ("Header", "header"),
                ("string", "format"),
                ("uint8[]", "data"),
            ],
            Read::CameraInfo => &[
                ("Header", "header"),
                ("uint32", "height"),
                ("uint32", "width"),
                ("string", "distortion_model"),
                ("float64[]", "d"),
                ("float64[9]", "k"),
                ("float64[9]", "r"),
                ("float64[12]", "p"),
                ("uint32", "binning_x"),
                ("uint32", "binning_y"),
                ("RegionOfInterest", "roi"),
            ],
        }
    }

    /// Parses `schema` and checks that its top-level fields are the ones
    /// decoded; the error says which line or field is wrong.
    pub fn check_schema(self, schema: &[u8]) -> Result<(), String> {
        let text = std::str::from_utf8(schema).map_err(|_| "the schema is not UTF-8".to_owned())?;
        let mut sections = text.split(SEPARATOR);
        let top = sections.next().unwrap_or_default();
        let fields = parse_section(top, 0)?;
        let mut line = top.lines().count();
        for section in sections {
            let mut lines = section.trim_start_matches('\n').lines();
            let named = lines.next().unwrap_or_default();
            if !named.starts_with("MSG: ") {
                return Err(format!(
                    "line {}: a section of the schema starts with '{named}', not 'MSG: pkg/Type'",
                    line + 1
                ));
            }
            parse_section(section, line)?;
            line += section.lines().count();
        }
        let expected = self.fields();
        let found: Vec<(String, &str)> = fields
            .iter()
            .map(|(ty, name)| (unqualified(ty), *name))
            .collect();
        let same = found.len() == expected.len()
            && found
                .iter()
                .zip(expected)
                .all(|((t, n), (et, en))| t == et && n == en);
        if !same {
            let list = |f: &mut dyn Iterator<Item = String>| f.collect::<Vec<_>>().join(", ");
            return Err(format!(
                "the schema declares the fields [{}], not the [{}] this reader decodes",
                list(&mut found.iter().map(|(t, n)| format!("{t} {n}"))),
                list(&mut expected.iter().map(|(t, n)| format!("{t} {n}")))
            ));
        }
        Ok(())
    }
}

/// `pkg/Type[]` -> `Type[]`, and bounds dropped (`string<=8` -> `string`,
/// `uint8[<=10]` -> `uint8[]`): a bound does not change the CDR.
fn unqualified(ty: &str) -> String {
    let ty = ty.rsplit('/').next().unwrap_or(ty);
    let (base, array) = ty.split_once('[').map_or((ty, None), |(b, a)| (b, Some(a)));
    let base = base.split_once("<=").map_or(base, |(b, _)| b);
    match array {
        None => base.to_owned(),
        Some(a) if a.starts_with("<=") => format!("{base}[]"),
        Some(a) => format!("{base}[{a}"),
    }
}

/// The (type, name) fields of one section, its constants and `MSG:` line
/// checked and left out. `first_line` numbers the lines in errors.
fn parse_section(section: &str, first_line: usize) -> Result<Vec<(&str, &str)>, String> {
    let mut fields = Vec::new();
    for (n, raw) in section.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or_default().trim();
        if line.is_empty() || line.starts_with("MSG: ") {
            continue;
        }
        let bad = |why: &str| format!("line {}: '{raw}': {why}", first_line + n + 1);
        let (ty, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| bad("not 'type name'"))?;
        let rest = rest.trim_start();
        let (name, constant) = match rest.split_once('=') {
            Some((name, _value)) => (name.trim(), true),
            None => (rest.split_whitespace().next().unwrap_or_default(), false),
        };
        if !is_type(ty) {
            return Err(bad("not a field type"));
        }
        if !is_identifier(name) {
            return Err(bad("not a field name"));
        }
        if !constant {
            fields.push((ty, name));
        }
    }
    Ok(fields)
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic())
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// `name`, `pkg/name` or `pkg/msg/name`, then optionally `[]`, `[N]` or
/// `[<=N]`; `string<=N` bounds a string.
fn is_type(ty: &str) -> bool {
    let (base, array) = match ty.split_once('[') {
        Some((base, rest)) => (base, Some(rest)),
        None => (ty, None),
    };
    let array_ok = array.is_none_or(|a| {
        let inner = a.strip_suffix(']').unwrap_or("x");
        let digits = inner.strip_prefix("<=").unwrap_or(inner);
        digits.chars().all(|c| c.is_ascii_digit())
    });
    let base = base.split_once("<=").map_or(base, |(b, n)| {
        match n.chars().all(|c| c.is_ascii_digit()) && !n.is_empty() {
            true => b,
            false => "",
        }
    });
    array_ok && !base.is_empty() && base.split('/').all(is_identifier)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schemas_written_check_as_read() {
        // CameraInfo is both written and read: its schema must pass its own check.
        assert_eq!(
            Read::CameraInfo.check_schema(CAMERA_INFO_MSG.schema().as_bytes()),
            Ok(())
        );
        assert_eq!(
            Read::Image.check_schema(IMAGE_MSG.schema().as_bytes()),
            Ok(())
        );
    }

    #[test]
    fn schemas_that_do_not_parse_or_fit_are_refused() {
        let e = Read::Image
            .check_schema(b"uint32 height width extra\nstd_msgs/Header")
            .unwrap_err();
        assert!(e.contains("line 2") && e.contains("not 'type name'"), "{e}");
        let e = Read::Image.check_schema(b"uint32[x height").unwrap_err();
        assert!(e.contains("not a field type"), "{e}");
        let e = Read::CompressedImage
            .check_schema(b"std_msgs/Header header\nuint8[] data\nstring format")
            .unwrap_err();
        assert!(e.contains("not the [Header header, string format"), "{e}");
        let e = Read::Image.check_schema(&[0xff, 0xfe]).unwrap_err();
        assert!(e.contains("UTF-8"), "{e}");
    }

    #[test]
    fn constants_comments_and_bounds_parse() {
        let text = "# a comment\nuint8 RGB=1 # why\nstd_msgs/msg/Header header\nstring<=8 format\n\
                    uint8[<=10] data\n";
        assert_eq!(Read::CompressedImage.check_schema(text.as_bytes()), Ok(()));
    }
}
