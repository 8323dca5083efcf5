//! SemanticKITTI labels: the `learning_map` from raw semantic ids to the 20 training classes
//! (`conf/semantic-kitti.yaml`, spec §6.1). Class 0 ("unlabeled") is a class like any other.

/// `learning_map`: (raw semantic id, training class 0..19).
pub const LEARNING_MAP: [(u16, u8); 34] = [
    (0, 0),
    (1, 0),
    (10, 1),
    (11, 2),
    (13, 5),
    (15, 3),
    (16, 5),
    (18, 4),
    (20, 5),
    (30, 6),
    (31, 7),
    (32, 8),
    (40, 9),
    (44, 10),
    (48, 11),
    (49, 12),
    (50, 13),
    (51, 14),
    (52, 0),
    (60, 9),
    (70, 15),
    (71, 16),
    (72, 17),
    (80, 18),
    (81, 19),
    (99, 0),
    (252, 1),
    (253, 7),
    (254, 6),
    (255, 8),
    (256, 5),
    (257, 5),
    (258, 4),
    (259, 5),
];

/// Number of training classes.
pub const CLASSES: usize = 20;

/// Raw ids of the moving-object classes (moving car, bicyclist, person, motorcyclist, on-rails,
/// bus, truck, other vehicle), dropped by the "w/o moving objects" option.
pub const MOVING: std::ops::RangeInclusive<u16> = 252..=259;

/// The training class of a raw semantic id (`label & 0xFFFF`); `None` for an id the map lacks.
#[inline]
pub fn learning_class(raw: u16) -> Option<u8> {
    Some(CLASS_OF[raw as usize]).filter(|&c| c != u8::MAX)
}

/// [`LEARNING_MAP`] as a table over all raw ids, `u8::MAX` where the map has none.
static CLASS_OF: [u8; 1 << 16] = {
    let mut t = [u8::MAX; 1 << 16];
    let mut i = 0;
    while i < LEARNING_MAP.len() {
        t[LEARNING_MAP[i].0 as usize] = LEARNING_MAP[i].1;
        i += 1;
    }
    t
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_is_sorted_and_complete() {
        assert!(LEARNING_MAP.windows(2).all(|w| w[0].0 < w[1].0));
        assert_eq!(learning_class(50), Some(13), "building");
        assert_eq!(learning_class(40), Some(9), "road");
        assert_eq!(learning_class(252), Some(1), "moving car is car");
        assert_eq!(learning_class(7), None);
        let max = LEARNING_MAP.iter().map(|e| e.1).max().unwrap();
        assert_eq!(max as usize, CLASSES - 1);
    }
}
