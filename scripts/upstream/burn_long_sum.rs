//! The reproducer of docs/upstream/burn-wgpu-long-reductions.md: Burn's own `sum_dim` over a
//! long axis on the default wgpu adapter, contiguous (along the rows of `[4, n]`) and strided
//! (along the columns of `[n, 4]`, as a broadcast bias's gradient reduces), nothing of this
//! project's but the crate versions it builds with (burn 0.22.1). Exits 1 when a sum is wrong.
//!
//! `cargo run --profile ci --features wgpu --example burn-long-sum`

use burn::prelude::*;

fn main() {
    let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    let mut wrong = 0;
    let mut report = |what: &str, n: usize, sums: Vec<f32>| {
        // sums of ones up to 2^24 are exact in float32
        let ok = sums.iter().all(|&s| s == n as f32);
        println!("{what} of {n} ones: {} ({})", sums[0], if ok { "right" } else { "WRONG" });
        wrong += usize::from(!ok);
    };
    for n in [(1usize << 18) - 1, 1 << 18, (1 << 18) + 1, 345_600, 1 << 20] {
        let sums = Tensor::<2>::ones([4, n], &device).sum_dim(1).into_data().try_to_vec().unwrap();
        report("contiguous sum", n, sums);
    }
    for n in [16_384, 32_768, 65_535, 65_536, 100_000] {
        let sums = Tensor::<2>::ones([n, 4], &device).sum_dim(0).into_data().try_to_vec().unwrap();
        report("strided sum", n, sums);
    }
    std::process::exit(i32::from(wrong > 0));
}
