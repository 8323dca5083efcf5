#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use burn::nn::conv::Conv2dConfig;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use std::time::Instant;
fn unfold_conv(x: Tensor<4>, w: Tensor<4>, b: Tensor<1>) -> Tensor<4> {
    let [bs, c, hp, wp] = x.dims();
    let (h, wd) = (hp - 2, wp - 2);
    let [co, _, _, _] = w.dims();
    let mut parts = Vec::new();
    for kh in 0..3 {
        for kw in 0..3 {
            parts.push(x.clone().narrow(2, kh, h).narrow(3, kw, wd).unsqueeze_dim::<5>(2));
        }
    }
    let p = Tensor::cat(parts, 2).reshape([bs, c * 9, h * wd]);
    let wm = w.reshape([1, co, c * 9]);
    (wm.matmul(p) + b.reshape([1, co, 1])).reshape([bs, co, h, wd])
}
fn main() {
    let device = Device::flex().autodiff();
    for (cin, cout, h, w, bs) in [
        (49usize, 32usize, 480usize, 360usize, 2usize),
        (32, 32, 480, 360, 2),
        (256, 512, 60, 45, 2),
        (16, 16, 120, 90, 3),
    ] {
        let x = Tensor::<4>::random([bs, cin, h + 2, w + 2], burn::tensor::Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let conv =
            Conv2dConfig::new([cin, cout], [3, 3]).with_padding(PaddingConfig2d::Explicit(0, 0, 0, 0)).init(&device);
        for _ in 0..2 {
            let t = Instant::now();
            let y = conv.forward(x.clone());
            let l = y.clone().sum();
            let _ = l.clone().into_scalar::<f32>();
            let tf = t.elapsed();
            let g = l.backward();
            let gw = conv.weight.val().grad(&g).unwrap();
            let _ = gw.sum().into_scalar::<f32>();
            let tb = t.elapsed();
            let t2 = Instant::now();
            let y2 = unfold_conv(x.clone(), conv.weight.val(), conv.bias.as_ref().unwrap().val());
            let l2 = y2.clone().sum();
            let _ = l2.clone().into_scalar::<f32>();
            let tf2 = t2.elapsed();
            let g2 = l2.backward();
            let gw2 = conv.weight.val().grad(&g2).unwrap();
            let _ = gw2.clone().sum().into_scalar::<f32>();
            let tb2 = t2.elapsed();
            let d: f32 = (y.clone() - y2.clone()).abs().max().into_scalar();
            eprintln!(
                "{cin}->{cout} {h}x{w} b{bs}: burn fwd {:?} total {:?} | unfold fwd {:?} total {:?} | max diff {d}",
                tf, tb, tf2, tb2
            );
        }
    }
}
