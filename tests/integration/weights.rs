//! Loading the reference weights from the sharded safetensors by state-dict name.

use crate::util::shared;
use opal::net::weights::read_sharded;

#[test]
fn reference_weights_load_by_state_dict_name() {
    let w = read_sharded(&shared("opal-reference/model_parity")).unwrap();
    assert_eq!(w.len(), 221);
    // every used key of the reference's state dict is there with its shape; no dead key is
    let tsv = std::fs::read_to_string(shared("opal-reference/model/state_dict_keys.tsv")).unwrap();
    let (mut used, mut params) = (0, 0usize);
    for line in tsv.lines().skip(1) {
        let f: Vec<&str> = line.split('\t').collect();
        let (key, shape, used_in_forward) = (f[0], f[1], f[3] == "1");
        match w.get(key) {
            Some(t) => {
                assert!(used_in_forward, "{key} is dead but was shipped");
                // "scalar" is a 0-d tensor (BatchNorm's num_batches_tracked)
                let want: Vec<usize> =
                    if shape == "scalar" { vec![] } else { shape.split('x').map(|s| s.parse().unwrap()).collect() };
                assert_eq!(t.shape, want, "{key}");
                used += 1;
                if f[2] == "param" {
                    params += t.shape.iter().product::<usize>();
                }
            }
            None => assert!(!used_in_forward, "{key} is used but missing"),
        }
    }
    assert_eq!(used, 221);
    assert_eq!(params, 18_424_412, "the 18.42 M used parameters");
    let emb = &w["map_encoder.map_encoder.embeddings.areas.weight"];
    assert_eq!((emb.dtype.as_str(), emb.shape.as_slice()), ("F32", &[8, 16][..]));
    assert!(emb.f32s().unwrap().iter().all(|v| v.is_finite()));
}

#[test]
fn a_missing_or_mistyped_reference_tensor_is_an_error_naming_its_key() {
    use burn::prelude::Device;
    use opal::net::model::Opal;
    let w = read_sharded(&shared("opal-reference/model_parity")).unwrap();
    let device = Device::flex();
    let key = "map_encoder.BEV_model.boaq.fc.weight";
    let mut missing = w.clone();
    missing.remove(key);
    let e = Opal::from_reference(&missing, &device).unwrap_err().to_string();
    assert!(e.contains(key) && e.contains("missing"), "{e}");
    let mut mistyped = w.clone();
    mistyped.get_mut(key).unwrap().dtype = "F16".into();
    let e = Opal::from_reference(&mistyped, &device).unwrap_err().to_string();
    assert!(e.contains(key) && e.contains("F16"), "{e}");
    assert!(Opal::from_reference(&w, &device).is_ok());
}
