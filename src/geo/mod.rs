//! Geodesy: the reference's local East-North-Up projection, UTM, bounding boxes, and where a
//! drive's frames are (trajectories, KITTI poses, OXTS records: [`positions`]).

pub mod bbox;
pub mod positions;
pub mod projection;
pub mod utm;
