//! Positions of tiles: trajectory CSVs (OPAL's `kitti_XX.csv` and plain `lat,lon` lists),
//! KITTI odometry poses placed on the globe by a geo-anchor, and KITTI raw / KITTI-360 OXTS
//! folders. Every position is the LiDAR (Velodyne) origin of a frame, as OPAL's trajectories.

use crate::error::{Error, Result};
use crate::geo::projection::Projection;
use std::path::Path;

/// Where a tile is centred.
#[derive(Debug, Clone, PartialEq)]
pub struct Position {
    pub seq: String,
    /// Frame index of the scan (-1 where the position is no frame, e.g. a database sample).
    pub frame: i32,
    pub lat: f64,
    pub lon: f64,
    /// East/north in the region's projection, when the input gave them (the projection's
    /// origin must then be given too).
    pub east_north: Option<[f64; 2]>,
}

fn input(path: &Path, line: usize, msg: impl Into<String>) -> Error {
    Error::Input { path: path.into(), line, msg: msg.into() }
}

fn invalid(path: &Path, msg: impl Into<String>) -> Error {
    Error::Invalid { path: path.into(), msg: msg.into() }
}

/// The text of a file, without a UTF-8 byte-order mark (one would hide the first header name).
fn read_text(path: &Path) -> Result<String> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Ok(match text.strip_prefix('\u{feff}') {
        Some(rest) => rest.to_string(),
        None => text,
    })
}

/// The default sequence name of a file: its stem's trailing digits (`kitti_00.csv` -> `00`),
/// or the whole stem if it has none.
pub fn seq_from_path(path: &Path) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = stem.strip_suffix(".osm").unwrap_or(&stem).to_string();
    let digits: String =
        stem.chars().rev().take_while(|c| c.is_ascii_digit()).collect::<Vec<_>>().into_iter().rev().collect();
    if digits.is_empty() {
        stem
    } else {
        digits
    }
}

/// Which columns a positions CSV has.
enum Layout {
    LatLon { frame: Option<usize>, lat: usize, lon: usize },
    EastNorth { frame: Option<usize>, east: usize, north: usize },
}

/// Read a positions CSV: with a header naming `lat`/`lat_deg` and `lon`/`lon_deg` (or
/// `east`/`east_m` and `north`/`north_m`), optionally `frame`, extra columns allowed; or a plain
/// headerless `lat,lon` list (frames are then the row numbers). `skip_first_row` drops the first
/// data row, as the reference's loader does by accident with headerless files.
pub fn read_csv(path: &Path, seq: &str, skip_first_row: bool) -> Result<Vec<Position>> {
    let text = read_text(path)?;
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()).peekable();
    let Some(&(_, first)) = lines.peek() else {
        return Err(input(path, 1, "the file has no rows"));
    };
    let is_header = first.split(',').any(|c| c.trim().parse::<f64>().is_err());
    let layout = if is_header {
        let names: Vec<String> = first.split(',').map(|c| c.trim().to_ascii_lowercase()).collect();
        let find = |alts: &[&str]| names.iter().position(|n| alts.contains(&n.as_str()));
        let frame = find(&["frame"]);
        lines.next();
        match (
            find(&["lat", "lat_deg"]),
            find(&["lon", "lon_deg"]),
            find(&["east", "east_m"]),
            find(&["north", "north_m"]),
        ) {
            (Some(lat), Some(lon), _, _) => Layout::LatLon { frame, lat, lon },
            (_, _, Some(east), Some(north)) => Layout::EastNorth { frame, east, north },
            _ => {
                return Err(input(
                    path,
                    1,
                    format!("the header {first:?} names neither lat,lon nor east,north columns"),
                ))
            }
        }
    } else {
        Layout::LatLon { frame: None, lat: 0, lon: 1 }
    };
    let mut out = Vec::new();
    for (k, (i, line)) in lines.enumerate() {
        if skip_first_row && k == 0 {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |c: usize, what: &str| -> Result<f64> {
            let v = cells.get(c).ok_or_else(|| input(path, i + 1, format!("no {what} column")))?;
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| input(path, i + 1, format!("{what} {v:?} is not a finite number")))
        };
        let frame_of = |c: Option<usize>| -> Result<i32> {
            match c {
                Some(c) => {
                    let v = num(c, "frame")?;
                    if v.fract() != 0.0 || v < 0.0 || v > i32::MAX as f64 {
                        return Err(input(path, i + 1, format!("frame {v} is not a frame number")));
                    }
                    Ok(v as i32)
                }
                None => Ok(out.len() as i32),
            }
        };
        let p = match layout {
            Layout::LatLon { frame, lat, lon } => {
                let (la, lo) = (num(lat, "lat")?, num(lon, "lon")?);
                if la.abs() > 90.0 || lo.abs() > 180.0 {
                    return Err(input(path, i + 1, format!("({la}, {lo}) is not a latitude/longitude")));
                }
                Position { seq: seq.into(), frame: frame_of(frame)?, lat: la, lon: lo, east_north: None }
            }
            Layout::EastNorth { frame, east, north } => Position {
                seq: seq.into(),
                frame: frame_of(frame)?,
                lat: f64::NAN,
                lon: f64::NAN,
                east_north: Some([num(east, "east")?, num(north, "north")?]),
            },
        };
        out.push(p);
    }
    if out.is_empty() {
        return Err(input(path, 1, "the file has no position rows"));
    }
    Ok(out)
}

/// Headings (`yaw_velo_rad`: the LiDAR x axis, counter-clockwise from East) by frame of a
/// trajectory CSV that has the `frame` and `yaw_velo_rad` columns; empty otherwise.
pub fn read_headings(path: &Path) -> Result<Vec<(i32, f64)>> {
    let text = read_text(path)?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').map(str::trim).collect();
    let (Some(f), Some(y)) =
        (header.iter().position(|h| *h == "frame"), header.iter().position(|h| *h == "yaw_velo_rad"))
    else {
        return Ok(Vec::new());
    };
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let v = numbers(path, i + 2, l)?;
            match (v.get(f), v.get(y)) {
                (Some(&fr), Some(&yaw)) => Ok((fr as i32, yaw)),
                _ => Err(input(path, i + 2, "missing frame or yaw_velo_rad")),
            }
        })
        .collect()
}

/// A rigid transform: 3x3 rotation (row-major) and translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub r: [[f64; 3]; 3],
    pub t: [f64; 3],
}

impl Pose {
    pub const IDENTITY: Pose = Pose { r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], t: [0.0; 3] };

    /// From 12 numbers, a 3x4 row-major matrix.
    pub fn from_3x4(v: &[f64]) -> Pose {
        Pose { r: [[v[0], v[1], v[2]], [v[4], v[5], v[6]], [v[8], v[9], v[10]]], t: [v[3], v[7], v[11]] }
    }

    /// `self * o`.
    pub fn then(&self, o: &Pose) -> Pose {
        let row = |i: usize| self.r[i];
        let r = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| row(i)[k] * o.r[k][j]).sum::<f64>()));
        let t = [0, 1, 2].map(|i| self.t[i] + (0..3).map(|k| row(i)[k] * o.t[k]).sum::<f64>());
        Pose { r, t }
    }

    pub fn inverse(&self) -> Pose {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.r[j][i];
            }
        }
        let t = [0, 1, 2].map(|i| -(0..3).map(|k| r[i][k] * self.t[k]).sum::<f64>());
        Pose { r, t }
    }

    /// Rotation `Rz(yaw) Ry(pitch) Rx(roll)` (KITTI's OXTS convention), no translation.
    pub fn from_rpy(roll: f64, pitch: f64, yaw: f64) -> Pose {
        let (sr, cr) = roll.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sy, cy) = yaw.sin_cos();
        let r = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ];
        Pose { r, t: [0.0; 3] }
    }

    /// The roll, pitch and yaw of [`Pose::from_rpy`] that give this rotation (pitch within
    /// ±90°).
    pub fn to_rpy(&self) -> (f64, f64, f64) {
        let r = &self.r;
        (r[2][1].atan2(r[2][2]), (-r[2][0]).clamp(-1.0, 1.0).asin(), r[1][0].atan2(r[0][0]))
    }
}

/// Numbers of a whitespace- or comma-separated line.
fn numbers(path: &Path, line: usize, s: &str) -> Result<Vec<f64>> {
    s.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|p| !p.is_empty())
        .map(|p| {
            p.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| input(path, line, format!("{p:?} is not a finite number")))
        })
        .collect()
}

/// The `Tr:` (Velodyne -> camera 0) matrix of a KITTI odometry `calib.txt`.
pub fn read_kitti_calib(path: &Path) -> Result<Pose> {
    let text = read_text(path)?;
    for (i, line) in text.lines().enumerate() {
        if let Some(rest) = line.strip_prefix("Tr:") {
            let v = numbers(path, i + 1, rest)?;
            if v.len() != 12 {
                return Err(input(path, i + 1, format!("Tr has {} numbers, not 12", v.len())));
            }
            return Ok(Pose::from_3x4(&v));
        }
    }
    Err(invalid(path, "no 'Tr:' line"))
}

/// The geo-anchor of frame 0: where the Velodyne was and how it was turned, in the ENU frame
/// at that point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
    pub rotation: Pose,
}

impl Anchor {
    /// From a trajectory CSV (the row of frame 0, with `lat_deg, lon_deg, alt_m` and the rotation
    /// `T00..T22` of `T_w_velo`, or `yaw_velo_rad`), or from the text `LAT,LON,ALT,YAW[,PITCH,ROLL]`
    /// (radians, yaw counter-clockwise from East).
    pub fn parse(spec: &str) -> Result<Anchor> {
        let path = Path::new(spec);
        if !path.exists() {
            let v: Vec<f64> =
                spec.split(',').map(|p| p.trim().parse::<f64>()).collect::<std::result::Result<_, _>>().map_err(
                    |_| Error::Usage(format!("the anchor {spec:?} is neither a file nor LAT,LON,ALT,YAW[,PITCH,ROLL]")),
                )?;
            if !(4..=6).contains(&v.len()) {
                return Err(Error::Usage(format!("the anchor {spec:?}: expected LAT,LON,ALT,YAW[,PITCH,ROLL]")));
            }
            if !(v.iter().all(|x| x.is_finite()) && v[0].abs() <= 90.0 && v[1].abs() <= 180.0) {
                return Err(Error::Usage(format!("the anchor {spec:?}: not a finite latitude, longitude and angles")));
            }
            let g = |i: usize| v.get(i).copied().unwrap_or(0.0);
            return Ok(Anchor { lat: v[0], lon: v[1], alt: v[2], rotation: Pose::from_rpy(g(5), g(4), v[3]) });
        }
        let text = read_text(path)?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or("").split(',').map(str::trim).collect();
        let col = |n: &str| header.iter().position(|h| *h == n);
        let (Some(lat), Some(lon), Some(frame)) = (col("lat_deg"), col("lon_deg"), col("frame")) else {
            return Err(input(path, 1, "an anchor CSV needs frame, lat_deg and lon_deg columns"));
        };
        for (i, line) in lines.enumerate() {
            let v = numbers(path, i + 2, line)?;
            if v.get(frame) != Some(&0.0) {
                continue;
            }
            if v.len() < header.len() {
                let msg =
                    format!("the row of frame 0 has {} values, the header names {} columns", v.len(), header.len());
                return Err(input(path, i + 2, msg));
            }
            let (la, lo) = (v[lat], v[lon]);
            if !(la.abs() <= 90.0 && lo.abs() <= 180.0) {
                return Err(input(path, i + 2, format!("({la}, {lo}) is not a latitude/longitude")));
            }
            let alt = col("alt_m").map_or(0.0, |c| v[c]);
            let rotation = match (0..9).map(|k| col(&format!("T{}{}", k / 3, k % 3))).collect::<Option<Vec<_>>>() {
                Some(cols) => {
                    let r: Vec<f64> = cols.iter().map(|&c| v[c]).collect();
                    Pose { r: [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]], t: [0.0; 3] }
                }
                None => match col("yaw_velo_rad") {
                    Some(c) => Pose::from_rpy(0.0, 0.0, v[c]),
                    None => return Err(input(path, i + 2, "no rotation columns (T00..T22 or yaw_velo_rad)")),
                },
            };
            return Ok(Anchor { lat: v[lat], lon: v[lon], alt, rotation });
        }
        Err(invalid(path, "no row with frame 0"))
    }
}

/// KITTI odometry poses (`poses/XX.txt`: 3x4 camera-0 poses, one per frame) placed on the globe:
/// the Velodyne pose of frame i relative to frame 0 is `Tr^-1 P0^-1 Pi Tr`, turned and placed
/// by the anchor.
pub fn read_kitti_poses(poses: &Path, calib: &Path, anchor: &Anchor, seq: &str) -> Result<Vec<Position>> {
    let enu = Projection::with_alt(anchor.lat, anchor.lon, anchor.alt);
    let velo = read_kitti_velo_poses(poses, calib)?;
    Ok(velo
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let t = anchor.rotation.then(v).t;
            let (lat, lon, _) = enu.unproject3(t[0], t[1], t[2]);
            Position { seq: seq.into(), frame: i as i32, lat, lon, east_north: None }
        })
        .collect())
}

/// The Velodyne poses of KITTI odometry poses relative to frame 0's (`Tr^-1 P0^-1 Pi Tr`), one
/// per frame.
pub fn read_kitti_velo_poses(poses: &Path, calib: &Path) -> Result<Vec<Pose>> {
    let tr = read_kitti_calib(calib)?;
    let text = read_text(poses)?;
    let mut p0_inv = None;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let v = numbers(poses, i + 1, line)?;
        if v.len() != 12 {
            return Err(input(poses, i + 1, format!("a pose has 12 numbers, this line {}", v.len())));
        }
        let p = Pose::from_3x4(&v);
        let p0_inv = *p0_inv.get_or_insert_with(|| p.inverse());
        out.push(tr.inverse().then(&p0_inv).then(&p).then(&tr));
    }
    if out.is_empty() {
        return Err(input(poses, 1, "no poses"));
    }
    Ok(out)
}

/// `calib_imu_to_velo.txt`: `R:` (9 numbers) and `T:` (3), with `x_velo = R x_imu + T`.
fn read_imu_to_velo(path: &Path) -> Result<Pose> {
    let text = read_text(path)?;
    let (mut r, mut t) = (None, None);
    for (i, line) in text.lines().enumerate() {
        if let Some(rest) = line.strip_prefix("R:") {
            r = Some(numbers(path, i + 1, rest)?);
        } else if let Some(rest) = line.strip_prefix("T:") {
            t = Some(numbers(path, i + 1, rest)?);
        }
    }
    match (r, t) {
        (Some(r), Some(t)) if r.len() == 9 && t.len() == 3 => {
            Ok(Pose { r: [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]], t: [t[0], t[1], t[2]] })
        }
        _ => Err(invalid(path, "expected 'R:' with 9 numbers and 'T:' with 3")),
    }
}

/// A KITTI raw / KITTI-360 OXTS folder (`DIR/data/NNNNNNNNNN.txt`, or the files directly in
/// `DIR`): the Velodyne origin of each frame from the IMU's lat, lon, alt, roll, pitch, yaw.
pub fn read_oxts(dir: &Path, imu_to_velo: &Path, seq: &str) -> Result<Vec<Position>> {
    let velo_in_imu = read_imu_to_velo(imu_to_velo)?.inverse().t;
    oxts_records(dir)?
        .into_iter()
        .map(|(frame, v)| {
            let r = Pose::from_rpy(v[3], v[4], v[5]);
            let d = r.then(&Pose { r: Pose::IDENTITY.r, t: velo_in_imu }).t;
            let (lat, lon, _) = Projection::with_alt(v[0], v[1], v[2]).unproject3(d[0], d[1], d[2]);
            Ok(Position { seq: seq.into(), frame, lat, lon, east_north: None })
        })
        .collect()
}

/// The IMU's yaw (radians counter-clockwise from East) of each record of an OXTS folder, by
/// frame: with [`read_oxts`], the drive's planar poses.
pub fn read_oxts_yaws(dir: &Path) -> Result<Vec<(i32, f64)>> {
    Ok(oxts_records(dir)?.into_iter().map(|(frame, v)| (frame, v[5])).collect())
}

/// Each record of an OXTS folder (its first line's numbers, at least 6), by frame.
fn oxts_records(dir: &Path) -> Result<Vec<(i32, Vec<f64>)>> {
    let data = if dir.join("data").is_dir() { dir.join("data") } else { dir.to_path_buf() };
    let mut files: Vec<(i32, std::path::PathBuf)> = std::fs::read_dir(&data)
        .map_err(|e| Error::io(&data, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .filter_map(|p| p.file_stem().and_then(|s| s.to_str()).and_then(|s| s.parse().ok()).map(|f| (f, p)))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(invalid(&data, "no OXTS files NNNNNNNNNN.txt"));
    }
    files
        .into_iter()
        .map(|(frame, path)| {
            let text = read_text(&path)?;
            let v = numbers(&path, 1, text.lines().next().unwrap_or(""))?;
            if v.len() < 6 {
                return Err(input(&path, 1, "an OXTS record starts with lat lon alt roll pitch yaw"));
            }
            Ok((frame, v))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_names() {
        assert_eq!(seq_from_path(Path::new("x/kitti_00.csv")), "00");
        assert_eq!(
            seq_from_path(Path::new("2013_05_28_drive_0009_sync_latlon_osm_pose.csv")),
            "2013_05_28_drive_0009_sync_latlon_osm_pose"
        );
        assert_eq!(seq_from_path(Path::new("poses/07.txt")), "07");
    }

    #[test]
    fn roll_pitch_and_yaw_round_trip() {
        for (roll, pitch, yaw) in [(0.0, 0.0, 0.0), (0.03, -0.05, 2.9), (-0.4, 1.2, -3.0)] {
            let (r, p, y) = Pose::from_rpy(roll, pitch, yaw).to_rpy();
            assert!((r - roll).abs() < 1e-12 && (p - pitch).abs() < 1e-12 && (y - yaw).abs() < 1e-12);
        }
    }

    #[test]
    fn pose_algebra() {
        let a = Pose::from_rpy(0.1, -0.2, 1.3).then(&Pose { r: Pose::IDENTITY.r, t: [1.0, 2.0, 3.0] });
        let i = a.then(&a.inverse());
        for r in 0..3 {
            for c in 0..3 {
                assert!((i.r[r][c] - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
            assert!(i.t[r].abs() < 1e-12);
        }
    }
}
