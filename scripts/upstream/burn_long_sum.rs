//! The reproducer of docs/upstream/burn-wgpu-long-reductions.md: Burn's own `sum_dim` over an
//! axis longer than 2^18 on the default wgpu adapter, nothing of this project's but the crate
//! versions it builds with (burn 0.22.1). Exits 1 when a sum is wrong.
//!
//! `cargo run --profile ci --features wgpu --example burn-long-sum`

use burn::prelude::*;

fn main() {
    let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    let mut wrong = 0;
    for n in [(1usize << 18) - 1, 1 << 18, (1 << 18) + 1, 345_600, 1 << 20] {
        let sums: Vec<f32> = Tensor::<2>::ones([4, n], &device).sum_dim(1).into_data().try_to_vec().unwrap();
        let ok = sums.iter().all(|&s| s == n as f32);
        println!("sum of {n} ones along the axis: {} ({})", sums[0], if ok { "right" } else { "WRONG" });
        wrong += usize::from(!ok);
    }
    std::process::exit(i32::from(wrong > 0));
}
