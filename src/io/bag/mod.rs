//! ROS 2 bags in MCAP: stereo images (`sensor_msgs/Image`,
//! `CompressedImage`) and their `camera_info` read message by message, one
//! chunk in memory at a time, and disparity, depth, point clouds and the
//! rectified `camera_info` written as ROS 2 messages (see docs/bags.md). The
//! container is the `mcap` crate's; the CDR of these few messages is ours
//! ([`cdr`]), with their `ros2msg` schemas ([`schema`]).

pub mod camera_info;
pub mod cdr;
pub mod msg;
pub mod outputs;
pub mod pairing;
pub mod pixels;
pub mod reader;
pub mod schema;
pub mod writer;

pub use pairing::{Dropped, StampPairer};
pub use reader::{read_summary, seconds, BagMessage, BagReader};
pub use schema::Read as MessageKind;
pub use writer::BagWriter;
