//! What a disparity map gives beyond itself: the left-right consistency check
//! ([`lr_check`]), camera calibration files ([`calib`]), depth ([`depth`]) and
//! coloured point clouds ([`ply`]).

pub mod calib;
pub mod calib_formats;
pub mod depth;
pub mod lr_check;
pub mod ply;
pub mod rectify;
pub mod rig;

pub use calib::{Calibration, CalibrationFile};
pub use calib_formats::write_rectified_calib;
pub use depth::depth_map;
pub use lr_check::{consistency_mask, invalidate};
pub use ply::{check_max_depth, point_cloud, write_ply, Point};
pub use rectify::Rectifier;
pub use rig::{Camera, Distortion, Extrinsics, Rectification, Rig};
