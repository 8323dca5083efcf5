//! The files of a tracked drive, written into its folder together: `track.csv` (a row per frame),
//! `track.geojson` (the track as a line, each frame a point), `metrics.json` (the settings, the
//! figures, the timings) and `track.png` ([`super::picture`]).

use super::job::{TrackRow, Tracked};
use crate::error::Result;
use crate::util::output::write_files_atomic;
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::Path;

pub const TRACK_CSV: &str = "track.csv";
pub const TRACK_GEOJSON: &str = "track.geojson";
pub const METRICS_JSON: &str = "metrics.json";
pub const TRACK_PNG: &str = "track.png";

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|v| v.is_finite()).map_or(String::new(), |v| format!("{v:.digits$}"))
}

/// `track.csv`: `frame, scan_frame, lat, lon, east, north, heading` (radians counter-clockwise
/// from East, as the trajectories' `yaw_velo_rad`), `confidence, points, odometry_fallback,
/// odometry_blind, odometry_m, odometry_turn_deg` (the step the filter moved by from the frame
/// before), and with a trajectory `error_m, single_error_m`. A frame before the first estimate has
/// empty position fields; an error with no estimate is `inf`.
pub fn csv(rows: &[TrackRow]) -> String {
    let truth = rows.iter().any(|r| r.error_m.is_some());
    let mut s =
        String::from("frame,scan_frame,lat,lon,east,north,heading,confidence,points,odometry_fallback,odometry_blind,odometry_m,odometry_turn_deg",
    );
    s += if truth { ",error_m,single_error_m\n" } else { "\n" };
    for r in rows {
        let ll = r.lat_lon;
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{:.3},{},{},{},{:.3},{:.3}",
            r.frame,
            r.scan_frame,
            opt(ll.map(|p| p[0]), 8),
            opt(ll.map(|p| p[1]), 8),
            opt(r.xy.map(|p| p[0]), 2),
            opt(r.xy.map(|p| p[1]), 2),
            opt(r.heading, 4),
            r.confidence,
            r.points,
            u8::from(r.odometry_fallback),
            u8::from(r.odometry_blind),
            r.odometry.metres,
            r.odometry.turn.to_degrees()
        );
        if truth {
            let e = |v: Option<f64>| {
                v.map_or(String::new(), |v| if v.is_finite() { format!("{v:.2}") } else { "inf".into() })
            };
            let _ = write!(s, ",{},{}", e(r.error_m), e(r.single_error_m));
        }
        s.push('\n');
    }
    s
}

/// `track.geojson`: the track as a LineString, then a Point per estimated frame with its
/// frame, confidence and errors.
pub fn geojson(rows: &[TrackRow]) -> Value {
    let lonlat = |p: [f64; 2]| json!([p[1], p[0]]);
    let line: Vec<Value> = rows.iter().filter_map(|r| r.lat_lon).map(lonlat).collect();
    let mut features = vec![json!({
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": line},
        "properties": {"name": "track"},
    })];
    let num = |v: Option<f64>| v.filter(|v| v.is_finite()).map_or(Value::Null, |v| json!(v));
    features.extend(rows.iter().filter_map(|r| {
        r.lat_lon.map(|p| {
            json!({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": lonlat(p)},
                "properties": {
                    "frame": r.frame, "scan_frame": r.scan_frame, "confidence": r.confidence,
                    "heading": num(r.heading), "error_m": num(r.error_m), "single_error_m": num(r.single_error_m),
                },
            })
        })
    }));
    json!({"type": "FeatureCollection", "features": features})
}

/// Best, median and mean of `v`, milliseconds.
fn ms(v: &[f64]) -> Value {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return Value::Null;
    }
    let mean = s.iter().sum::<f64>() / s.len() as f64;
    json!({"best": s[0] * 1e3, "median": s[s.len() / 2] * 1e3, "mean": mean * 1e3})
}

/// `metrics.json`: `setup` (what the caller says was run), then what tracking found.
pub fn metrics_json(t: &Tracked, setup: Value) -> Value {
    let tm = &t.timings;
    let fallbacks = t.rows.iter().filter(|r| r.odometry_fallback).count();
    let blind = t.rows.iter().filter(|r| r.odometry_blind).count();
    json!({
        "tool": concat!("opal-train ", env!("CARGO_PKG_VERSION")),
        "setup": setup,
        "frames": t.rows.len(),
        "graph_nodes": t.graph_nodes,
        "temperature": {"value": t.temperature, "fit": t.fit},
        "odometry": {"registration_fallbacks": fallbacks, "blind_registrations": blind, "drift": t.drift},
        "metrics": t.metrics,
        "timings_s": {
            "read": tm.read, "preprocess": tm.preprocess, "describe": tm.describe, "search": tm.search,
            "odometry": tm.odometry, "graph": tm.graph,
        },
        "filter_per_frame_ms": ms(&tm.filter_per_frame),
    })
}

/// Write the four files into `dir` (claimed by the caller) together.
pub fn write_track(dir: &Path, t: &Tracked, setup: Value, png: &[u8]) -> Result<()> {
    let csv = csv(&t.rows);
    let geo = serde_json::to_string(&geojson(&t.rows)).expect("serialisable") + "\n";
    let metrics = serde_json::to_string_pretty(&metrics_json(t, setup)).expect("serialisable") + "\n";
    let (a, b, c, d) = (dir.join(TRACK_CSV), dir.join(TRACK_GEOJSON), dir.join(METRICS_JSON), dir.join(TRACK_PNG));
    write_files_atomic(&[(&a, csv.as_bytes()), (&b, geo.as_bytes()), (&d, png), (&c, metrics.as_bytes())])
}
