//! The reproducer of docs/upstream/burn-wgpu-long-reductions.md: Burn's own `sum_dim` over a
//! long axis on the default wgpu adapter, contiguous (along the rows of `[4, n]`) and strided
//! (along the columns of `[n, 4]`, as a broadcast bias's gradient reduces), of ones made on the
//! device (`Tensor::ones`, which Burn's fusion may merge into the sum) and of ones copied from
//! the host (`Tensor::from_data`), nothing of this project's but the crate versions it builds
//! with (burn 0.22.1). Exits 1 when a sum is wrong.
//!
//! `cargo run --profile ci --features wgpu --example burn-long-sum`

use burn::prelude::*;
use burn::tensor::TensorData;

fn main() {
    let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    let mut wrong = 0;
    let sizes = [
        1000,
        16_383,
        16_384,
        32_767,
        49_999,
        65_535,
        65_536,
        100_000,
        131_072,
        200_000,
        262_143,
        262_144,
        262_145,
        1 << 20,
    ];
    for n in sizes {
        for (axis, shape) in [("contiguous", [4, n]), ("strided", [n, 4])] {
            let dim = usize::from(axis == "contiguous");
            let host = TensorData::new(vec![1.0f32; 4 * n], shape);
            let made = [("ones", Tensor::<2>::ones(shape, &device)), ("from host", Tensor::from_data(host, &device))];
            for (source, t) in made {
                let sums: Vec<f32> = t.sum_dim(dim).into_data().try_to_vec().unwrap();
                // sums of ones up to 2^24 are exact in float32
                let ok = sums.iter().all(|&s| s == n as f32);
                println!("{axis} sum of {n} ones ({source}): {} ({})", sums[0], if ok { "right" } else { "WRONG" });
                wrong += usize::from(!ok);
            }
        }
    }
    std::process::exit(i32::from(wrong > 0));
}
