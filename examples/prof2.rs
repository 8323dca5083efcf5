use burn::nn::{BatchNormConfig, LinearConfig};
use burn::prelude::*;
use std::time::Instant;
fn main() {
    for ad in [false, true] {
        let device = if ad { Device::flex().autodiff() } else { Device::flex() };
        let n = 366_000;
        let x = Tensor::<2>::random([n, 64], burn::tensor::Distribution::Normal(0.0, 1.0), &device);
        let bn = BatchNormConfig::new(64).init(&device);
        let lin = LinearConfig::new(64, 64).init(&device);
        for _ in 0..2 {
            let t = Instant::now();
            let y = bn.forward(x.clone());
            let _ = y.sum().into_scalar::<f32>();
            let t1 = t.elapsed();
            let y = lin.forward(x.clone());
            let _ = y.sum().into_scalar::<f32>();
            let t2 = t.elapsed();
            let m = x.clone().mean_dim(0);
            let v = (x.clone() - m.clone()).powi_scalar(2).mean_dim(0);
            let y = (x.clone() - m) / (v + 1e-5).sqrt();
            let _ = y.sum().into_scalar::<f32>();
            let t3 = t.elapsed();
            let r = burn::tensor::activation::relu(x.clone());
            let _ = r.sum().into_scalar::<f32>();
            let t4 = t.elapsed();
            eprintln!("ad {ad}: bn {:?} linear {:?} manual-bn {:?} relu {:?}", t1, t2 - t1, t3 - t2, t4 - t3);
        }
    }
}
