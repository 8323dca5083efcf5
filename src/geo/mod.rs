//! Geodesy: the reference's local East-North-Up projection and UTM.

pub mod projection;
pub mod utm;
