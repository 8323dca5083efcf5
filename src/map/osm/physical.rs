//! The physical tags of OSM elements that a 3-D world needs and the class rasters do not:
//! heights and levels of buildings and barriers, road widths, lanes and sidewalks, and the
//! street furniture nodes (trees, poles, signs) that `opal-build simulate` stands up.

use crate::map::classes::{filter_level, Tags};

/// The kind of a road, for its default width.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RoadKind {
    Motorway,
    Trunk,
    Primary,
    Secondary,
    Tertiary,
    Residential,
    Service,
    Track,
    #[default]
    Other,
}

impl RoadKind {
    fn of(highway: &str) -> RoadKind {
        match highway.strip_suffix("_link").unwrap_or(highway) {
            "motorway" => RoadKind::Motorway,
            "trunk" => RoadKind::Trunk,
            "primary" => RoadKind::Primary,
            "secondary" => RoadKind::Secondary,
            "tertiary" => RoadKind::Tertiary,
            "residential" | "unclassified" | "living_street" => RoadKind::Residential,
            "service" => RoadKind::Service,
            "track" => RoadKind::Track,
            _ => RoadKind::Other,
        }
    }
}

/// What `sidewalk=*` says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Sidewalk {
    #[default]
    Untagged,
    No,
    Left,
    Right,
    Both,
}

/// The physical tags of a way or multipolygon; `None` where the tag is absent or unreadable.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Physical {
    /// `height`, metres.
    pub height: Option<f32>,
    /// `min_height`, metres.
    pub min_height: Option<f32>,
    /// `building:levels`.
    pub levels: Option<f32>,
    /// `building:min_level`.
    pub min_level: Option<f32>,
    /// `width`, metres.
    pub width: Option<f32>,
    /// `lanes`.
    pub lanes: Option<f32>,
    pub sidewalk: Sidewalk,
    /// The road kind of a `highway=*` way.
    pub road: RoadKind,
}

fn get<'a>(tags: &Tags<'a>, key: &str) -> Option<&'a str> {
    tags.iter().rev().find(|(k, _)| *k == key).map(|(_, v)| *v)
}

/// A length in metres: `12`, `12.5 m`, `12,5`, or feet as `40'` / `40 ft`; `None` otherwise or
/// when not finite and non-negative.
pub fn metres(s: &str) -> Option<f32> {
    let s = s.trim();
    let (num, scale) = if let Some(v) = s.strip_suffix("ft").or_else(|| s.strip_suffix('\'')) {
        (v, 0.3048)
    } else {
        (s.strip_suffix('m').unwrap_or(s), 1.0)
    };
    let v: f32 = num.trim().replace(',', ".").parse().ok()?;
    (v.is_finite() && v >= 0.0).then_some(v * scale)
}

/// The `height` tag of an element, metres.
pub fn height(tags: &Tags) -> Option<f32> {
    get(tags, "height").and_then(metres)
}

impl Physical {
    /// Read the physical tags of an element.
    pub fn of(tags: &Tags) -> Physical {
        let num = |key: &str| get(tags, key).and_then(metres);
        let sidewalk = match get(tags, "sidewalk") {
            None => Sidewalk::Untagged,
            Some("no" | "none" | "separate") => Sidewalk::No,
            Some("left") => Sidewalk::Left,
            Some("right") => Sidewalk::Right,
            Some(_) => Sidewalk::Both,
        };
        Physical {
            height: height(tags),
            min_height: num("min_height"),
            levels: num("building:levels"),
            min_level: num("building:min_level"),
            width: num("width"),
            lanes: num("lanes"),
            sidewalk,
            road: get(tags, "highway").map(RoadKind::of).unwrap_or_default(),
        }
    }
}

/// Street furniture that stands on its own node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PropKind {
    /// `natural=tree`.
    Tree,
    /// Street lamps, traffic signals, utility and power poles, flagpoles.
    Pole,
    /// `traffic_sign=*`, stop and give-way signs.
    Sign,
}

/// A street furniture node, with its `height` tag if any.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prop {
    pub id: i64,
    pub lat: f64,
    pub lon: f64,
    pub kind: PropKind,
    pub height: Option<f32>,
}

/// The prop kind of a tagged node at ground level, if it is one.
pub fn prop_kind(tags: &Tags) -> Option<PropKind> {
    if !filter_level(tags) {
        return None;
    }
    let is = |k: &str, values: &[&str]| get(tags, k).is_some_and(|v| values.contains(&v));
    if is("natural", &["tree"]) {
        Some(PropKind::Tree)
    } else if is("highway", &["street_lamp", "traffic_signals"])
        || is("power", &["pole", "tower"])
        || is("man_made", &["utility_pole", "flagpole", "mast"])
    {
        Some(PropKind::Pole)
    } else if get(tags, "traffic_sign").is_some_and(|v| v != "no") || is("highway", &["stop", "give_way"]) {
        Some(PropKind::Sign)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_in_metres_and_feet() {
        assert_eq!(metres("12"), Some(12.0));
        assert_eq!(metres("12.5 m"), Some(12.5));
        assert_eq!(metres("7,5"), Some(7.5));
        assert!((metres("10'").unwrap() - 3.048).abs() < 1e-6);
        assert!((metres("10 ft").unwrap() - 3.048).abs() < 1e-6);
        assert_eq!(metres("tall"), None);
        assert_eq!(metres("-3"), None);
    }

    #[test]
    fn physical_tags_and_props() {
        let p = Physical::of(&[("building", "yes"), ("building:levels", "4"), ("min_height", "3")]);
        assert_eq!((p.height, p.levels, p.min_height), (None, Some(4.0), Some(3.0)));
        let r = Physical::of(&[("highway", "primary_link"), ("lanes", "2"), ("sidewalk", "separate")]);
        assert_eq!((r.road, r.lanes, r.sidewalk), (RoadKind::Primary, Some(2.0), Sidewalk::No));
        assert_eq!(Physical::of(&[("highway", "residential"), ("sidewalk", "both")]).sidewalk, Sidewalk::Both);
        assert_eq!(prop_kind(&[("natural", "tree")]), Some(PropKind::Tree));
        assert_eq!(prop_kind(&[("power", "pole")]), Some(PropKind::Pole));
        assert_eq!(prop_kind(&[("traffic_sign", "DE:274")]), Some(PropKind::Sign));
        assert_eq!(prop_kind(&[("highway", "street_lamp"), ("location", "underground")]), None);
        assert_eq!(prop_kind(&[("amenity", "bench")]), None);
    }
}
