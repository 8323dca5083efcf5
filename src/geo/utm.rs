//! Universal Transverse Mercator on WGS84, by Krüger's n-series to sixth order (Karney 2011,
//! "Transverse Mercator with an accuracy of a few nanometers"): the metric in which the
//! reference's test database steps 1 m along roads (spec §5.2: UTM zone 32N for Karlsruhe).
//!
//! Within a zone the series is exact to a few nanometres, like PROJ's default `tmerc`
//! (Poder/Engsager), so results agree with pyproj far below the database's 1e-9 deg tolerance.

use crate::consts::WGS84_A;

/// WGS84 flattening (`WGS84_A` with the reference's `WGS84_B` differs by 1e-9 m; UTM is defined
/// on the exact ellipsoid).
const F: f64 = 1.0 / 298.257_223_563;
/// UTM central scale factor.
const K0: f64 = 0.9996;
/// False easting, metres.
const E0: f64 = 500_000.0;
/// False northing of the southern hemisphere, metres.
const N0_SOUTH: f64 = 10_000_000.0;

/// A UTM zone: number 1..=60 and hemisphere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Zone {
    pub number: u8,
    pub north: bool,
}

impl Zone {
    /// The standard zone of a point (6° bands from 180° W; the Norway and Svalbard exceptions
    /// are not applied).
    pub fn of(lat: f64, lon: f64) -> Zone {
        let lon = (lon + 180.0).rem_euclid(360.0);
        Zone { number: ((lon / 6.0).floor() as u8).min(59) + 1, north: lat >= 0.0 }
    }

    /// The central meridian in degrees.
    pub fn central_meridian(&self) -> f64 {
        self.number as f64 * 6.0 - 183.0
    }

    /// The EPSG code of this zone (326NN north, 327NN south).
    pub fn epsg(&self) -> u32 {
        (if self.north { 32600 } else { 32700 }) + self.number as u32
    }
}

struct Series {
    e: f64,
    a_rect: f64,
    alpha: [f64; 6],
    beta: [f64; 6],
}

fn series() -> &'static Series {
    static S: std::sync::OnceLock<Series> = std::sync::OnceLock::new();
    S.get_or_init(|| {
        let n = F / (2.0 - F);
        let (n2, n3) = (n * n, n * n * n);
        let (n4, n5, n6) = (n3 * n, n3 * n2, n3 * n3);
        let a_rect = WGS84_A / (1.0 + n) * (1.0 + n2 / 4.0 + n4 / 64.0 + n6 / 256.0);
        let alpha = [
            n / 2.0 - 2.0 * n2 / 3.0 + 5.0 * n3 / 16.0 + 41.0 * n4 / 180.0 - 127.0 * n5 / 288.0 + 7891.0 * n6 / 37800.0,
            13.0 * n2 / 48.0 - 3.0 * n3 / 5.0 + 557.0 * n4 / 1440.0 + 281.0 * n5 / 630.0 - 1983433.0 * n6 / 1935360.0,
            61.0 * n3 / 240.0 - 103.0 * n4 / 140.0 + 15061.0 * n5 / 26880.0 + 167603.0 * n6 / 181440.0,
            49561.0 * n4 / 161280.0 - 179.0 * n5 / 168.0 + 6601661.0 * n6 / 7257600.0,
            34729.0 * n5 / 80640.0 - 3418889.0 * n6 / 1995840.0,
            212378941.0 * n6 / 319334400.0,
        ];
        let beta = [
            n / 2.0 - 2.0 * n2 / 3.0 + 37.0 * n3 / 96.0 - n4 / 360.0 - 81.0 * n5 / 512.0 + 96199.0 * n6 / 604800.0,
            n2 / 48.0 + n3 / 15.0 - 437.0 * n4 / 1440.0 + 46.0 * n5 / 105.0 - 1118711.0 * n6 / 3870720.0,
            17.0 * n3 / 480.0 - 37.0 * n4 / 840.0 - 209.0 * n5 / 4480.0 + 5569.0 * n6 / 90720.0,
            4397.0 * n4 / 161280.0 - 11.0 * n5 / 504.0 - 830251.0 * n6 / 7257600.0,
            4583.0 * n5 / 161280.0 - 108847.0 * n6 / 3991680.0,
            20648693.0 * n6 / 638668800.0,
        ];
        Series { e: (F * (2.0 - F)).sqrt(), a_rect, alpha, beta }
    })
}

/// The conformal latitude's tangent τ' of the geodetic latitude's tangent τ.
fn tau_prime(tau: f64, e: f64) -> f64 {
    let s = (e * (e * tau / (1.0 + tau * tau).sqrt()).atanh()).sinh();
    tau * (1.0 + s * s).sqrt() - s * (1.0 + tau * tau).sqrt()
}

/// Easting and northing in metres of `(lat, lon)` in `zone`.
pub fn forward(zone: Zone, lat: f64, lon: f64) -> [f64; 2] {
    let s = series();
    let phi = lat.to_radians();
    let lam = (lon - zone.central_meridian()).to_radians();
    let tp = tau_prime(phi.tan(), s.e);
    let (sl, cl) = lam.sin_cos();
    let xi_p = tp.atan2(cl);
    let eta_p = (sl / (tp * tp + cl * cl).sqrt()).asinh();
    let (mut xi, mut eta) = (xi_p, eta_p);
    for (j, a) in s.alpha.iter().enumerate() {
        let k = 2.0 * (j + 1) as f64;
        xi += a * (k * xi_p).sin() * (k * eta_p).cosh();
        eta += a * (k * xi_p).cos() * (k * eta_p).sinh();
    }
    let northing = K0 * s.a_rect * xi + if zone.north { 0.0 } else { N0_SOUTH };
    [E0 + K0 * s.a_rect * eta, northing]
}

/// Latitude and longitude in degrees of an easting/northing in `zone`.
pub fn inverse(zone: Zone, easting: f64, northing: f64) -> (f64, f64) {
    let s = series();
    let xi = (northing - if zone.north { 0.0 } else { N0_SOUTH }) / (K0 * s.a_rect);
    let eta = (easting - E0) / (K0 * s.a_rect);
    let (mut xi_p, mut eta_p) = (xi, eta);
    for (j, b) in s.beta.iter().enumerate() {
        let k = 2.0 * (j + 1) as f64;
        xi_p -= b * (k * xi).sin() * (k * eta).cosh();
        eta_p -= b * (k * xi).cos() * (k * eta).sinh();
    }
    let (sx, cx) = xi_p.sin_cos();
    let sh = eta_p.sinh();
    let tp = sx / (sh * sh + cx * cx).sqrt();
    let lam = sh.atan2(cx);
    // Newton's method for τ from τ'
    let e2 = s.e * s.e;
    let mut tau = tp;
    for _ in 0..8 {
        let tpi = tau_prime(tau, s.e);
        let d = (tp - tpi) / (1.0 + tpi * tpi).sqrt() * (1.0 + (1.0 - e2) * tau * tau)
            / ((1.0 - e2) * (1.0 + tau * tau).sqrt());
        tau += d;
        if d.abs() < 1e-14 {
            break;
        }
    }
    (tau.atan().to_degrees(), zone.central_meridian() + lam.to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zones() {
        assert_eq!(Zone::of(49.0, 8.4), Zone { number: 32, north: true });
        assert_eq!(Zone::of(60.5, 26.9).number, 35);
        assert_eq!(Zone::of(-33.9, 18.4), Zone { number: 34, north: false });
        assert_eq!(Zone::of(49.0, 8.4).epsg(), 32632);
    }

    #[test]
    fn central_meridian_and_round_trip() {
        let z = Zone::of(47.0, 9.0);
        let [e, n] = forward(z, 0.0, 9.0);
        assert!((e - 500_000.0).abs() < 1e-9 && n.abs() < 1e-9);
        for (lat, lon) in [(47.1522617, 9.5110497), (48.98, 8.39), (60.53, 10.5)] {
            let [e, n] = forward(z, lat, lon);
            let (la, lo) = inverse(z, e, n);
            assert!((la - lat).abs() < 1e-11 && (lo - lon).abs() < 1e-11, "{la} {lo}");
        }
    }
}
