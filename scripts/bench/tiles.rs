//! In-process timings for `scripts/bench-tiles.py` (run with `cargo bench --bench tiles`):
//! reading + rendering the two golden regions, and 1000 random crops.
//!
//! Needs `../shared/data` beside the checkout. Prints one line per measurement.

use opal::geo::projection::Projection;
use opal::map::mosaic::{Mosaic, Region};
use opal::map::render::render_data;
use opal::util::progress::Progress;
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

fn stats(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2])
}

/// xorshift64*: a fixed-seed generator for the crop positions.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let u = (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
        lo + u * (hi - lo)
    }
}

fn main() {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let cases = [
        ("vaduz", "real/osm/other/liechtenstein-2013-08-03.osm.pbf", (47.1365, 9.5215), [-500.0, -500.0, 500.0, 500.0]),
        ("kotka", "real/osm/other/pyrosm_test_kotka.osm.pbf", (60.53, 26.955), [-400.0, -300.0, 400.0, 300.0]),
    ];
    let runs = 20;
    let mut vaduz: Option<Mosaic> = None;
    for (name, src, (lat, lon), b) in cases {
        let proj = Projection::new(lat, lon);
        let region = Region::new(b[0], b[1], b[2], b[3]).unwrap();
        let mut times = Vec::new();
        for _ in 0..runs {
            let t = Instant::now();
            let osm = opal::map::osm::read(&shared.join(src)).unwrap();
            let (m, _) = render_data(&osm, &proj, &region, Default::default(), &Progress::hidden()).unwrap();
            times.push(t.elapsed().as_secs_f64());
            if name == "vaduz" {
                vaduz = Some(m);
            }
        }
        let (lo, med) = stats(times);
        println!("read+render {name}: min {:.1} ms, median {:.1} ms ({runs} runs)", lo * 1e3, med * 1e3);
    }
    let m = vaduz.unwrap();
    let r = m.region;
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let centres: Vec<[f64; 2]> =
        (0..1000).map(|_| [rng.uniform(r.xmin, r.xmax), rng.uniform(r.ymin, r.ymax)]).collect();
    let mut buf = vec![0u8; opal::consts::TILE_BYTES];
    let (mut into, mut alloc, mut par) = (Vec::new(), Vec::new(), Vec::new());
    let mut check = 0u64;
    for _ in 0..runs {
        let t = Instant::now();
        for &c in &centres {
            m.crop_into(c, &mut buf);
            check = check.wrapping_add(buf[20_100] as u64);
        }
        into.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        for &c in &centres {
            check = check.wrapping_add(m.crop(c).raster[20_100] as u64);
        }
        alloc.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let sum: u64 = centres
            .par_chunks(centres.len() / rayon::current_num_threads())
            .map(|cs| {
                let mut b = vec![0u8; opal::consts::TILE_BYTES];
                cs.iter()
                    .map(|&c| {
                        m.crop_into(c, &mut b);
                        b[20_100] as u64
                    })
                    .sum::<u64>()
            })
            .sum();
        par.push(t.elapsed().as_secs_f64());
        check = check.wrapping_add(sum);
    }
    let ((a, b), (c, d)) = (stats(into), stats(alloc));
    println!(
        "1000 crops (vaduz, uniform in the region) into one buffer: min {:.2} ms, median {:.2} ms",
        a * 1e3,
        b * 1e3
    );
    let (e, f) = stats(par);
    println!(
        "1000 crops on {} threads, one buffer each: min {:.2} ms, median {:.2} ms",
        rayon::current_num_threads(),
        e * 1e3,
        f * 1e3
    );
    println!("1000 crops, each a new raster: min {:.2} ms, median {:.2} ms (checksum {check})", c * 1e3, d * 1e3);
}
