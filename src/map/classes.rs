//! OSM element filters, label strings and the class tables of the three raster channels
//! (spec §2.2–§2.4, `maploc/osm/parser.py`).
//!
//! Each channel has an ordered list of groups. A group is matched against a label string such as
//! `highway:residential` with a regex anchored at the start but not at the end (Python's
//! `re.match`); the first group in list order wins. The pixel value of a group is its 1-based
//! position in the list, 0 is background, and where masks overlap the lower index wins.

use regex::RegexSet;
use std::sync::OnceLock;

/// One of the three raster channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// Channel 0 (R): filled areas.
    Areas = 0,
    /// Channel 1 (G): 1-px lines.
    Ways = 1,
    /// Channel 2 (B): single-pixel points.
    Nodes = 2,
}

impl Channel {
    /// All channels in raster order.
    pub const ALL: [Channel; 3] = [Channel::Areas, Channel::Ways, Channel::Nodes];

    /// The channel's name as the reference writes it (`groups` keys).
    pub fn name(self) -> &'static str {
        match self {
            Channel::Areas => "areas",
            Channel::Ways => "ways",
            Channel::Nodes => "nodes",
        }
    }

    /// The class table of this channel.
    pub fn table(self) -> &'static [ClassDef] {
        match self {
            Channel::Areas => AREAS,
            Channel::Ways => WAYS,
            Channel::Nodes => NODES,
        }
    }
}

/// One class group: its name, the regex its labels must match from the start, and its colour in
/// the preview picture (node classes get a hue of their own, see `map::preview`).
#[derive(Debug, Clone, Copy)]
pub struct ClassDef {
    pub name: &'static str,
    pub pattern: &'static str,
    pub colour: Option<[u8; 3]>,
}

const fn c(name: &'static str, pattern: &'static str) -> ClassDef {
    ClassDef { name, pattern, colour: None }
}

const fn coloured(name: &'static str, pattern: &'static str, colour: [u8; 3]) -> ClassDef {
    ClassDef { name, pattern, colour: Some(colour) }
}

/// Channel 0, areas: 7 groups (pixel values 1..=7).
pub const AREAS: &[ClassDef] = &[
    coloured("building", "building($|:.*?)*", [214, 196, 174]),
    coloured("parking", "amenity:parking", [200, 200, 222]),
    coloured("playground", "leisure:(playground|pitch)", [232, 200, 240]),
    coloured(
        "grass",
        "(landuse:grass|landcover:grass|landuse:meadow|landuse:flowerbed|natural:grassland)",
        [196, 232, 164],
    ),
    coloured("park", "leisure:(park|garden|dog_park)", [160, 214, 140]),
    coloured("forest", "(landuse:forest|natural:wood)", [112, 170, 100]),
    coloured("water", "(natural:water|waterway:*)", [150, 190, 236]),
];

/// Channel 1, ways: 10 groups (pixel values 1..=10).
pub const WAYS: &[ClassDef] = &[
    coloured("fence", "barrier:(fence|yes)", [150, 110, 60]),
    coloured("wall", "barrier:(wall|retaining_wall)", [100, 100, 100]),
    coloured("hedge", "barrier:hedge", [60, 130, 60]),
    coloured("kerb", "barrier:kerb", [170, 170, 170]),
    coloured("building_outline", "building($|:.*?)*", [120, 72, 40]),
    coloured("cycleway", "highway:cycleway", [40, 120, 220]),
    coloured("path", "highway:(pedestrian|footway|steps|path|corridor)", [230, 120, 60]),
    coloured("road", "highway:(motorway|trunk|primary|secondary|tertiary|service|construction|track|unclassified|residential|.*_link)", [30, 30, 30]),
    coloured("busway", "highway:busway", [200, 40, 200]),
    coloured("tree_row", "natural:tree_row", [30, 110, 30]),
];

/// Channel 2, nodes: 33 groups (pixel values 1..=33).
pub const NODES: &[ClassDef] = &[
    c("tree", "natural:tree"),
    c("stone", "(natural:stone|barrier:block)"),
    c("crossing", "highway:crossing"),
    c("lamp", "highway:street_lamp"),
    c("traffic_signal", "highway:traffic_signals"),
    c("bus_stop", "highway:bus_stop"),
    c("stop_sign", "highway:stop"),
    c("junction", "highway:motorway_junction"),
    c("bus_stop_position", "public_transport:stop_position"),
    c("gate", "barrier:(gate|lift_gate|swing_gate|cycle_barrier)"),
    c("bollard", "barrier:bollard"),
    c("shop", "(shop.*?|amenity:(bank|post_office))"),
    c("restaurant", "amenity:(restaurant|fast_food)"),
    c("bar", "amenity:(cafe|bar|pub|biergarten)"),
    c("pharmacy", "amenity:pharmacy"),
    c("fuel", "amenity:fuel"),
    c("bicycle_parking", "amenity:(bicycle_parking|bicycle_rental)"),
    c("charging_station", "amenity:charging_station"),
    c("parking_entrance", "amenity:parking_entrance"),
    c("atm", "amenity:atm"),
    c("toilets", "amenity:toilets"),
    c("vending_machine", "amenity:vending_machine"),
    c("fountain", "amenity:fountain"),
    c("waste_basket", "amenity:(waste_basket|waste_disposal)"),
    c("bench", "amenity:bench"),
    c("post_box", "amenity:post_box"),
    c("artwork", "tourism:artwork"),
    c("recycling", "amenity:recycling"),
    c("give_way", "highway:give_way"),
    c("clock", "amenity:clock"),
    c("fire_hydrant", "emergency:fire_hydrant"),
    c("pole", "man_made:(flagpole|utility_pole)"),
    c("street_cabinet", "man_made:street_cabinet"),
];

/// A class: the channel it is drawn into and its 1-based pixel value there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Class {
    pub channel: Channel,
    pub index: u8,
}

impl Class {
    /// The `building` area class: its areas also draw their rings into [`Class::BUILDING_OUTLINE`].
    pub const BUILDING: Class = Class { channel: Channel::Areas, index: 1 };
    /// The ways class `building_outline`, the input of the OSM visibility mask.
    pub const BUILDING_OUTLINE: Class = Class { channel: Channel::Ways, index: 5 };
    /// The ways class `road`, the ways sampled by the test database.
    pub const ROAD: Class = Class { channel: Channel::Ways, index: 8 };

    /// The group name, e.g. `road`.
    pub fn name(self) -> &'static str {
        self.channel.table()[self.index as usize - 1].name
    }
}

/// Tags of an element as (key, value) pairs; a repeated key keeps its last value, as a dict does.
pub type Tags<'a> = [(&'a str, &'a str)];

fn get<'a>(tags: &Tags<'a>, key: &str) -> Option<&'a str> {
    tags.iter().rev().find(|(k, _)| *k == key).map(|(_, v)| *v)
}

/// Keys that do not make an element worth drawing on their own (`IGNORE_TAGS`).
const IGNORE_TAGS: [&str; 6] = ["source", "phone", "entrance", "inscription", "note", "name"];

fn has_meaningful_tags(tags: &Tags) -> bool {
    tags.iter().any(|(k, _)| !IGNORE_TAGS.contains(k))
}

/// `parse_levels`: `,` and `;` separate values, spaces are removed; any unparsable part makes
/// the whole list empty.
fn parse_levels(s: &str) -> Vec<f64> {
    let cleaned: String = s.chars().filter(|&ch| ch != ' ').map(|ch| if ch == ',' { ';' } else { ch }).collect();
    cleaned.split(';').map(|p| p.parse::<f64>()).collect::<Result<Vec<_>, _>>().unwrap_or_default()
}

/// `filter_level`: keep ground-level elements only (level contains 0 or 1; layer not all
/// negative; not underground).
pub fn filter_level(tags: &Tags) -> bool {
    if let Some(level) = get(tags, "level") {
        let levels = parse_levels(level);
        if !levels.iter().any(|&l| l == 0.0 || l == 1.0) {
            return false;
        }
    }
    if let Some(layer) = get(tags, "layer") {
        let layers = parse_levels(layer);
        if !layers.is_empty() && layers.iter().cloned().fold(f64::NEG_INFINITY, f64::max) < 0.0 {
            return false;
        }
    }
    get(tags, "location") != Some("underground") && get(tags, "parking") != Some("underground")
}

/// Node label (`parse_node`): the first present key of a fixed list whose value does not
/// contain `disused`.
pub fn node_label(tags: &Tags) -> Option<String> {
    const KEYS: [&str; 9] =
        ["amenity", "natural", "highway", "barrier", "shop", "tourism", "public_transport", "emergency", "man_made"];
    KEYS.iter().find_map(|&k| match get(tags, k) {
        Some(v) if !v.contains("disused") => Some(format!("{k}:{v}")),
        _ => None,
    })
}

/// Way label (`parse_way`): the first of `highway`, `barrier`, `natural`.
pub fn way_label(tags: &Tags) -> Option<String> {
    ["highway", "barrier", "natural"].iter().find_map(|&k| get(tags, k).map(|v| format!("{k}:{v}")))
}

/// Area label (`parse_area`), for closed ways and multipolygon relations.
pub fn area_label(tags: &Tags) -> Option<String> {
    if let Some(mut kind) = get(tags, "building") {
        if kind == "yes" {
            if let Some(v) = ["amenity", "tourism"].iter().find_map(|&k| get(tags, k)) {
                kind = v;
            }
        }
        return Some(if kind == "yes" { "building".to_string() } else { format!("building:{kind}") });
    }
    if let Some(v) = get(tags, "area:highway") {
        return Some(format!("highway:{v}"));
    }
    const KEYS: [&str; 9] =
        ["amenity", "landcover", "leisure", "shop", "highway", "tourism", "natural", "waterway", "landuse"];
    KEYS.iter().find_map(|&k| get(tags, k).map(|v| format!("{k}:{v}")))
}

/// The tag part of `is_area`: no `area=no`, and one of the area keys with a value other than
/// `no`, or `natural` in {wood, grassland, water}. The way must also be closed.
fn has_area_tags(tags: &Tags) -> bool {
    const KEYS: [&str; 9] =
        ["area", "building", "amenity", "indoor", "landuse", "landcover", "leisure", "public_transport", "shop"];
    if get(tags, "area") == Some("no") {
        return false;
    }
    KEYS.iter().any(|&k| matches!(get(tags, k), Some(v) if v != "no"))
        || matches!(get(tags, "natural"), Some("wood" | "grassland" | "water"))
}

struct Matchers {
    sets: [RegexSet; 3],
}

fn matchers() -> &'static Matchers {
    static M: OnceLock<Matchers> = OnceLock::new();
    M.get_or_init(|| {
        let set = |ch: Channel| {
            RegexSet::new(ch.table().iter().map(|d| format!("^(?:{})", d.pattern))).expect("class patterns are valid")
        };
        Matchers { sets: [set(Channel::Areas), set(Channel::Ways), set(Channel::Nodes)] }
    })
}

/// `match_to_group`: the first group of `channel` whose pattern matches the start of `label`.
pub fn match_channel(label: &str, channel: Channel) -> Option<Class> {
    let first = matchers().sets[channel as usize].matches(label).iter().next()?;
    Some(Class { channel, index: first as u8 + 1 })
}

/// Match `label` along a fallback chain of channels (first hit wins).
fn match_chain(label: &str, chain: &[Channel]) -> Option<Class> {
    chain.iter().find_map(|&ch| match_channel(label, ch))
}

/// The class of a tagged node (`filter_node`, `parse_node`, then nodes → ways).
pub fn node_class(tags: &Tags) -> Option<Class> {
    if !has_meaningful_tags(tags) || !filter_level(tags) {
        return None;
    }
    match_chain(&node_label(tags)?, &[Channel::Nodes, Channel::Ways])
}

/// What a way's tags allow it to become. Whether it is an area also depends on it being closed,
/// which is known only once its node references are resolved: see [`WayClasses::resolve`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WayClasses {
    /// The way passes `filter_area` if closed.
    pub area_eligible: bool,
    /// Its class as an area (areas → ways → nodes); `None` if no group matches.
    pub area: Option<Class>,
    /// Its class as a line (ways → nodes), when it is not an area.
    pub line: Option<Class>,
}

/// How a way is drawn, once resolved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WayKind {
    Area(Class),
    Line(Class),
}

impl WayClasses {
    /// Classify a way's tags.
    pub fn of(tags: &Tags) -> WayClasses {
        let level_ok = filter_level(tags);
        let area_eligible = has_meaningful_tags(tags) && has_area_tags(tags) && level_ok;
        let area = if area_eligible {
            area_label(tags).and_then(|l| match_chain(&l, &[Channel::Areas, Channel::Ways, Channel::Nodes]))
        } else {
            None
        };
        let line = if !tags.is_empty() && level_ok {
            way_label(tags).and_then(|l| match_chain(&l, &[Channel::Ways, Channel::Nodes]))
        } else {
            None
        };
        WayClasses { area_eligible, area, line }
    }

    /// Whether the way can be drawn at all (as an area or as a line).
    pub fn drawable(&self) -> bool {
        self.line.is_some() || self.area.is_some()
    }

    /// `filter_area` holds for a closed eligible way; otherwise `filter_way` decides.
    pub fn resolve(&self, closed: bool) -> Option<WayKind> {
        if closed && self.area_eligible {
            self.area.map(WayKind::Area)
        } else {
            self.line.map(WayKind::Line)
        }
    }
}

/// The class of a relation: only `type=multipolygon`, with its area label (areas → ways → nodes).
/// `None`: not a drawable multipolygon. `Some(None)`: a multipolygon with no area label of its
/// own, an old-style one whose outer ways carry the tags (drawn with `--areas osmium` only).
pub fn relation_class(tags: &Tags) -> Option<Option<Class>> {
    if get(tags, "type") != Some("multipolygon") {
        return None;
    }
    match area_label(tags) {
        Some(label) => match_chain(&label, &[Channel::Areas, Channel::Ways, Channel::Nodes]).map(Some),
        None => Some(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cls(label: &str, ch: Channel) -> Option<&'static str> {
        match_channel(label, ch).map(|c| c.name())
    }

    #[test]
    fn tables_have_reference_sizes() {
        assert_eq!((AREAS.len(), WAYS.len(), NODES.len()), (7, 10, 33));
        assert_eq!(Class::BUILDING_OUTLINE.name(), "building_outline");
        assert_eq!(Class::ROAD.name(), "road");
        assert_eq!(Class::BUILDING.name(), "building");
    }

    #[test]
    fn prefix_match_in_list_order() {
        assert_eq!(cls("highway:residential", Channel::Ways), Some("road"));
        assert_eq!(cls("highway:primary_link", Channel::Ways), Some("road"));
        assert_eq!(cls("highway:living_street", Channel::Ways), None);
        assert_eq!(cls("highway:road", Channel::Ways), None);
        // prefix, not full match: `amenity:parking_space` is parking
        assert_eq!(cls("amenity:parking_space", Channel::Areas), Some("parking"));
        assert_eq!(cls("building:house", Channel::Areas), Some("building"));
        assert_eq!(cls("buildingx", Channel::Areas), Some("building"));
        assert_eq!(cls("waterway:riverbank", Channel::Areas), Some("water"));
        assert_eq!(cls("shop:bakery", Channel::Nodes), Some("shop"));
        assert_eq!(cls("xhighway:residential", Channel::Ways), None);
    }

    #[test]
    fn level_filters() {
        assert!(filter_level(&[("level", "0;1")]));
        assert!(filter_level(&[("level", "1, 2")]));
        assert!(!filter_level(&[("level", "2")]));
        assert!(!filter_level(&[("level", "ground")]));
        assert!(!filter_level(&[("layer", "-1")]));
        assert!(filter_level(&[("layer", "-1;1")]));
        assert!(filter_level(&[("layer", "x")]));
        assert!(!filter_level(&[("location", "underground")]));
    }

    #[test]
    fn labels_and_fallbacks() {
        assert_eq!(area_label(&[("building", "yes"), ("amenity", "school")]).as_deref(), Some("building:school"));
        assert_eq!(area_label(&[("building", "yes")]).as_deref(), Some("building"));
        assert_eq!(node_label(&[("amenity", "disused:pub"), ("shop", "x")]).as_deref(), Some("shop:x"));
        // a fence node goes to the ways channel
        assert_eq!(node_class(&[("barrier", "fence")]), Some(Class { channel: Channel::Ways, index: 1 }));
        assert_eq!(node_class(&[("name", "x")]), None);
        // a closed highway area is filled into the ways channel
        let w = WayClasses::of(&[("area:highway", "residential"), ("area", "yes")]);
        assert_eq!(w.resolve(true), Some(WayKind::Area(Class::ROAD)));
        // a closed road is a line (no area tag)
        let w = WayClasses::of(&[("highway", "residential")]);
        assert_eq!(w.resolve(true), Some(WayKind::Line(Class::ROAD)));
        // a shop area goes to the nodes channel
        let w = WayClasses::of(&[("shop", "bakery")]);
        assert_eq!(w.resolve(true), Some(WayKind::Area(Class { channel: Channel::Nodes, index: 12 })));
        // an eligible closed area with no class is not drawn as a line either
        let w = WayClasses::of(&[("landuse", "residential"), ("barrier", "hedge")]);
        assert_eq!(w.resolve(true), None);
        assert_eq!(w.resolve(false), Some(WayKind::Line(Class { channel: Channel::Ways, index: 3 })));
        assert_eq!(relation_class(&[("type", "multipolygon"), ("building", "yes")]), Some(Some(Class::BUILDING)));
        assert_eq!(relation_class(&[("type", "route"), ("building", "yes")]), None);
        // an area label that no class matches: not drawable; no area label at all: old style
        assert_eq!(relation_class(&[("type", "multipolygon"), ("landuse", "quarry")]), None);
        assert_eq!(relation_class(&[("type", "multipolygon"), ("name", "x")]), Some(None));
    }
}
