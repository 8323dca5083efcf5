use burn::prelude::*;
fn main() {
    let dir = std::path::Path::new("/tmp/run2/best");
    let shards = opal::shards::ShardSet::open(std::path::Path::new("out/shards")).unwrap();
    let set = shards.set("train-00").unwrap().clone();
    let frames = shards.pair_frames(&set);
    for ad in [false, true] {
        let device = if ad { Device::flex().autodiff() } else { Device::flex() };
        let (_, model) = opal::train::load_model(dir, &device).unwrap();
        let model = if ad { model } else { model.valid() };
        let (t, s) = opal::train::pair_descriptors(&model, &shards, &set, &frames, &device).unwrap();
        let n = t.len();
        for i in 0..n {
            let row: Vec<f32> = (0..n).map(|j| t.row(i).iter().zip(s.row(j)).map(|(a, b)| a * b).sum()).collect();
            eprintln!("ad {ad} tile {i}: {row:?}");
        }
    }
}
