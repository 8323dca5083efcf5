//! The circle loss against the reference's values: the `fixtures/circle_loss_*` pair and the
//! batch-2 gradient check of `model_parity/gradcheck.*`.

use crate::util::{read_le, safetensor, shared};
use burn::prelude::*;
use opal::net::loss::CircleLossConfig;

fn tensor(v: Vec<f32>, rows: usize, device: &Device) -> Tensor<2> {
    let cols = v.len() / rows;
    Tensor::<2>::from_data(TensorData::new(v, [rows, cols]), device)
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

#[test]
fn circle_loss_matches_the_reference_fixture() {
    let dir = shared("opal-reference/fixtures");
    let device = Device::flex();
    let osm = tensor(read_le(&dir.join("circle_loss_osm_desc.bin"), f32::from_le_bytes), 6, &device);
    let pc = tensor(read_le(&dir.join("circle_loss_pc_desc.bin"), f32::from_le_bytes), 6, &device);
    let fixture = crate::util::json(&dir.join("fixtures.json"));
    let (m, gamma) = (fixture["circle_loss"]["m"].as_f64().unwrap(), fixture["circle_loss"]["gamma"].as_f64().unwrap());
    let cfg = CircleLossConfig::new();
    assert_eq!((cfg.m, cfg.gamma), (m, gamma), "the fixture's margin and scale are the defaults");
    let loss: f32 = cfg.forward(osm, pc).into_scalar();
    let want = fixture["circle_loss"]["value_float32_inputs"].as_f64().unwrap();
    eprintln!("circle loss {loss} (reference {want})");
    assert!(((loss as f64 - want) / want).abs() < 1e-5, "{loss}");
}

#[test]
fn circle_loss_of_the_gradient_check_batch() {
    let file = shared("opal-reference/model_parity/gradcheck.safetensors");
    let device = Device::flex();
    let osm = tensor(f32s(&safetensor(&file, "desc.osm").2), 2, &device);
    let pc = tensor(f32s(&safetensor(&file, "desc.pc").2), 2, &device);
    let cfg = CircleLossConfig::new();
    let s = f32s(&safetensor(&file, "similarity").2);
    let ours: Vec<f32> = cfg.similarity(osm.clone(), pc.clone()).into_data().try_to_vec::<f32>().unwrap();
    for (a, b) in ours.iter().zip(&s) {
        assert!((a - b).abs() < 1e-6, "similarity {ours:?} vs {s:?}");
    }
    let loss: f32 = cfg.forward(osm, pc).into_scalar();
    let want = crate::util::json(&shared("opal-reference/model_parity/gradcheck.json"))["loss"].as_f64().unwrap();
    assert!(((loss as f64 - want) / want).abs() < 1e-5, "{loss}");
}

#[test]
fn circle_loss_gradient_agrees_with_finite_differences() {
    let dir = shared("opal-reference/fixtures");
    let osm = read_le(&dir.join("circle_loss_osm_desc.bin"), f32::from_le_bytes);
    let pc = read_le(&dir.join("circle_loss_pc_desc.bin"), f32::from_le_bytes);
    let device = Device::flex().autodiff();
    for detach in [false, true] {
        let cfg = CircleLossConfig::new().with_detach_alpha(detach);
        let x = tensor(osm.clone(), 6, &device).require_grad();
        let loss = cfg.forward(x.clone(), tensor(pc.clone(), 6, &device));
        let grads = loss.backward();
        let g: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec::<f32>().unwrap();
        // central differences of the (non-detached) loss in float64 on the CPU side
        let plain = Device::flex();
        let eval = |v: &[f32]| -> f64 {
            let l: f32 = CircleLossConfig::new()
                .forward(tensor(v.to_vec(), 6, &plain), tensor(pc.clone(), 6, &plain))
                .into_scalar();
            l as f64
        };
        let mut worst = 0.0f64;
        for k in [0, 17, 35, 50, 95] {
            let (mut a, mut b) = (osm.clone(), osm.clone());
            a[k] += 1e-2;
            b[k] -= 1e-2;
            let fd = (eval(&a) - eval(&b)) / 2e-2;
            worst = worst.max((fd - g[k] as f64).abs());
        }
        if detach {
            assert!(worst > 1e-3, "detaching alpha must change the gradient");
        } else {
            assert!(worst < 2e-2, "gradient differs from finite differences by {worst}");
        }
    }
}
