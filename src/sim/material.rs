//! What the simulator's surfaces are made of: their SemanticKITTI raw labels, the intensity a
//! laser return from each has, and the confusions of a semantic segmenter that the optional
//! label noise imitates.

/// SemanticKITTI raw ids of the classes the simulated world has.
pub mod label {
    pub const CAR: u16 = 10;
    pub const OTHER_VEHICLE: u16 = 20;
    pub const ROAD: u16 = 40;
    pub const PARKING: u16 = 44;
    pub const SIDEWALK: u16 = 48;
    pub const OTHER_GROUND: u16 = 49;
    pub const BUILDING: u16 = 50;
    pub const FENCE: u16 = 51;
    pub const VEGETATION: u16 = 70;
    pub const TRUNK: u16 = 71;
    pub const TERRAIN: u16 = 72;
    pub const POLE: u16 = 80;
    pub const TRAFFIC_SIGN: u16 = 81;
}

use label::*;

/// Mean and standard deviation of the intensity of each class's returns: the per-class
/// statistics of the three labelled real KITTI 00 frames in `samples/kitti` (checked by the
/// test below). Other-ground, absent from those frames, takes sidewalk's values.
pub const INTENSITY: [(u16, f32, f32); 13] = [
    (CAR, 0.150, 0.189),
    (OTHER_VEHICLE, 0.150, 0.189),
    (ROAD, 0.213, 0.114),
    (PARKING, 0.299, 0.083),
    (SIDEWALK, 0.301, 0.080),
    (OTHER_GROUND, 0.301, 0.080),
    (BUILDING, 0.428, 0.151),
    (FENCE, 0.298, 0.121),
    (VEGETATION, 0.331, 0.127),
    (TRUNK, 0.308, 0.141),
    (TERRAIN, 0.310, 0.114),
    (POLE, 0.199, 0.171),
    (TRAFFIC_SIGN, 0.361, 0.240),
];

/// The intensity statistics of a raw label (the overall real mean for any other label).
pub fn intensity(label: u16) -> (f32, f32) {
    INTENSITY.iter().find(|e| e.0 == label).map_or((0.294, 0.15), |e| (e.1, e.2))
}

/// The colour of a label in pictures: SemanticKITTI's colour map (`semantic-kitti.yaml`, given
/// there as BGR), with its name.
pub fn colour(label: u16) -> ([u8; 3], &'static str) {
    match label {
        CAR => ([100, 150, 245], "car"),
        OTHER_VEHICLE => ([0, 0, 255], "other-vehicle"),
        ROAD => ([255, 0, 255], "road"),
        PARKING => ([255, 150, 255], "parking"),
        SIDEWALK => ([75, 0, 75], "sidewalk"),
        OTHER_GROUND => ([175, 0, 75], "other-ground"),
        BUILDING => ([255, 200, 0], "building"),
        FENCE => ([255, 120, 50], "fence"),
        VEGETATION => ([0, 175, 0], "vegetation"),
        TRUNK => ([135, 60, 0], "trunk"),
        TERRAIN => ([150, 240, 80], "terrain"),
        POLE => ([255, 240, 150], "pole"),
        TRAFFIC_SIGN => ([255, 0, 0], "traffic-sign"),
        _ => ([0, 0, 0], "other"),
    }
}

/// The label a segmenter most often gives a point of class `label` instead: neighbouring
/// ground types swap (road/sidewalk/parking, terrain/vegetation), thin vertical things are
/// taken for each other (pole/trunk/sign), fences and buildings swap, cars and other
/// vehicles swap. The label noise relabels the chosen share of points by this rule.
pub fn confused(label: u16) -> u16 {
    match label {
        ROAD => SIDEWALK,
        SIDEWALK | PARKING | OTHER_GROUND => ROAD,
        TERRAIN => VEGETATION,
        VEGETATION => TERRAIN,
        TRUNK => POLE,
        POLE | TRAFFIC_SIGN => TRUNK,
        FENCE => BUILDING,
        BUILDING => FENCE,
        CAR => OTHER_VEHICLE,
        OTHER_VEHICLE => CAR,
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// Per-class intensity mean and standard deviation over the labelled sample frames.
    fn real_stats() -> Vec<(u16, usize, f64, f64)> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/kitti/sequences/00");
        let mut sums: std::collections::BTreeMap<u16, (usize, f64, f64)> = Default::default();
        for frame in 0..3 {
            let bin = std::fs::read(dir.join(format!("velodyne/{frame:06}.bin"))).unwrap();
            let lab = std::fs::read(dir.join(format!("labels/{frame:06}.label"))).unwrap();
            for (p, l) in bin.chunks_exact(16).zip(lab.chunks_exact(4)) {
                let i = f32::from_le_bytes(p[12..16].try_into().unwrap()) as f64;
                let raw = (u32::from_le_bytes(l.try_into().unwrap()) & 0xFFFF) as u16;
                let s = sums.entry(raw).or_default();
                *s = (s.0 + 1, s.1 + i, s.2 + i * i);
            }
        }
        sums.into_iter()
            .map(|(l, (n, s, s2))| {
                let m = s / n as f64;
                (l, n, m, (s2 / n as f64 - m * m).sqrt())
            })
            .collect()
    }

    #[test]
    fn the_intensity_table_is_that_of_the_real_labelled_frames() {
        let real = real_stats();
        let mut checked = 0;
        for &(l, mean, sd) in &INTENSITY {
            if let Some(&(_, n, m, s)) = real.iter().find(|r| r.0 == l) {
                assert!(n >= 200, "class {l}: {n} points");
                assert!((mean as f64 - m).abs() < 5e-4 && (sd as f64 - s).abs() < 5e-4, "class {l}: real {m} {s}");
                checked += 1;
            }
        }
        assert_eq!(checked, 11, "every class but other-vehicle and other-ground is in the sample frames");
    }

    #[test]
    fn confusion_keeps_ground_on_the_ground_and_is_no_identity() {
        for (l, ..) in INTENSITY {
            assert_ne!(confused(l), l, "class {l} is never confused");
        }
        let ground = [ROAD, SIDEWALK, PARKING, OTHER_GROUND];
        assert!(ground.iter().all(|l| ground.contains(&confused(*l))));
    }
}
