//! The network against the reference's activations, loss and gradients (`model_parity/`).
//!
//! Tolerances: the reference was also run in float64, and its float32 fixtures differ from that
//! by the amounts in `parity_summary.json` (`model_parity/README.md` §5). A float32 port with
//! another summation order is held to the README's thresholds, which sit about 10x above those
//! discrepancies: [`PC_TOL`] and [`OSM_TOL`] for stage outputs, [`PC_DESC_MAX_ABS`] /
//! [`OSM_DESC_MAX_ABS`] and [`DESC_COSINE`] for descriptors, and for the gradient norms
//! [`GRAD_MARGIN`] times the reference's own float32-vs-float64 gradient difference.

use crate::util::{safetensor, shared};
use burn::prelude::*;
use opal::net::batch::{Grid, PolarResampler};
use opal::net::model::{map_bev_input, MapEmbedding};

/// Stage outputs of the LiDAR branch (BEV input .. down4, ARF): rel-L2 and max abs / max |ref|.
/// The reference's own float32 error there is at most 1.5e-6 rel-L2 (`parity_summary.json`).
const PC_TOL: f64 = 1e-4;
/// The same for the map branch, about 20x less exact (float32 polar sampling amplified by the
/// input BatchNorm): its own float32 error is up to 2.5e-5 rel-L2.
const OSM_TOL: f64 = 3e-4;
/// The point features are computed exactly as the reference does (float64, cast once).
const POINT_INPUT_TOL: f64 = 1e-6;
/// Descriptor max abs difference: the reference's own float32 error is 3.6e-8 (pc) and 7.1e-7
/// (osm).
const PC_DESC_MAX_ABS: f64 = 1e-5;
const OSM_DESC_MAX_ABS: f64 = 3e-5;
/// `1 - cos` of the angle between our descriptor and the reference's (rel-L2 about 1.4e-4).
const DESC_COSINE: f64 = 1e-8;
/// Gradient norms: at most this many times the reference's own float32-vs-float64 gradient
/// difference of the same parameter (`gradcheck.json`: `grad_rel_l2_diff_f32_vs_f64`, 5e-6 for
/// the ARF to 6e-3 for the map `inc`; max-pooling near-ties make the early layers' gradients
/// rough at float32 rounding, README §5). The loss itself is held to 1e-5 relative.
const GRAD_MARGIN: f64 = 10.0;
const LOSS_TOL: f64 = 1e-5;

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

fn f64s(bytes: &[u8]) -> Vec<f64> {
    bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
}

/// Per-channel mean and population std of a `[C, plane]` tensor against the reference's
/// `{name}.channel_mean` / `.channel_std`, each within `tol` of max(std, |mean|) of its channel.
fn check_channel_stats(values: &[f32], plane: usize, acts: &std::path::Path, name: &str, tol: f64) {
    let mean = f64s(&safetensor(acts, &format!("{name}.channel_mean")).2);
    let std = f64s(&safetensor(acts, &format!("{name}.channel_std")).2);
    assert_eq!(values.len(), mean.len() * plane, "{name}: size");
    for c in 0..mean.len() {
        let v = &values[c * plane..(c + 1) * plane];
        let m = v.iter().map(|&x| x as f64).sum::<f64>() / plane as f64;
        let s = (v.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / plane as f64).sqrt();
        let scale = std[c].max(mean[c].abs()).max(1e-6);
        assert!((m - mean[c]).abs() <= tol * scale, "{name} channel {c} mean {m} vs {}", mean[c]);
        assert!((s - std[c]).abs() <= tol * scale, "{name} channel {c} std {s} vs {}", std[c]);
    }
}

/// (relative L2 difference, max abs difference, max |reference|).
fn compare(ours: &[f32], want: &[f32]) -> (f64, f64, f64) {
    let (mut num, mut den, mut max, mut peak) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (&a, &b) in ours.iter().zip(want) {
        let d = (a - b) as f64;
        num += d * d;
        den += (b as f64) * (b as f64);
        max = max.max(d.abs());
        peak = peak.max((b as f64).abs());
    }
    ((num / den.max(1e-30)).sqrt(), max, peak)
}

/// A real KITTI 00 scan with its labels, pre-processed: the result, its fine polar cells and its
/// float32 features (as the shards store them).
fn real_scan(frame: &str) -> (opal::scan::lidar::Processed, Vec<u32>, Vec<[f32; 8]>) {
    let scan = shared(&format!("real/kitti_odometry/seq00/velodyne/{frame}.bin"));
    let label = shared(&format!("real/kitti_odometry/seq00/labels/{frame}.label"));
    let pts = opal::scan::lidar::read_bin(&scan).unwrap();
    let raw = opal::scan::lidar::read_labels(&label, pts.len()).unwrap();
    let p = opal::scan::lidar::process(&pts, Some((&raw, &label)), Default::default()).unwrap();
    let cells = p.grid.iter().map(|g| (g[0] * 360 + g[1]) as u32).collect();
    let feats = p.features.clone();
    (p, cells, feats)
}

/// The visibility channel of a pre-processed scan on the reference grid.
fn vis(p: &opal::scan::lidar::Processed, device: &Device) -> Tensor<4> {
    opal::net::batch::lidar_visibility(&[&p.vis_max_range[..]], Grid::REFERENCE, device)
}

#[test]
fn map_bev_input_matches_the_reference_activations() {
    let dir = shared("opal-reference/model_parity");
    let w = opal::net::weights::read_sharded(&dir).unwrap();
    let device = Device::flex();
    let emb = MapEmbedding::from_reference(&w, &device).unwrap();
    let (_, shape, tile) = safetensor(&dir.join("inputs.safetensors"), "tile_kitti00_testdb_0000");
    assert_eq!(shape, vec![3, 200, 200]);
    let first = opal::map::polar::first_invisible_ring(&tile);
    let x = map_bev_input(&emb, &PolarResampler::new(Grid::REFERENCE, &device), &[tile], Some(&[first]));
    assert_eq!(x.dims(), [1, 49, 480, 360]);
    let ours: Vec<f32> = x.into_data().try_to_vec::<f32>().unwrap();
    let plane = 480 * 360;
    // channels 0 (areas), 16 (ways), 32 (nodes) and 48 (visibility) in full
    let (_, _, want) = safetensor(&dir.join("activations_extra.safetensors"), "osm.bev_input.channels_0_16_32_48");
    let want = f32s(&want);
    for (k, c) in [0usize, 16, 32, 48].iter().enumerate() {
        let (rel, max, peak) = compare(&ours[c * plane..(c + 1) * plane], &want[k * plane..(k + 1) * plane]);
        eprintln!("osm bev_input channel {c}: rel-L2 {rel:.2e}, max abs {max:.2e} (max |ref| {peak:.2})");
        if *c == 48 {
            assert_eq!(max, 0.0, "the visibility channel is exact");
        } else {
            assert!(rel <= OSM_TOL && max <= OSM_TOL * peak, "channel {c}");
        }
    }
    // per-channel mean and (population) std of all 49 channels
    check_channel_stats(&ours, plane, &dir.join("activations.safetensors"), "osm.bev_input", OSM_TOL);
}

#[test]
fn lidar_bev_input_matches_the_reference_activations() {
    use opal::net::batch::Points;
    use opal::net::model::LidarInput;
    let dir = shared("opal-reference/model_parity");
    let w = opal::net::weights::read_sharded(&dir).unwrap();
    let device = Device::flex();
    let net = LidarInput::from_reference(&w, &device).unwrap();
    let (p, cells, feats) = real_scan("000000");
    let points = Points::new(&[(&cells, &feats, &p.labels)], Grid::REFERENCE, 256, None, 0, &device);
    let acts = dir.join("activations.safetensors");
    let check = |name: &str, ours: Vec<f32>, tol: f64| {
        let want = f32s(&safetensor(&acts, name).2);
        assert_eq!(ours.len(), want.len(), "{name}: size");
        let (rel, max, peak) = compare(&ours, &want);
        eprintln!("{name}: rel-L2 {rel:.2e}, max abs {max:.2e} (max |ref| {peak:.2})");
        assert!(rel <= tol && max <= tol * peak, "{name}");
    };
    let input: Vec<f32> = net.point_input(&points).narrow(0, 0, 1024).into_data().try_to_vec().unwrap();
    check("pc.point_input.first1024", input, POINT_INPUT_TOL);
    let mlp = net.pointnet.forward(net.point_input(&points));
    check("pc.point_mlp_output.first1024", mlp.narrow(0, 0, 1024).into_data().try_to_vec().unwrap(), PC_TOL);
    // the occupied cells in the reference's (lexicographic) order
    let (_, shape, occ) = safetensor(&acts, "pc.bev_input.occupied_rho_phi");
    let occ: Vec<usize> = occ
        .chunks_exact(8)
        .map(|c| {
            let (r, f) =
                (i32::from_le_bytes(c[..4].try_into().unwrap()), i32::from_le_bytes(c[4..].try_into().unwrap()));
            (r * 360 + f) as usize
        })
        .collect();
    assert_eq!(shape, vec![25057, 2]);
    assert_eq!(points.voxels, occ, "occupied cells");
    let pooled = opal::net::ops::voxel_max::voxel_max(
        net.pointnet.forward(net.point_input(&points)),
        &points.voxel_of_point,
        points.voxels.len(),
    );
    check("pc.voxel_pooled.first1024", pooled.narrow(0, 0, 1024).into_data().try_to_vec().unwrap(), PC_TOL);
    check("pc.bev_input.occupied_values", net.voxel_features(&points).into_data().try_to_vec().unwrap(), PC_TOL);
    // the dense BEV input's per-channel statistics
    let bev: Vec<f32> = net.forward(&points, Some(vis(&p, &device))).into_data().try_to_vec().unwrap();
    let plane = 480 * 360;
    assert_eq!(bev.len(), 33 * plane);
    check_channel_stats(&bev, plane, &acts, "pc.bev_input", PC_TOL);
}

/// The LiDAR and map BEV inputs of sample (a) (scan 0, tile kitti00_testdb_0000).
fn bev_inputs(
    w: &std::collections::BTreeMap<String, opal::net::weights::RawTensor>,
    device: &Device,
) -> (Tensor<4>, Tensor<4>) {
    use opal::net::batch::Points;
    use opal::net::model::LidarInput;
    let (p, cells, feats) = real_scan("000000");
    let points = Points::new(&[(&cells, &feats, &p.labels)], Grid::REFERENCE, 256, None, 0, device);
    let pc = LidarInput::from_reference(w, device).unwrap().forward(&points, Some(vis(&p, device)));
    let dir = shared("opal-reference/model_parity");
    let (_, _, tile) = safetensor(&dir.join("inputs.safetensors"), "tile_kitti00_testdb_0000");
    let first = opal::map::polar::first_invisible_ring(&tile);
    let emb = MapEmbedding::from_reference(w, device).unwrap();
    let osm = map_bev_input(&emb, &PolarResampler::new(Grid::REFERENCE, device), &[tile], Some(&[first]));
    (pc, osm)
}

#[test]
fn bev_encoders_match_the_reference_stage_by_stage() {
    use opal::net::model::BevEncoder;
    let dir = shared("opal-reference/model_parity");
    let w = opal::net::weights::read_sharded(&dir).unwrap();
    let device = Device::flex();
    let (pc, osm) = bev_inputs(&w, &device);
    let acts = dir.join("activations.safetensors");
    let extra = dir.join("activations_extra.safetensors");
    for (branch, key, input, tol) in [("pc", "pc_encoder", pc, PC_TOL), ("osm", "map_encoder", osm, OSM_TOL)] {
        let enc = BevEncoder::from_reference(&w, key, &device).unwrap();
        let stages = enc.stages(input);
        for (s, name) in ["inc", "down1", "down2", "down3", "down4"].iter().enumerate() {
            let t = &stages[s];
            let [_, c, h, wd] = t.dims();
            let v: Vec<f32> = t.clone().into_data().try_to_vec().unwrap();
            let plane = h * wd;
            let mean = f64s(&safetensor(&acts, &format!("{branch}.{name}.channel_mean")).2);
            let std = f64s(&safetensor(&acts, &format!("{branch}.{name}.channel_std")).2);
            assert_eq!(mean.len(), c);
            let scale = std.iter().cloned().fold(0.0, f64::max).max(1e-6);
            let mut worst = 0.0f64;
            for k in 0..c {
                let x = &v[k * plane..(k + 1) * plane];
                let m = x.iter().map(|&a| a as f64).sum::<f64>() / plane as f64;
                let sd = (x.iter().map(|&a| (a as f64 - m).powi(2)).sum::<f64>() / plane as f64).sqrt();
                worst = worst.max((m - mean[k]).abs().max((sd - std[k]).abs()) / scale);
            }
            eprintln!(
                "{branch}.{name} [{c}, {h}, {wd}]: worst channel mean/std deviation {worst:.2e} of the largest std"
            );
            assert!(worst <= tol, "{branch}.{name}");
        }
        let (file, full) = (&acts, format!("{branch}.down4"));
        let want = f32s(&safetensor(file, &full).2);
        let (rel, max, peak) = compare(&stages[4].clone().into_data().try_to_vec::<f32>().unwrap(), &want);
        eprintln!("{full}: rel-L2 {rel:.2e}, max abs {max:.2e} (max |ref| {peak:.2})");
        assert!(rel <= tol && max <= tol * peak, "{full}");
        let want = f32s(&safetensor(&extra, &format!("{branch}.down3")).2);
        let (rel, _, _) = compare(&stages[3].clone().into_data().try_to_vec::<f32>().unwrap(), &want);
        assert!(rel <= tol, "{branch}.down3: rel-L2 {rel}");
    }
}

#[test]
fn position_embedding_matches_the_fixture() {
    let want =
        crate::util::read_le(&shared("opal-reference/fixtures/boq_position_embedding_30x512.bin"), f32::from_le_bytes);
    let ours = opal::net::model::sine_position_embedding(30, 512);
    let worst = ours.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-6, "{worst}");
}

#[test]
fn descriptors_of_both_branches_match_the_reference() {
    descriptors_match_the_reference(&Device::flex());
}

/// Both branches of the reference's weights on the stored real inputs, on `device`, against the
/// reference's activations (also run on Burn's generic layers and on wgpu).
pub(crate) fn descriptors_match_the_reference(device: &Device) {
    use opal::net::model::{Arf, BevEncoder};
    let dir = shared("opal-reference/model_parity");
    let w = opal::net::weights::read_sharded(&dir).unwrap();
    let (pc, osm) = bev_inputs(&w, device);
    let acts = dir.join("activations.safetensors");
    for (branch, key, input, tol) in
        [("pc", "pc_encoder", pc, PC_DESC_MAX_ABS), ("osm", "map_encoder", osm, OSM_DESC_MAX_ABS)]
    {
        let x5 = BevEncoder::from_reference(&w, key, device).unwrap().stages(input).pop().unwrap();
        let d = opal::net::model::l2_normalise(Arf::from_reference(&w, key, device).unwrap().forward(x5));
        let ours: Vec<f32> = d.into_data().try_to_vec().unwrap();
        let want = f32s(&safetensor(&acts, &format!("{branch}.desc")).2);
        assert_eq!(ours.len(), 2048);
        let max = ours.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max) as f64;
        // normalised again in float64: a float32 unit vector's norm is 1 only to about 1e-7
        let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum::<f64>();
        let cos = dot(&ours, &want) / (dot(&ours, &ours) * dot(&want, &want)).sqrt();
        eprintln!("{branch} descriptor: max abs {max:.2e}, cosine 1 - {:.2e}", 1.0 - cos);
        assert!(max <= tol, "{branch}: max abs {max}");
        assert!(cos >= 1.0 - DESC_COSINE, "{branch}: cosine {cos}");
    }
}

#[test]
fn gradient_check_batch_matches_the_reference_loss_and_gradient_norms() {
    gradient_check(&Device::flex());
}

/// The reference's gradient-check batch on `device`: its loss and gradient norms.
pub(crate) fn gradient_check(device: &Device) {
    // the reference ran model.eval(): running statistics in every BatchNorm
    let (model, loss) = reference_batch_loss(&device.clone().autodiff(), false);
    let dir = shared("opal-reference/model_parity");
    let value: f32 = loss.clone().into_scalar();
    let g = crate::util::json(&dir.join("gradcheck.json"));
    let want = g["loss"].as_f64().unwrap();
    eprintln!("gradient-check loss {value} (reference {want})");
    assert!(((value as f64 - want) / want).abs() <= LOSS_TOL, "loss {value}");
    let grads = loss.backward();
    let norm = |t: Tensor<4>| -> f64 {
        let v: Vec<f32> = t.into_data().try_to_vec().unwrap();
        v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt()
    };
    let n2 = |p: &burn::module::Param<Tensor<2>>| norm(p.val().grad(&grads).expect("gradient").unsqueeze());
    let n3 = |p: &burn::module::Param<Tensor<3>>| norm(p.val().grad(&grads).expect("gradient").unsqueeze());
    let n4 = |p: &burn::module::Param<Tensor<4>>| norm(p.val().grad(&grads).expect("gradient"));
    let checks = [
        ("pc_encoder.BEV_model.boaq.boqs.0.pqueries", n3(&model.lidar_head.arf.as_ref().unwrap().queries)),
        ("map_encoder.BEV_model.boaq.boqs.0.pqueries", n3(&model.map_head.arf.as_ref().unwrap().queries)),
        ("pc_encoder.BEV_model.boaq.fc.weight", n2(&model.lidar_head.arf.as_ref().unwrap().fc.weight)),
        ("map_encoder.BEV_model.boaq.fc.weight", n2(&model.map_head.arf.as_ref().unwrap().fc.weight)),
        ("pc_encoder.BEV_model.down4.mpconv.1.conv2.0.weight", n4(&model.lidar_encoder.downs[3].conv2.conv.weight)),
        ("pc_encoder.BEV_model.inc.conv.1.conv1.0.weight", n4(&model.lidar_encoder.inc.conv1.conv.weight)),
        ("pc_encoder.PPmodel.1.weight", n2(&model.lidar.pointnet.fc1.weight)),
        ("pc_encoder.semantic_embedding.weight", n2(&model.lidar.semantic.weight)),
        ("map_encoder.BEV_model.down4.mpconv.1.conv2.0.weight", n4(&model.map_encoder.downs[3].conv2.conv.weight)),
        ("map_encoder.BEV_model.inc.conv.1.conv1.0.weight", n4(&model.map_encoder.inc.conv1.conv.weight)),
        ("map_encoder.map_encoder.embeddings.areas.weight", n2(&model.map.areas.weight)),
    ];
    for (key, ours) in checks {
        let want = g["grad_norm"][key].as_f64().unwrap();
        let tol = GRAD_MARGIN * g["grad_rel_l2_diff_f32_vs_f64"][key].as_f64().unwrap();
        let rel = (ours - want).abs() / want;
        eprintln!("grad norm {key}: {ours:.6} vs {want:.6} (rel {rel:.1e}, tolerance {tol:.1e})");
        assert!(rel <= tol, "{key}: {ours} vs {want}");
    }
}

/// The reference's weights on `device` and their circle loss on the gradient-check batch (two
/// real scans and their tiles), BatchNorm on batch statistics when `bn_training`.
pub(crate) fn reference_batch_loss(device: &Device, bn_training: bool) -> (opal::net::model::Opal, Tensor<1>) {
    let dir = shared("opal-reference/model_parity");
    let w = opal::net::weights::read_sharded(&dir).unwrap();
    let model = opal::net::model::Opal::from_reference(&w, device).unwrap().with_bn_training(bn_training);
    let loss = gradient_check_loss(&model, device);
    (model, loss)
}

/// `model`'s circle loss on the reference's gradient-check batch.
fn gradient_check_loss(model: &opal::net::model::Opal, device: &Device) -> Tensor<1> {
    let dir = shared("opal-reference/model_parity");
    let inputs = dir.join("inputs.safetensors");
    let tiles: Vec<Vec<u8>> =
        ["tile_kitti00_testdb_0000", "tile_kitti00_testdb_4000"].iter().map(|k| safetensor(&inputs, k).2).collect();
    let rings: Vec<[u16; 360]> = tiles.iter().map(|t| opal::map::polar::first_invisible_ring(t)).collect();
    let scans = ["000000", "000001"].map(real_scan);
    let batch: Vec<opal::net::batch::Scan> =
        scans.iter().map(|(p, c, f)| (&c[..], &f[..], &p.labels[..], &p.vis_max_range[..])).collect();
    let osm = model.map_descriptors(&PolarResampler::new(Grid::REFERENCE, device), &tiles, &rings);
    let pc = model.lidar_descriptors(&batch, 0, device);
    opal::net::loss::CircleLossConfig::new().forward(osm, pc)
}

/// Training of the reference configuration on `device`: the reference's weights, BatchNorm on
/// batch statistics, two AdamW steps (weight decay 0.01) on the gradient-check batch, and the
/// loss before, between and after them (8.70, 4.79, 3.53 on flex). A later loss is of weights
/// updated from every gradient of the network, so a wrong gradient anywhere moves it.
///
/// The learning rate is 1e-4, not training's 1e-3: Adam's first update is the sign of each
/// gradient entry times the rate, so entries near 0 whose sign differs in float32 rounding
/// between two correct paths move by the full rate. At 1e-3 on this batch of 2 that alone sets
/// the third loss 1.8e-3 apart (flex against the generic path); at 1e-4, 9e-6.
pub(crate) fn reference_training_losses(device: &Device) -> Vec<f64> {
    use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
    let ad = device.clone().autodiff();
    let (mut model, mut loss) = reference_batch_loss(&ad, true);
    let mut opt: ModuleOptimizer = AdamWConfig::new().with_epsilon(1e-8).with_weight_decay(0.01).init();
    let mut losses = vec![loss.clone().into_scalar::<f32>() as f64];
    for _ in 0..2 {
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = opt.step(1e-4, model, grads);
        loss = gradient_check_loss(&model, &ad);
        losses.push(loss.clone().into_scalar::<f32>() as f64);
    }
    losses
}
