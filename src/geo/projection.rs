//! The local East-North frame of a region: an exact WGS84 ECEF -> topocentric (ENU) transform
//! at a reference point, as `maploc/utils/geo_opensfm.py` computes it (spec §1.1).
//!
//! The reference inverts the 4x4 topocentric->ECEF matrix with `numpy.linalg.inv`; we apply the
//! rigid inverse to the ECEF difference, which agrees to ~1e-9 m and loses less precision.
//! Unlike the reference, a point outside the ±25 km domain is an error, never `(0, 0)`.

use crate::consts::{MAX_EXTENT_M, WGS84_A, WGS84_B};

/// A point outside the valid domain of a projection.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "({lat}, {lon}) lies {east:.0} m east and {north:.0} m north of the projection origin, outside its ±25 km domain"
)]
pub struct OutOfDomain {
    pub lat: f64,
    pub lon: f64,
    pub east: f64,
    pub north: f64,
}

/// WGS84 geodetic (degrees, metres) to ECEF, with the reference's operation order.
fn ecef_from_lla(lat: f64, lon: f64, alt: f64) -> [f64; 3] {
    let (a2, b2) = (WGS84_A * WGS84_A, WGS84_B * WGS84_B);
    let (slat, clat) = lat.to_radians().sin_cos();
    let (slon, clon) = lon.to_radians().sin_cos();
    let l = 1.0 / (a2 * clat * clat + b2 * slat * slat).sqrt();
    [(a2 * l + alt) * clat * clon, (a2 * l + alt) * clat * slon, (b2 * l + alt) * slat]
}

/// ECEF to WGS84 geodetic (degrees, metres), Bowring's closed form as in `lla_from_ecef`.
fn lla_from_ecef(x: f64, y: f64, z: f64) -> (f64, f64, f64) {
    let (a, b) = (WGS84_A, WGS84_B);
    let ea2 = (a * a - b * b) / (a * a);
    let eb2 = (a * a - b * b) / (b * b);
    let p = (x * x + y * y).sqrt();
    let theta = (z * a).atan2(p * b);
    let lon = y.atan2(x);
    let (st, ct) = theta.sin_cos();
    let lat = (z + eb2 * b * st * st * st).atan2(p - ea2 * a * ct * ct * ct);
    let n = a / (1.0 - ea2 * lat.sin() * lat.sin()).sqrt();
    (lat.to_degrees(), lon.to_degrees(), p / lat.cos() - n)
}

/// A topocentric East-North(-Up) projection at a reference point (altitude 0 unless built
/// with [`Projection::with_alt`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    lat: f64,
    lon: f64,
    alt: f64,
    origin: [f64; 3],
    // sin/cos of the reference latitude (a) and longitude (o)
    sa: f64,
    ca: f64,
    so: f64,
    co: f64,
}

impl Projection {
    /// A projection centred at `(lat, lon)` in degrees, altitude 0.
    pub fn new(lat: f64, lon: f64) -> Projection {
        Projection::with_alt(lat, lon, 0.0)
    }

    /// A topocentric frame at `(lat, lon, alt)`, for 3-D poses (KITTI trajectories).
    pub fn with_alt(lat: f64, lon: f64, alt: f64) -> Projection {
        let (sa, ca) = lat.to_radians().sin_cos();
        let (so, co) = lon.to_radians().sin_cos();
        Projection { lat, lon, alt, origin: ecef_from_lla(lat, lon, alt), sa, ca, so, co }
    }

    /// `Projection.from_points`: the midpoint of the lat/lon bounding box of the points
    /// (`(min + max) / 2` per coordinate). `None` for no points.
    pub fn from_points(points: impl IntoIterator<Item = (f64, f64)>) -> Option<Projection> {
        let b = super::bbox::bounds_xy(points.into_iter().map(|(lat, lon)| [lon, lat]))?;
        Some(Projection::new((b.min().y + b.max().y) / 2.0, (b.min().x + b.max().x) / 2.0))
    }

    /// The reference point `(lat, lon)` in degrees.
    pub fn origin(&self) -> (f64, f64) {
        (self.lat, self.lon)
    }

    /// The reference point's altitude in metres.
    pub fn alt(&self) -> f64 {
        self.alt
    }

    /// East and north in metres, with no domain check.
    pub fn project_unchecked(&self, lat: f64, lon: f64) -> [f64; 2] {
        let p = ecef_from_lla(lat, lon, 0.0);
        let d = [p[0] - self.origin[0], p[1] - self.origin[1], p[2] - self.origin[2]];
        let east = -self.so * d[0] + self.co * d[1];
        let north = -self.sa * self.co * d[0] - self.sa * self.so * d[1] + self.ca * d[2];
        [east, north]
    }

    /// East and north in metres; an error for a point more than 25 km east or north of the origin.
    pub fn project(&self, lat: f64, lon: f64) -> Result<[f64; 2], OutOfDomain> {
        let [east, north] = self.project_unchecked(lat, lon);
        if in_domain(east, north) {
            Ok([east, north])
        } else {
            Err(OutOfDomain { lat, lon, east, north })
        }
    }

    /// Latitude and longitude in degrees of the point `(east, north, 0)` of the frame.
    pub fn unproject(&self, east: f64, north: f64) -> (f64, f64) {
        let (lat, lon, _) = self.unproject3(east, north, 0.0);
        (lat, lon)
    }

    /// Latitude, longitude (degrees) and altitude (metres) of the point `(east, north, up)`.
    pub fn unproject3(&self, east: f64, north: f64, up: f64) -> (f64, f64, f64) {
        let (sa, ca, so, co) = (self.sa, self.ca, self.so, self.co);
        // columns E, N, U of the topocentric -> ECEF rotation
        let x = self.origin[0] - so * east - sa * co * north + ca * co * up;
        let y = self.origin[1] + co * east - sa * so * north + ca * so * up;
        let z = self.origin[2] + ca * north + sa * up;
        lla_from_ecef(x, y, z)
    }
}

/// Whether a projected point lies inside the ±25 km domain.
pub fn in_domain(east: f64, north: f64) -> bool {
    east.abs() <= MAX_EXTENT_M && north.abs() <= MAX_EXTENT_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origin_projects_to_zero_and_round_trips() {
        let p = Projection::new(48.98399076, 8.39246072);
        let [e, n] = p.project(48.98399076, 8.39246072).unwrap();
        assert!(e.abs() < 1e-9 && n.abs() < 1e-9);
        let [e, n] = p.project(48.99, 8.40).unwrap();
        let (lat, lon) = p.unproject(e, n);
        assert!((lat - 48.99).abs() < 1e-9 && (lon - 8.40).abs() < 1e-9, "{lat} {lon}");
    }

    #[test]
    fn far_points_are_errors() {
        let p = Projection::new(47.1365, 9.5215);
        assert!(p.project(47.1365, 9.9).is_err());
        assert!(p.project(47.40, 9.5215).is_err());
        assert!(p.project(47.2, 9.6).is_ok());
    }

    #[test]
    fn from_points_takes_bbox_midpoint() {
        let p = Projection::from_points([(1.0, 10.0), (3.0, 11.0), (2.0, 14.0)]).unwrap();
        assert_eq!(p.origin(), (2.0, 12.0));
        assert!(Projection::from_points(std::iter::empty()).is_none());
    }
}
