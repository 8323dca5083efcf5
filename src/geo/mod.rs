//! Geodesy: the reference's local East-North-Up projection, UTM, and bounding boxes.

pub mod bbox;
pub mod projection;
pub mod utm;
