//! LiDAR scans: reading KITTI `.bin` / `.label` files and the reference loader's pre-processing
//! ([`lidar`]: filter, polar grid, features, visibility), with the SemanticKITTI learning map
//! ([`semantic`]).

pub mod lidar;
pub mod semantic;
