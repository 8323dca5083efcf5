//! The ENU projection against the reference's east/north columns of the KITTI trajectories.

use crate::util::{json, shared};
use opal::geo::projection::Projection;

#[test]
fn projection_matches_kitti_trajectory_csvs() {
    let dir = shared("opal-reference/kitti_trajectories");
    let seqs = json(&dir.join("sequences.json"));
    let mut checked = 0;
    for seq in ["00", "01", "02", "04", "05", "06", "07", "08", "09", "10"] {
        let text = std::fs::read_to_string(dir.join(format!("kitti_{seq}.csv"))).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
        let (lat, lon, et, nt, es, ns) = (
            col("lat_deg"),
            col("lon_deg"),
            col("east_train_m"),
            col("north_train_m"),
            col("east_test_m"),
            col("north_test_m"),
        );
        let meta = &seqs["sequences"][seq];
        let refs = |key: &str| -> Option<Projection> {
            let v: Vec<f64> = meta[key].as_array()?.iter().filter_map(|x| x.as_f64()).collect();
            Some(Projection::new(v[0], v[1]))
        };
        let train = refs("train_projection_ref_latlonalt").expect("train ref");
        let test = refs("test_projection_ref_latlonalt");
        for line in lines {
            let f: Vec<&str> = line.split(',').collect();
            let p = |i: usize| f[i].parse::<f64>().unwrap();
            let [e, n] = train.project(p(lat), p(lon)).unwrap();
            assert!((e - p(et)).abs() <= 1e-4 && (n - p(nt)).abs() <= 1e-4, "seq {seq}: {line}");
            if let (Some(test), false) = (&test, f[es].is_empty()) {
                let [e, n] = test.project(p(lat), p(lon)).unwrap();
                assert!((e - p(es)).abs() <= 1e-4 && (n - p(ns)).abs() <= 1e-4, "seq {seq} (test): {line}");
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 4541 + 1101 + 4661 + 271 + 2761 + 1101 + 1101 + 4071 + 1591 + 1201);
}

#[test]
fn utm_matches_pyproj_on_the_golden_sampler() {
    use opal::geo::utm::{forward, inverse, Zone};
    let text = std::fs::read_to_string(shared("golden-raster/liechtenstein_vaduz/db_road_1m_detail.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (e, n, lat, lon, node) = (col("utm32n_e"), col("utm32n_n"), col("lat"), col("lon"), col("is_node"));
    let zone = Zone { number: 32, north: true };
    let (mut max_fwd, mut max_inv, mut rows) = (0.0f64, 0.0f64, 0);
    for line in lines {
        let f: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        if f[node] == 1.0 {
            let [x, y] = forward(zone, f[lat], f[lon]);
            max_fwd = max_fwd.max((x - f[e]).abs()).max((y - f[n]).abs());
        } else {
            let (la, lo) = inverse(zone, f[e], f[n]);
            max_inv = max_inv.max((la - f[lat]).abs()).max((lo - f[lon]).abs());
        }
        rows += 1;
    }
    eprintln!("UTM vs pyproj over {rows} rows: forward max {max_fwd:.2e} m, inverse max {max_inv:.2e} deg");
    assert!(rows > 19_000);
    assert!(max_fwd < 1e-3, "forward differs by {max_fwd} m");
    assert!(max_inv < 1e-10, "inverse differs by {max_inv} deg");
}
