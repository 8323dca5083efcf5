//! Host-side tensor building for the network (no gradients): the polar [`Grid`] it sees, the
//! points of a batch of scans grouped into voxels ([`Points`]), the polar resampling of tiles
//! ([`PolarResampler`]) and both visibility channels.

use crate::consts::{POLAR_RINGS, POLAR_SECTORS, TILE_PX};
use crate::error::{Error, Result};
use crate::map::polar::sample_table;
use crate::shards::ScanRecord;
use burn::prelude::*;

/// One scan as the network takes it: fine polar cells, 8 features, labels and the max range per
/// visibility sector.
pub type Scan<'a> = (&'a [u32], &'a [[f32; 8]], &'a [u8], &'a [f32]);

/// The network's view of scans: (cells, features, labels, max ranges) per scan.
pub fn scan_inputs<'a>(scans: impl IntoIterator<Item = &'a ScanRecord>) -> Vec<Scan<'a>> {
    scans.into_iter().map(|s| (&s.cells[..], &s.features[..], &s.labels[..], &s.vis_max_range[..])).collect()
}

/// The polar grid the network sees: the reference grid (480 rings x 360 sectors, shared by the
/// LiDAR cells and the map sampler) or a coarser one whose rings and sectors divide it. A coarse
/// cell pools the LiDAR points of its `f_r x f_s` fine cells, and samples the map and both
/// visibility masks at its first fine cell `(i f_r, j f_s)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grid {
    pub rings: usize,
    pub sectors: usize,
}

impl Grid {
    /// The reference grid.
    pub const REFERENCE: Grid = Grid { rings: POLAR_RINGS, sectors: POLAR_SECTORS };

    /// A grid of `rings x sectors`, which must divide 480 x 360.
    pub fn new(rings: usize, sectors: usize) -> Result<Grid> {
        if rings == 0 || sectors == 0 || !POLAR_RINGS.is_multiple_of(rings) || !POLAR_SECTORS.is_multiple_of(sectors) {
            return Err(Error::Config(format!(
                "a grid of {rings} x {sectors} does not divide the reference 480 x 360 grid"
            )));
        }
        Ok(Grid { rings, sectors })
    }

    pub fn cells(&self) -> usize {
        self.rings * self.sectors
    }

    /// Fine cells per coarse cell along (rings, sectors).
    pub fn pool(&self) -> [usize; 2] {
        [POLAR_RINGS / self.rings, POLAR_SECTORS / self.sectors]
    }

    /// The coarse cell of a fine cell `ρ * 360 + φ`.
    pub fn cell_of(&self, fine: u32) -> usize {
        let [fr, fs] = self.pool();
        let (r, s) = (fine as usize / POLAR_SECTORS, fine as usize % POLAR_SECTORS);
        (r / fr) * self.sectors + s / fs
    }
}

/// The polar resampling of 200 x 200 tiles to the grid by the precomputed 4-tap bilinear table
/// (`polar::sample_table`), each coarse cell at its first fine cell.
pub struct PolarResampler {
    /// Flat pixel index of each cell's 4 taps (-1: outside the tile).
    taps: Vec<[i32; 4]>,
    weights: Vec<[f32; 4]>,
    grid: Grid,
    device: Device,
}

impl PolarResampler {
    /// The grid it samples.
    pub fn grid(&self) -> Grid {
        self.grid
    }

    /// The device of its tensors.
    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn new(grid: Grid, device: &Device) -> PolarResampler {
        let t = sample_table();
        let [fr, fs] = grid.pool();
        let fine = |c: usize| (c / grid.sectors) * fr * POLAR_SECTORS + (c % grid.sectors) * fs;
        PolarResampler {
            taps: (0..grid.cells()).map(|c| t.taps[fine(c)]).collect(),
            weights: (0..grid.cells()).map(|c| t.weights[fine(c)]).collect(),
            grid,
            device: device.clone(),
        }
    }

    /// `[B, classes, cells]`: for each raster, the summed sampling weight of each cell's taps
    /// that fall on a pixel of each class in raster channel `channel`.
    ///
    /// # Panics
    /// If a pixel's class is not below `classes` (the shards' readers check the rasters).
    pub fn class_weights(&self, rasters: &[impl AsRef<[u8]>], channel: usize, classes: usize) -> Tensor<3> {
        let cells = self.grid.cells();
        let mut a = vec![0f32; rasters.len() * classes * cells];
        for (r, a) in rasters.iter().zip(a.chunks_exact_mut(classes * cells)) {
            let plane = &r.as_ref()[channel * TILE_PX * TILE_PX..][..TILE_PX * TILE_PX];
            for (cell, (taps, weights)) in self.taps.iter().zip(&self.weights).enumerate() {
                for (&k, &w) in taps.iter().zip(weights) {
                    if k >= 0 {
                        let class = plane[k as usize] as usize;
                        assert!(class < classes, "class {class} of raster channel {channel} has no embedding row");
                        a[class * cells + cell] += w;
                    }
                }
            }
        }
        Tensor::from_data(TensorData::new(a, [rasters.len(), classes, cells]), &self.device)
    }
}

/// The building visibility channel `[B, 1, rings, sectors]` of tiles: 1 where the ring is
/// before the first invisible one of its angle column (`vis_first_ring`), else 0.
pub fn map_visibility(first_rings: &[[u16; POLAR_SECTORS]], grid: Grid, device: &Device) -> Tensor<4> {
    let [fr, fs] = grid.pool();
    let vis: Vec<f32> = first_rings
        .iter()
        .flat_map(|f| {
            (0..grid.rings)
                .flat_map(move |i| (0..grid.sectors).map(move |j| if i * fr < f[j * fs] as usize { 1.0 } else { 0.0 }))
        })
        .collect();
    Tensor::from_data(TensorData::new(vis, [first_rings.len(), 1, grid.rings, grid.sectors]), device)
}

/// One scan's points: polar cells (`ρ * 360 + φ`), 8 features and labels.
pub type ScanPoints<'a> = (&'a [u32], &'a [[f32; 8]], &'a [u8]);

/// The points of a batch of scans, grouped into voxels (host side, no gradients).
pub struct Points {
    /// `[N, 8]` geometric features.
    pub features: Tensor<2>,
    /// `[N, 1]` training classes.
    pub labels: Tensor<2, Int>,
    /// Voxel of each point (index into `voxels`).
    pub voxel_of_point: Vec<usize>,
    /// Occupied voxels sorted by (scan, ρ, φ): `b * cells + cell` of the grid.
    pub voxels: Vec<usize>,
    pub batch: usize,
    pub grid: Grid,
    /// Points dropped by the per-voxel cap.
    pub capped: usize,
}

impl Points {
    /// From per-scan fine polar cells (`ρ * 360 + φ`), 8 features and labels, in any point
    /// order, grouped into the cells of `grid`. A voxel keeps at most `cap` points, drawn at
    /// random (seeded by `seed`) when it has more, as the reference's `max_pt_per_encode`.
    ///
    /// With `per_scan`, a scan keeps at most that many points, drawn at random first.
    pub fn new(
        scans: &[ScanPoints],
        grid: Grid,
        cap: usize,
        per_scan: Option<usize>,
        seed: u64,
        device: &Device,
    ) -> Points {
        let mut keys: Vec<usize> = Vec::new();
        let mut keep = Vec::new();
        let mut rng = crate::util::rng::Rng::new(seed);
        for (b, (cells, _, _)) in scans.iter().enumerate() {
            keys.extend(cells.iter().map(|&c| b * grid.cells() + grid.cell_of(c)));
            match per_scan {
                Some(m) if m > 0 && cells.len() > m => {
                    let mut idx: Vec<u32> = (0..cells.len() as u32).collect();
                    for k in 0..m {
                        let j = k + rng.below((idx.len() - k) as u64) as usize;
                        idx.swap(k, j);
                    }
                    let mut mask = vec![false; cells.len()];
                    for &i in &idx[..m] {
                        mask[i as usize] = true;
                    }
                    keep.extend(mask);
                }
                _ => keep.extend(std::iter::repeat_n(true, cells.len())),
            }
        }
        let mut order: Vec<u32> = (0..keys.len() as u32).filter(|&i| keep[i as usize]).collect();
        order.sort_by_key(|&i| keys[i as usize]);
        // the points kept: all of a voxel's, or `cap` of them at random
        let mut capped = 0;
        let mut start = 0;
        while start < order.len() {
            let key = keys[order[start] as usize];
            let end = start + order[start..].iter().take_while(|&&i| keys[i as usize] == key).count();
            if end - start > cap {
                let group = &mut order[start..end];
                for k in 0..cap {
                    let j = k + rng.below((group.len() - k) as u64) as usize;
                    group.swap(k, j);
                }
                for &i in &group[cap..] {
                    keep[i as usize] = false;
                }
                capped += end - start - cap;
            }
            start = end;
        }
        let mut voxels: Vec<usize> = keys.iter().zip(&keep).filter(|(_, &k)| k).map(|(&v, _)| v).collect();
        voxels.sort_unstable();
        voxels.dedup();
        let (mut feats, mut labels, mut index) = (Vec::new(), Vec::new(), Vec::new());
        let mut i = 0;
        for (_, f, l) in scans {
            for (p, q) in f.iter().zip(l.iter()) {
                if keep[i] {
                    feats.extend_from_slice(p);
                    labels.push(*q as i64);
                    index.push(voxels.binary_search(&keys[i]).expect("voxel"));
                }
                i += 1;
            }
        }
        let n = labels.len();
        Points {
            features: Tensor::from_data(TensorData::new(feats, [n, 8]), device),
            labels: Tensor::from_data(TensorData::new(labels, [n, 1]), device),
            voxel_of_point: index,
            voxels,
            batch: scans.len(),
            grid,
            capped,
        }
    }
}

/// The LiDAR visibility channel `[B, 1, rings, sectors]` of scans from their max range per
/// 2π/360 sector (`vis_max_range`): 1/50 where `linspace(3, 50, 480)[ring] <= max range` (float64)
/// at the cell's first fine ring and sector, else 0 (the reference's `mask / 50`).
pub fn lidar_visibility(max_ranges: &[&[f32]], grid: Grid, device: &Device) -> Tensor<4> {
    let rings = crate::scan::lidar::vis_rings();
    let [fr, fs] = grid.pool();
    let vis: Vec<f32> = max_ranges
        .iter()
        .flat_map(|m| {
            let rings = &rings;
            (0..grid.rings).flat_map(move |i| {
                (0..grid.sectors).map(move |j| if rings[i * fr] <= m[j * fs] as f64 { 1.0 / 50.0 } else { 0.0 })
            })
        })
        .collect();
    Tensor::from_data(TensorData::new(vis, [max_ranges.len(), 1, grid.rings, grid.sectors]), device)
}
