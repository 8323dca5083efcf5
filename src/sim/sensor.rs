//! The LiDAR sensor: the 64 lasers of KITTI's Velodyne HDL-64E S2 from its factory calibration
//! (`../shared/data/sensors/kitti_hdl64e_s2.csv`), and the ray each laser fires at a head angle.
//!
//! Frame: KITTI's Velodyne frame, x forward, y left, z up, origin at the sensor. Laser `i` fires
//! at azimuth `φ = θ + rot_correction_i` (counter-clockwise from x) when the head is at `θ`, at
//! elevation `vert_correction_i`; its origin sits `horiz_offset_i` to the left of the beam and
//! `vert_offset_i` above the sensor origin (Velodyne's calibration terms, turned from its
//! clockwise, y-forward convention into this frame). The range corrections calibrate raw
//! measurements and play no part in simulating metric points.

use crate::error::{Error, Result};
use crate::sim::shapes::Ray;
use std::path::Path;

/// The columns of the calibration file, in order.
const COLUMNS: [&str; 8] = [
    "laser",
    "rot_correction_deg",
    "vert_correction_deg",
    "dist_correction_cm",
    "dist_correction_x_cm",
    "dist_correction_y_cm",
    "vert_offset_cm",
    "horiz_offset_cm",
];

/// One laser's geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Laser {
    /// Azimuth offset from the head's angle, radians (counter-clockwise).
    pub rot_correction: f64,
    /// Elevation, radians (positive up).
    pub elevation: f64,
    /// Height of the laser's origin above the sensor origin, metres.
    pub vert_offset: f64,
    /// Offset of the laser's origin to the left of its beam, metres.
    pub horiz_offset: f64,
}

impl Laser {
    /// The ray this laser fires when the head is at `theta` (radians), from a sensor at
    /// `sensor` (x, y, z in the world) whose x axis points at `heading` (radians,
    /// counter-clockwise from the world's x).
    pub fn ray(&self, theta: f64, sensor: [f64; 3], heading: f64) -> Ray {
        self.ray_towards((heading + theta + self.rot_correction).sin_cos(), self.elevation.sin_cos(), sensor)
    }

    /// [`Laser::ray`] from the sine and cosine of the beam's azimuth `phi` (heading + head
    /// angle + rotational correction) and of the laser's elevation.
    #[inline]
    pub fn ray_towards(&self, (s, c): (f64, f64), (se, ce): (f64, f64), sensor: [f64; 3]) -> Ray {
        let origin =
            [sensor[0] - self.horiz_offset * s, sensor[1] + self.horiz_offset * c, sensor[2] + self.vert_offset];
        Ray { origin, dir: [ce * c, ce * s, se] }
    }
}

/// A multi-laser spinning sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    /// In the calibration file's order.
    pub lasers: Vec<Laser>,
}

/// KITTI's Velodyne HDL-64E S2 calibration (`samples/sensors/kitti_hdl64e_s2.csv`), built in:
/// the simulator's default sensor.
pub const KITTI_HDL64E_CSV: &str = include_str!("../../samples/sensors/kitti_hdl64e_s2.csv");

impl Sensor {
    /// Read a calibration CSV (header `laser,rot_correction_deg,vert_correction_deg,...`, the
    /// columns of `../shared/data/sensors/README.md`); lasers numbered 0, 1, ... in order.
    pub fn read_csv(path: &Path) -> Result<Sensor> {
        Sensor::parse(&std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?, path)
    }

    /// KITTI's sensor ([`KITTI_HDL64E_CSV`]).
    pub fn kitti() -> Sensor {
        Sensor::parse(KITTI_HDL64E_CSV, Path::new("kitti_hdl64e_s2.csv")).expect("the built-in calibration parses")
    }

    /// A calibration CSV's `text`, read from `path` (for errors).
    fn parse(text: &str, path: &Path) -> Result<Sensor> {
        let bad = |line: usize, msg: String| Error::Input { path: path.into(), line, msg };
        let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or_else(|| Error::EmptyFile { path: path.into() })?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names != COLUMNS {
            return Err(bad(1, format!("header {header:?}, expected {:?}", COLUMNS.join(","))));
        }
        let mut lasers = Vec::new();
        for (i, line) in lines {
            let v: Vec<f64> = line
                .split(',')
                .map(|f| f.trim().parse::<f64>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| bad(i + 1, format!("{line:?}: {e}")))?;
            if v.len() != COLUMNS.len() || v.iter().any(|x| !x.is_finite()) {
                return Err(bad(i + 1, format!("{line:?}: expected {} finite numbers", COLUMNS.len())));
            }
            if v[0] != lasers.len() as f64 {
                return Err(bad(i + 1, format!("laser {} where laser {} was expected", v[0], lasers.len())));
            }
            if v[2].abs() >= 90.0 {
                return Err(bad(i + 1, format!("elevation {} deg is not within (-90, 90)", v[2])));
            }
            lasers.push(Laser {
                rot_correction: v[1].to_radians(),
                elevation: v[2].to_radians(),
                vert_offset: v[6] / 100.0,
                horiz_offset: v[7] / 100.0,
            });
        }
        if lasers.is_empty() {
            return Err(bad(1, "no lasers".into()));
        }
        Ok(Sensor { lasers })
    }

    /// The radius at which each laser's ray from a sensor `height` metres above flat ground
    /// meets it (`None` for a laser that points level or up), the ring the simulator must
    /// reproduce on flat ground.
    pub fn ground_ring_radii(&self, height: f64) -> Vec<Option<f64>> {
        self.lasers
            .iter()
            .map(|l| {
                (l.elevation < 0.0).then(|| {
                    let h = height + l.vert_offset;
                    let along = h / (-l.elevation).tan();
                    along.hypot(l.horiz_offset)
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti() -> Sensor {
        Sensor::kitti()
    }

    #[test]
    fn the_built_in_calibration_is_the_shared_kitti_file() {
        let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/sensors/kitti_hdl64e_s2.csv");
        assert_eq!(Sensor::read_csv(&shared).unwrap(), Sensor::kitti());
    }

    #[test]
    fn the_kitti_calibration_has_64_lasers_in_its_published_range() {
        let s = kitti();
        assert_eq!(s.lasers.len(), 64);
        let deg: Vec<f64> = s.lasers.iter().map(|l| l.elevation.to_degrees()).collect();
        let (lo, hi) = deg.iter().fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert!((lo + 25.0).abs() < 0.1 && (hi - 1.94).abs() < 0.2, "elevations {lo} .. {hi}");
        // the upper block's origins are about 20 cm up, the lower block's about 11 cm
        assert!(s.lasers[..32].iter().all(|l| (0.18..0.23).contains(&l.vert_offset)));
        assert!(s.lasers[32..].iter().all(|l| (0.09..0.14).contains(&l.vert_offset)));
        assert!(s.lasers.iter().all(|l| (l.horiz_offset.abs() - 0.026).abs() < 1e-6));
    }

    #[test]
    fn a_ray_leaves_from_the_laser_origin_along_its_angles() {
        let l = Laser { rot_correction: 0.1, elevation: -0.2, vert_offset: 0.2, horiz_offset: 0.026 };
        let r = l.ray(0.5, [10.0, 20.0, 1.73], 1.0);
        let phi: f64 = 1.6;
        let d = r.dir;
        assert!((d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - 1.0).abs() < 1e-12);
        assert!((d[2] - (-0.2f64).sin()).abs() < 1e-12);
        assert!((d[1].atan2(d[0]) - phi).abs() < 1e-12);
        // the origin is 2.6 cm to the left of the beam, 20 cm up
        let left = [-phi.sin(), phi.cos()];
        assert!((r.origin[0] - 10.0 - 0.026 * left[0]).abs() < 1e-12);
        assert!((r.origin[1] - 20.0 - 0.026 * left[1]).abs() < 1e-12);
        assert!((r.origin[2] - 1.93).abs() < 1e-12);
    }

    #[test]
    fn on_flat_ground_every_downward_laser_draws_its_ring_at_the_implied_radius() {
        use crate::sim::shapes::Shape;
        let s = kitti();
        let radii = s.ground_ring_radii(1.73);
        assert_eq!(radii.iter().filter(|r| r.is_some()).count(), 58, "six KITTI lasers point level or up");
        for theta in [0.0, 1.0, 2.5, -2.0] {
            for (l, want) in s.lasers.iter().zip(&radii) {
                let r = l.ray(theta, [0.0, 0.0, 1.73], 0.3);
                let hit = Shape::Ground.hit(&r, 0.0, 1e6).map(|t| r.at(t));
                match (hit, want) {
                    (Some(p), Some(w)) => assert!((p[0].hypot(p[1]) - w).abs() < 1e-9 && p[2].abs() < 1e-9),
                    (None, None) => {}
                    other => panic!("{other:?}"),
                }
            }
        }
        // the lowest laser (-25 deg) draws the innermost ring, under 4 m
        let inner = radii.iter().flatten().fold(f64::MAX, |a, &b| a.min(b));
        assert!((3.5..4.2).contains(&inner), "{inner}");
    }

    #[test]
    fn bad_calibration_files_name_the_line() {
        let dir = std::env::temp_dir().join(format!("opal-sensor-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("s.csv");
        let header = COLUMNS.join(",");
        for (body, needle) in [
            (format!("{header}\n0,1,2,3,4,5,6\n"), "s.csv:2"),
            (format!("{header}\n0,1,x,3,4,5,6,7\n"), "s.csv:2"),
            (format!("{header}\n1,1,2,3,4,5,6,7\n"), "laser 1 where laser 0"),
            (format!("{header}\n0,1,95,3,4,5,6,7\n"), "within (-90, 90)"),
            ("a,b\n".to_string(), "s.csv:1"),
            (format!("{header}\n"), "no lasers"),
        ] {
            std::fs::write(&f, body).unwrap();
            let e = Sensor::read_csv(&f).unwrap_err().to_string();
            assert!(e.contains(needle), "{e}");
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}
