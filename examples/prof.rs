#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use burn::prelude::*;
use opal::model::{OpalConfig, PolarResampler};
use std::time::Instant;
fn main() {
    let shards = opal::shards::ShardSet::open(std::path::Path::new("out/shards")).unwrap();
    let set = shards.set("train-00").unwrap().clone();
    let small = std::env::var("FULL").is_err();
    let cfg = if small { OpalConfig::small() } else { OpalConfig::new() };
    let device = Device::flex().autodiff();
    let model = cfg.init(&device).unwrap();
    let sampler = PolarResampler::new(model.grid(), &device);
    let b: usize = std::env::var("B").map(|v| v.parse().unwrap()).unwrap_or(3);
    let mut scans = vec![];
    let mut rasters = vec![];
    let mut rings = vec![];
    for f in 0..b {
        let s = shards.scan("00", (f % 3) as i32).unwrap();
        scans.push(s);
        let (r, g) = shards.train_tile(&set.tiles, "00", (f % 3) as i32).unwrap();
        rasters.push(r);
        rings.push(<[u16; 360]>::try_from(g).unwrap());
    }
    for _ in 0..3 {
        let t = Instant::now();
        let inp = opal::data::scan_inputs(&scans);
        let pts = model.points(&inp, 0, &device);
        let t_pts = t.elapsed();
        let pi = model.lidar.point_input(&pts);
        let _ = pi.clone().sum().into_scalar::<f32>();
        let t1 = t.elapsed();
        let mlp = model.lidar.pointnet.forward(pi);
        let _ = mlp.clone().sum().into_scalar::<f32>();
        let t2 = t.elapsed();
        let vm = opal::model::voxel_max(mlp, &pts.voxel_of_point, pts.voxels.len());
        let _ = vm.clone().sum().into_scalar::<f32>();
        let t3 = t.elapsed();
        eprintln!("point_input {:?} pointnet {:?} voxel_max {:?}", t1 - t_pts, t2 - t1, t3 - t2);
        let x = model.lidar.forward(&pts, None);
        let _ = x.clone().sum().into_scalar::<f32>();
        let t_lin = t.elapsed();
        let osm = model.map_descriptors(&sampler, &rasters, &rings);
        let _ = osm.clone().sum().into_scalar::<f32>();
        let t_map = t.elapsed();
        let pc = model.lidar_descriptors(&inp, 0, &device);
        let _ = pc.clone().sum().into_scalar::<f32>();
        let t_pc = t.elapsed();
        let loss = opal::loss::CircleLossConfig::new().forward(osm, pc);
        let g = loss.backward();
        let t_bwd = t.elapsed();
        drop(g);
        eprintln!(
            "points {:?} lidar-input {:?} map {:?} lidar-desc {:?} backward {:?}",
            t_pts,
            t_lin - t_pts,
            t_map - t_lin,
            t_pc - t_map,
            t_bwd - t_pc
        );
    }
}
