//! Training hyper-parameters ([`TrainConfig`]): defaults, a TOML file over them (unknown keys are
//! an error), validation and the learning-rate schedule.

use crate::error::{Error, Result};
use crate::net::loss::CircleLossConfig;
use crate::net::model::OpalConfig;
use burn::prelude::*;
use std::path::Path;

/// The learning-rate schedule.
#[derive(Config, Debug, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Schedule {
    /// `lr` throughout (what the reference effectively does: its StepLR is never stepped).
    Constant,
    /// Cosine annealing from `lr` to 0 over all steps.
    Cosine,
    /// `lr · step_gamma^⌊epoch / step_size⌋` (PyTorch's StepLR, stepped every epoch).
    Step,
}

/// The validation metric that picks the best checkpoint.
#[derive(Config, Debug, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Selection {
    /// Lowest circle loss on the validation set (the reference's choice).
    Loss,
    /// Highest share of validation scans whose own tile is the top-1 result among the set's tiles.
    Top1,
    /// Highest top-1 recall @5 m of the `val_road_sets`' scans against their road databases
    /// (what the test measures).
    Recall,
}

/// Training hyper-parameters. Read from a TOML file (every key optional; unknown keys are an
/// error), then overridden by command-line flags.
#[derive(Config, Debug, PartialEq)]
pub struct TrainConfig {
    #[config(default = "OpalConfig::new()")]
    pub model: OpalConfig,
    #[config(default = "CircleLossConfig::new()")]
    pub loss: CircleLossConfig,
    /// Sets to train on (default: every `pairs` set but the validation set). A `pairs` set gives
    /// each scan its training tile; an `eval` set (a sequence against a road database) gives each
    /// scan a tile of the database within `positive_radius_m`, drawn anew every epoch.
    #[config(default = "Vec::new()")]
    pub train_sets: Vec<String>,
    /// Road-database positives: the largest distance from the scan of a tile that may be its
    /// positive, m (default: the evaluation's 5 m, so every tile a test counts as a hit may be one).
    #[config(default = 5.0)]
    pub positive_radius_m: f64,
    /// Scans of one drive per neighbourhood of a batch (hard negatives: each other's places a
    /// street away; it must divide `batch_size`); 1 gives the reference's batches of scans drawn
    /// at random.
    #[config(default = 1)]
    pub neighbours: usize,
    /// Distances between the scans of one neighbourhood, m: nearer ones would share a positive's
    /// view (at 1 m spacing they are positives), farther ones are the easy negatives any batch has.
    #[config(default = "[10.0, 50.0]")]
    pub neighbour_range_m: [f64; 2],
    /// Every batch from one set (one town's drive): its negatives are then all places of the same
    /// town, the look-alikes its road database holds, instead of mostly another town's.
    #[config(default = false)]
    pub town_batches: bool,
    /// Batches of look-alikes: at the start of every epoch the network describes every training
    /// scan, and each batch gathers the neighbourhoods whose scans it finds most alike (with
    /// `town_batches`, of one town), none nearer than `neighbour_range_m[0]` to another of its set.
    #[config(default = false)]
    pub mine_batches: bool,
    /// `eval` sets (a validation town's scans against its road database) whose top-1 recall @5 m
    /// is measured after every epoch.
    #[config(default = "Vec::new()")]
    pub val_road_sets: Vec<String>,
    /// A `pairs` set for validation after every epoch (none by default: the reference validated on
    /// its test sequence).
    pub val_set: Option<String>,
    #[config(default = "Selection::Loss")]
    pub select_best_by: Selection,
    #[config(default = 50)]
    pub epochs: usize,
    #[config(default = 16)]
    pub batch_size: usize,
    /// Stop after this many steps in all (for short runs).
    pub max_steps: Option<usize>,
    #[config(default = 1e-3)]
    pub lr: f64,
    /// AdamW weight decay (the reference's effective value is PyTorch's default 0.01).
    #[config(default = 0.01)]
    pub weight_decay: f64,
    #[config(default = "Schedule::Constant")]
    pub schedule: Schedule,
    #[config(default = 10)]
    pub step_size: usize,
    #[config(default = 0.1)]
    pub step_gamma: f64,
    /// Clip the gradients to this global L2 norm (none in the reference).
    pub grad_clip_norm: Option<f64>,
    /// The reference's augmentations (random yaw of the scan, rot90 / flip of the tile).
    #[config(default = true)]
    pub augment: bool,
    /// Drop the last incomplete batch of an epoch (the reference does).
    #[config(default = true)]
    pub drop_last: bool,
    /// Also report the train-set top-1 (own tile first among the training tiles) every epoch.
    #[config(default = false)]
    pub train_top1: bool,
    /// Epoch checkpoints kept (the oldest are removed; `best/` is kept apart). 0 keeps all.
    #[config(default = 3)]
    pub keep_checkpoints: usize,
    /// Initial weights instead of a random initialisation: a run or checkpoint folder of this
    /// project (the same network configuration; a warm start: fresh optimiser, step 0), or a
    /// reference state dict in any format `--reference-weights` reads (the network must have the
    /// reference's architecture).
    pub init_from: Option<std::path::PathBuf>,
    #[config(default = 42)]
    pub seed: u64,
}

/// Merge `over` into `base` (both JSON objects), rejecting keys that `base` does not have.
fn merge(base: &mut serde_json::Value, over: serde_json::Value, at: &str) -> Result<()> {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                let key = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
                match b.get_mut(&k) {
                    Some(slot) if slot.is_object() && v.is_object() => merge(slot, v, &key)?,
                    Some(slot) => *slot = v,
                    None => return Err(Error::Config(format!("unknown key {key:?}"))),
                }
            }
            Ok(())
        }
        (b, o) => {
            *b = o;
            Ok(())
        }
    }
}

impl TrainConfig {
    /// The defaults overridden by a TOML text (`path` names it in errors).
    pub fn from_toml(text: &str, path: &Path) -> Result<TrainConfig> {
        let bad = |msg: String| Error::Invalid { path: path.into(), msg };
        let over: serde_json::Value = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        TrainConfig::new().overridden(over).map_err(|e| e.in_file(path))
    }

    /// This configuration with the values of `over` (a JSON object of the same shape).
    pub fn overridden(&self, over: serde_json::Value) -> Result<TrainConfig> {
        let mut v = serde_json::to_value(self).map_err(|e| Error::Config(e.to_string()))?;
        merge(&mut v, over, "")?;
        let cfg: TrainConfig = serde_json::from_value(v).map_err(|e| Error::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        if self.batch_size < 2 {
            return Err(Error::Config(
                "batch_size must be at least 2 (the other pairs of a batch are the negatives)".into(),
            ));
        }
        if !(self.lr > 0.0 && self.lr <= 1.0) {
            return Err(Error::Config(format!("lr {} is not in (0, 1]", self.lr)));
        }
        if self.epochs == 0 || self.step_size == 0 {
            return Err(Error::Config("epochs and step_size must be positive".into()));
        }
        // NaN fails every comparison: each check is written so that NaN is refused
        if !(self.weight_decay >= 0.0 && self.weight_decay.is_finite()) {
            return Err(Error::Config(format!("weight_decay {} is not a finite value >= 0", self.weight_decay)));
        }
        if !(self.step_gamma > 0.0 && self.step_gamma.is_finite()) {
            return Err(Error::Config(format!("step_gamma {} is not a finite value > 0", self.step_gamma)));
        }
        if let Some(c) = self.grad_clip_norm.filter(|c| !(*c > 0.0 && c.is_finite())) {
            return Err(Error::Config(format!("grad_clip_norm {c} is not a finite norm > 0")));
        }
        if !(self.positive_radius_m > 0.0 && self.positive_radius_m.is_finite()) {
            return Err(Error::Config(format!(
                "positive_radius_m {} is not a finite distance > 0",
                self.positive_radius_m
            )));
        }
        let [near, far] = self.neighbour_range_m;
        let divides = self.neighbours > 0 && self.batch_size.is_multiple_of(self.neighbours);
        if !(divides && near >= 0.0 && far > near && far.is_finite()) {
            return Err(Error::Config(format!(
                "neighbours {} must divide batch_size ({}), and neighbour_range_m [{near}, {far}] be an interval \
                 0 <= near < far",
                self.neighbours, self.batch_size
            )));
        }
        if self.select_best_by == Selection::Recall && self.val_road_sets.is_empty() {
            return Err(Error::Config("select_best_by = \"Recall\" needs val_road_sets".into()));
        }
        Ok(())
    }

    /// The learning rate of a step.
    pub fn lr_at(&self, epoch: usize, step: usize, total_steps: usize) -> f64 {
        match self.schedule {
            Schedule::Constant => self.lr,
            Schedule::Step => self.lr * self.step_gamma.powi((epoch / self.step_size) as i32),
            Schedule::Cosine => {
                let t = step as f64 / total_steps.max(1) as f64;
                0.5 * self.lr * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn toml_overrides_the_defaults_and_rejects_unknown_keys() {
        let p = Path::new("run.toml");
        let cfg = TrainConfig::from_toml(
            "epochs = 3\nbatch_size = 4\nschedule = \"Cosine\"\n[model]\nrings = 120\nsectors = 90\n\
             widths = [16, 32, 64, 128]\nproposals = 15\nheads = 4\n",
            p,
        )
        .unwrap();
        assert_eq!((cfg.epochs, cfg.batch_size, cfg.schedule), (3, 4, Schedule::Cosine));
        assert_eq!(cfg.model.rings, 120);
        assert_eq!(cfg.lr, 1e-3, "unset keys keep their defaults");
        assert_eq!(cfg.model.descriptor(), 512);
        let e = TrainConfig::from_toml("epoch = 3\n", p).unwrap_err().to_string();
        assert!(e.contains("run.toml") && e.contains("unknown key \"epoch\""), "{e}");
        let e = TrainConfig::from_toml("[model]\nrings = 100\n", p).unwrap_err().to_string();
        assert!(e.contains("does not divide"), "{e}");
        let e = TrainConfig::from_toml("[model]\nrings = 240\n", p).unwrap_err().to_string();
        assert!(e.contains("proposals must be 15"), "{e}");
    }

    #[test]
    fn training_options_out_of_range_or_nan_are_refused() {
        let ok = TrainConfig::new().with_model(OpalConfig::small());
        ok.validate().unwrap();
        let cases = [
            (ok.clone().with_weight_decay(f64::NAN), "weight_decay NaN"),
            (ok.clone().with_weight_decay(-0.1), "weight_decay -0.1"),
            (ok.clone().with_weight_decay(f64::INFINITY), "weight_decay inf"),
            (ok.clone().with_grad_clip_norm(Some(f64::NAN)), "grad_clip_norm NaN"),
            (ok.clone().with_grad_clip_norm(Some(0.0)), "grad_clip_norm 0"),
            (ok.clone().with_step_gamma(f64::NAN), "step_gamma NaN"),
            (ok.clone().with_lr(f64::NAN), "lr NaN"),
            (ok.clone().with_positive_radius_m(f64::NAN), "positive_radius_m NaN"),
            (ok.clone().with_neighbours(0), "neighbours 0"),
            (ok.clone().with_neighbours(3), "neighbours 3"),
            (ok.clone().with_neighbour_range_m([50.0, 10.0]), "[50, 10]"),
            (ok.clone().with_select_best_by(Selection::Recall), "needs val_road_sets"),
            // 65 widths: 64 pooling stages, a shift that wraps unchecked
            (ok.clone().with_model(OpalConfig::small().with_widths(vec![16; 65])), "64 pooling stages leave nothing"),
        ];
        for (cfg, want) in cases {
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
        ok.with_weight_decay(0.0).with_grad_clip_norm(Some(1.0)).validate().unwrap();
    }

    #[test]
    fn schedules() {
        let c = TrainConfig::new();
        assert_eq!(c.lr_at(7, 100, 1000), 1e-3);
        let s = TrainConfig::new().with_schedule(Schedule::Step).with_step_size(2);
        assert!((s.lr_at(5, 0, 10) - 1e-5).abs() < 1e-12);
        let cos = TrainConfig::new().with_schedule(Schedule::Cosine);
        assert_eq!(cos.lr_at(0, 0, 10), 1e-3);
        assert!((cos.lr_at(0, 5, 10) - 5e-4).abs() < 1e-12);
        assert!(cos.lr_at(0, 10, 10).abs() < 1e-12);
    }
}
