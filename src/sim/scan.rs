//! One simulated scan: every laser of the sensor fired at every head angle of a revolution, each
//! ray cast into the world, the hits with Gaussian range noise as float32 points in the sensor
//! frame (x forward, y left, z up) with their SemanticKITTI labels.

use super::material::{confused, intensity};
use super::sensor::Sensor;
use super::shapes::Ray;
use super::terrain::{rotate, rotate_back, tilt_of, Terrain};
use super::world::World;
use crate::util::rng::Rng;
use rayon::prelude::*;

/// The sensor's sampling and noise. The defaults are KITTI's HDL-64E S2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanConfig {
    /// Head angle between firings, radians: 0.18 deg, as real KITTI scans (about 1 950 points
    /// per laser and revolution, `../shared/data/sensors/README.md`).
    pub azimuth_step: f64,
    /// Largest range, metres (the HDL-64E's rated 120 m; the real seq 00 scans reach 80 m).
    pub max_range: f64,
    /// Standard deviation of the range noise, metres (the HDL-64E's rated accuracy, < 2 cm).
    pub range_noise: f64,
    /// Share of points relabelled as a semantic segmenter would confuse them
    /// ([`super::material::confused`]); 0: the true labels.
    pub label_noise: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for ScanConfig {
    fn default() -> ScanConfig {
        ScanConfig {
            azimuth_step: 0.18f64.to_radians(),
            max_range: 120.0,
            range_noise: 0.02,
            label_noise: 0.0,
            seed: 0,
        }
    }
}

/// Where the sensor is: its origin in the world (metres; z above the plane z = 0), the heading
/// of its x axis (radians, counter-clockwise from the world's x) and the gradient of the ground
/// it stands on (∂h/∂x, ∂h/∂y): the car tilts with it ([`super::terrain::tilt_of`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: [f64; 3],
    pub heading: f64,
    pub tilt: [f64; 2],
}

impl Pose {
    /// A sensor on level ground.
    pub fn level(position: [f64; 3], heading: f64) -> Pose {
        Pose { position, heading, tilt: [0.0, 0.0] }
    }

    /// The pose raised onto `terrain` (its height above the plane becomes its height above the
    /// ground under it) and tilted with it. Unchanged on flat ground.
    pub fn on(self, terrain: &Terrain) -> Pose {
        let [x, y, z] = self.position;
        Pose { position: [x, y, z + terrain.height(x, y)], tilt: terrain.gradient(x, y), ..self }
    }
}

/// A simulated scan in KITTI's layout.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SimScan {
    /// x, y, z (sensor frame) and intensity (per material, [`super::material::intensity`]).
    pub points: Vec<[f32; 4]>,
    /// SemanticKITTI raw label in the low 16 bits, instance in the high 16.
    pub labels: Vec<u32>,
}

/// Simulate one revolution of `sensor` at `pose` in `world`; the same inputs give the same
/// scan (the noise of firing `k` derives from `cfg.seed` and `k`).
pub fn simulate(world: &World, sensor: &Sensor, pose: Pose, cfg: &ScanConfig) -> SimScan {
    let steps = (std::f64::consts::TAU / cfg.azimuth_step).round() as usize;
    let (s, c) = pose.heading.sin_cos();
    // on a slope every ray is tilted about the sensor with the car, and every point back
    let tilt = (pose.tilt != [0.0, 0.0]).then(|| tilt_of(pose.tilt[0], pose.tilt[1]));
    let about = |v: [f64; 3], f: fn(&[[f64; 3]; 3], [f64; 3]) -> [f64; 3]| match &tilt {
        Some(r) => f(r, v),
        None => v,
    };
    // per laser: the sine and cosine of heading + rotational correction and of the elevation;
    // a beam's azimuth then needs one sin_cos per head angle (angle addition)
    let lasers: Vec<((f64, f64), (f64, f64))> =
        sensor.lasers.iter().map(|l| ((pose.heading + l.rot_correction).sin_cos(), l.elevation.sin_cos())).collect();
    let per_step: Vec<SimScan> = (0..steps)
        .into_par_iter()
        .map(|k| {
            let (st, ct) = (k as f64 * cfg.azimuth_step).sin_cos();
            let mut out =
                SimScan { points: Vec::with_capacity(lasers.len()), labels: Vec::with_capacity(lasers.len()) };
            for (i, (laser, &((sl, cl), elevation))) in sensor.lasers.iter().zip(&lasers).enumerate() {
                let mut ray = laser.ray_towards((sl * ct + cl * st, cl * ct - sl * st), elevation, pose.position);
                if tilt.is_some() {
                    let o = ray.origin;
                    let d = about([o[0] - pose.position[0], o[1] - pose.position[1], o[2] - pose.position[2]], rotate);
                    ray = Ray {
                        origin: [pose.position[0] + d[0], pose.position[1] + d[1], pose.position[2] + d[2]],
                        dir: about(ray.dir, rotate),
                    };
                }
                let Some(hit) = world.cast(&ray, cfg.max_range) else { continue };
                // every firing draws its own numbers, in a fixed order
                let mut rng = Rng::derive(cfg.seed, (k * sensor.lasers.len() + i) as u64);
                let (n_range, n_intensity) = rng.normal_pair();
                let t = hit.t + cfg.range_noise * n_range;
                let (mean, sd) = intensity(hit.label);
                let value = (mean + sd * n_intensity as f32).clamp(0.0, 1.0);
                let label =
                    if cfg.label_noise > 0.0 && rng.unit() < cfg.label_noise { confused(hit.label) } else { hit.label };
                let p = ray.at(t);
                let [x, y, z] =
                    about([p[0] - pose.position[0], p[1] - pose.position[1], p[2] - pose.position[2]], rotate_back);
                out.points.push([(c * x + s * y) as f32, (-s * x + c * y) as f32, z as f32, value]);
                out.labels.push(label as u32 | (hit.instance as u32) << 16);
            }
            out
        })
        .collect();
    let mut scan = SimScan::default();
    for p in per_step {
        scan.points.extend(p.points);
        scan.labels.extend(p.labels);
    }
    scan
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::ground::Ground;
    use crate::sim::sensor::Sensor;
    use crate::sim::shapes::Shape;
    use crate::sim::world::Object;

    fn kitti() -> Sensor {
        Sensor::kitti()
    }

    fn exact() -> ScanConfig {
        ScanConfig { range_noise: 0.0, ..ScanConfig::default() }
    }

    #[test]
    fn flat_ground_gives_each_laser_its_ring() {
        let world = World::new(vec![], Ground::uniform(72), [-200.0, -200.0, 200.0, 200.0], 10.0);
        let sensor = kitti();
        let pose = Pose::level([3.0, -7.0, 1.73], 0.7);
        let scan = simulate(&world, &sensor, pose, &exact());
        let rings: Vec<f64> = sensor.ground_ring_radii(1.73).into_iter().flatten().collect();
        // 2000 firings of each downward laser whose ring is within range (55 of 58: the three
        // flattest reach the ground beyond 120 m), all on the ground, each on its laser's ring
        let in_range = rings.iter().filter(|r| r.hypot(1.9) <= 120.0).count();
        assert_eq!(in_range, 55);
        assert_eq!(scan.points.len(), 2000 * in_range);
        assert!(scan.labels.iter().all(|&l| l == 72));
        for p in &scan.points {
            let r = (p[0] as f64).hypot(p[1] as f64);
            assert!((p[2] as f64 + 1.73).abs() < 1e-4, "{p:?}");
            assert!(rings.iter().any(|w| (r - w).abs() < 1e-3), "a point at radius {r} on no ring");
        }
    }

    #[test]
    fn a_box_building_gives_points_on_its_walls_at_the_right_distances() {
        // a 20 m x 20 m block whose near face is 10 m ahead of a sensor heading along +y
        let block = Shape::Prism {
            rings: vec![vec![[-10.0, 10.0], [10.0, 10.0], [10.0, 30.0], [-10.0, 30.0]]],
            z0: 0.0,
            z1: 40.0,
        };
        let world = World::new(
            vec![Object { shape: block, label: 50, instance: 0 }],
            Ground::uniform(72),
            [-100.0, -100.0, 100.0, 100.0],
            5.0,
        );
        let pose = Pose::level([0.0, 0.0, 1.73], std::f64::consts::FRAC_PI_2);
        let scan = simulate(&world, &kitti(), pose, &exact());
        let walls: Vec<&[f32; 4]> =
            scan.points.iter().zip(&scan.labels).filter(|(_, &l)| l == 50).map(|(p, _)| p).collect();
        assert!(walls.len() > 1000, "{}", walls.len());
        // in the sensor frame the near face is the plane x = 10 (forward), within |y| <= 10
        for p in &walls {
            assert!((p[0] - 10.0).abs() < 1e-4 && p[1].abs() <= 10.0 + 1e-4, "{p:?}");
        }
        // and nothing behind it: no ground point beyond the wall inside its shadow
        assert!(scan.points.iter().zip(&scan.labels).all(|(p, &l)| l != 72 || !(p[0] > 10.0 && p[1].abs() < 9.0)));
    }

    #[test]
    fn the_same_seed_gives_the_same_scan_and_noise_has_its_spread() {
        let world = World::new(vec![], Ground::uniform(72), [-200.0, -200.0, 200.0, 200.0], 10.0);
        let pose = Pose::level([0.0, 0.0, 1.73], 0.0);
        let cfg = ScanConfig { seed: 5, ..ScanConfig::default() };
        let (a, b) = (simulate(&world, &kitti(), pose, &cfg), simulate(&world, &kitti(), pose, &cfg));
        assert_eq!(a, b);
        let other = simulate(&world, &kitti(), pose, &ScanConfig { seed: 6, ..cfg });
        assert_ne!(a.points, other.points);
        // the range error of every point, against the noise-free scan, has about the set spread
        let clean = simulate(&world, &kitti(), pose, &exact());
        let err: Vec<f64> = a
            .points
            .iter()
            .zip(&clean.points)
            .map(|(p, q)| {
                let n = |v: &[f32; 4]| ((v[0] as f64).powi(2) + (v[1] as f64).powi(2) + (v[2] as f64).powi(2)).sqrt();
                n(p) - n(q)
            })
            .collect();
        let sd = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        assert!((sd - 0.02).abs() < 0.001, "range noise sd {sd}");
    }

    #[test]
    fn intensity_follows_the_material_and_label_noise_relabels_its_share() {
        let world = World::new(vec![], Ground::uniform(72), [-200.0, -200.0, 200.0, 200.0], 10.0);
        let pose = Pose::level([0.0, 0.0, 1.73], 0.0);
        let cfg = ScanConfig { label_noise: 0.1, seed: 1, ..ScanConfig::default() };
        let scan = simulate(&world, &kitti(), pose, &cfg);
        let n = scan.points.len() as f64;
        let mean = scan.points.iter().map(|p| p[3] as f64).sum::<f64>() / n;
        assert!((mean - 0.310).abs() < 0.005, "terrain intensity mean {mean}");
        assert!(scan.points.iter().all(|p| (0.0..=1.0).contains(&p[3])));
        let relabelled = scan.labels.iter().filter(|&&l| l == 70).count() as f64 / n;
        assert!((relabelled - 0.1).abs() < 0.005, "{relabelled}");
        assert!(scan.labels.iter().all(|&l| l == 70 || l == 72));
    }
}
