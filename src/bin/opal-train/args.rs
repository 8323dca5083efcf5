//! The command line of `opal-train`: its commands and their arguments.

use clap::{Args, Parser, Subcommand};
use opal::index::format::PART_TILES;
use opal::index::{CANDIDATES, COMPACT_DIMS};
use opal::net::model::Aggregator;
use opal::net::weights::Format;
use opal::shards::Layout;
use opal::train::{Schedule, Selection};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "opal-train", version, about = "Train and evaluate the OPAL network on Parquet shards")]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Train on a shard set: `pairs` sets (each scan with its tile) or `eval` sets (each scan with a
    /// road-database tile near it); circle loss, AdamW, a checkpoint per epoch.
    ///
    /// The configuration is the reference's unless --config (a TOML file, every key optional)
    /// or the flags below change it; flags override the file.
    Train(Box<TrainArgs>),
    /// Evaluate a checkpoint or a baseline on a set: Recall@1/5/10 m of the top-1, top-5 and
    /// top-1 % results, their upper bounds, the recall@N curve, a per-query table and pictures.
    ///
    /// --methods evaluates several on the set, each into OUT/METHOD/, and writes one table
    /// (OUT/comparison.csv) and one picture of their recall curves (OUT/comparison.png).
    Eval(Box<EvalArgs>),
    /// Write a method's descriptors of a set's scans and tiles to a Parquet file.
    Embed(Box<EmbedArgs>),
    /// Describe every tile of one or more tile databases once: a descriptor index to locate
    /// scans against (positions, float32 descriptors, compact int8 codes).
    Index(Box<IndexArgs>),
    /// Locate scans against an index: the top-k tiles per scan, with their errors and the
    /// recall table when a trajectory gives the true positions.
    Locate(Box<LocateArgs>),
    /// Track a whole drive on the map: a Bayes filter over the index's road graph, moved by the
    /// odometry (poses, OXTS, or scan-to-scan registration) and weighed by every scan's scores.
    ///
    /// Writes OUT/track.csv, track.geojson, metrics.json and track.png; with a trajectory, the
    /// tracked and single-scan errors and the figures (within 5 / 10 m, first fix, recovery).
    Track(Box<TrackArgs>),
    /// Check every file of an index against its index.json: sizes and sha256, the float32
    /// store's too (`locate` checks all but the store's sha256 each time it opens one).
    Verify(VerifyArgs),
    /// Draw the curves of finished runs or evaluations in one picture.
    ///
    /// Training runs (folders with epochs.csv) give the loss and validation curves; evaluations
    /// (folders with metrics.json, of one set) give the recall@N curves at 1, 5 and 10 m.
    Plot(PlotArgs),
    /// Write a trained network as a safetensors file or a PyTorch checkpoint.
    ///
    /// A network of the reference's architecture is written under the reference's state-dict
    /// names and layouts (its dead modules absent: load it with `load_state_dict(strict=False)`);
    /// any other under this project's names, with NAME.config.json beside the file (`--model FILE`
    /// reads both back).
    Export(ExportArgs),
    /// What a checkpoint file, a weights folder, a checkpoint folder or a run folder holds.
    Info(InfoArgs),
}

#[derive(Args)]
pub(crate) struct PlotArgs {
    /// Run or evaluation folders, all of one kind, each labelled with its folder's name or LABEL.
    #[arg(required = true, value_name = "[LABEL=]DIR")]
    pub(crate) dirs: Vec<String>,
    /// Output picture (PNG).
    #[arg(long, value_name = "FILE.png")]
    pub(crate) out: PathBuf,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

#[derive(Args)]
pub(crate) struct TrainArgs {
    /// Shard set folder (from `opal-build shards`).
    #[arg(long, value_name = "DIR")]
    pub(crate) shards: PathBuf,
    /// Training configuration (TOML; see the README for the keys).
    #[arg(long, value_name = "FILE.toml")]
    pub(crate) config: Option<PathBuf>,
    /// Run folder: config.json, metrics.csv, epochs.csv, checkpoints/, best/.
    #[arg(long, value_name = "RUN_DIR")]
    pub(crate) out: PathBuf,
    /// Continue from the run folder's latest checkpoint (same network configuration).
    #[arg(long)]
    pub(crate) resume: bool,
    /// Start from given weights instead of a random initialisation: a run or checkpoint folder
    /// of this project (same network; fresh optimiser, step 0), or the reference's weights (a
    /// PyTorch checkpoint, a .safetensors file or a folder of shards; the reference configuration).
    #[arg(long, value_name = "PATH")]
    pub(crate) init_from: Option<PathBuf>,
    /// The small network configuration (120 x 90 grid, 16384 points per scan, widths 16-128, 512-D descriptor).
    #[arg(long)]
    pub(crate) small: bool,
    /// Epochs (default 50).
    #[arg(long, value_name = "N")]
    pub(crate) epochs: Option<usize>,
    /// Pairs per batch; the other pairs of a batch are each pair's negatives (default 16).
    #[arg(long, value_name = "N")]
    pub(crate) batch_size: Option<usize>,
    /// Stop after this many steps in all.
    #[arg(long, value_name = "N")]
    pub(crate) max_steps: Option<usize>,
    /// AdamW learning rate (default 1e-3).
    #[arg(long, value_name = "LR")]
    pub(crate) lr: Option<f64>,
    /// AdamW weight decay (default 0.01, the reference's effective value).
    #[arg(long, value_name = "WD")]
    pub(crate) weight_decay: Option<f64>,
    /// Learning-rate schedule (default constant, as the reference effectively trains).
    #[arg(long, value_enum)]
    pub(crate) schedule: Option<Schedule>,
    /// Clip gradients to this global L2 norm.
    #[arg(long, value_name = "NORM")]
    pub(crate) grad_clip_norm: Option<f64>,
    /// Seed of the initialisation, the shuffling and the augmentations (default 42).
    #[arg(long, value_name = "N")]
    pub(crate) seed: Option<u64>,
    /// Train without the random yaw / rot90 / flip augmentations.
    #[arg(long)]
    pub(crate) no_augment: bool,
    /// Sets to train on (default: every `pairs` set but the validation set); an `eval` set draws
    /// each scan's positive from its road database; repeat for several.
    #[arg(long = "train-set", value_name = "NAME")]
    pub(crate) train_sets: Vec<String>,
    /// A `pairs` set to validate on after every epoch (picks the best checkpoint).
    #[arg(long, value_name = "NAME")]
    pub(crate) val_set: Option<String>,
    /// An `eval` set (a validation town against its road database) whose top-1 recall @5 m is
    /// measured after every epoch; repeat for several.
    #[arg(long = "val-road-set", value_name = "NAME")]
    pub(crate) val_road_sets: Vec<String>,
    /// The validation metric that picks the best checkpoint (default loss).
    #[arg(long, value_enum)]
    pub(crate) select_best_by: Option<Selection>,
    /// Road-database positives of `eval` training sets: tiles up to this far from the scan, m (default 5).
    #[arg(long, value_name = "M")]
    pub(crate) positive_radius: Option<f64>,
    /// Scans of one drive 10-50 m apart per neighbourhood of a batch, as hard negatives (default 1: none).
    #[arg(long, value_name = "N")]
    pub(crate) neighbours: Option<usize>,
    /// Every batch from one training set (one town): all its negatives are places of that town.
    #[arg(long)]
    pub(crate) town_batches: bool,
    /// Batches of look-alikes: every epoch the network describes the training scans, and each batch gathers the neighbourhoods it finds most alike.
    #[arg(long)]
    pub(crate) mine_batches: bool,
    /// Also measure the train-set top-1 retrieval every epoch.
    #[arg(long)]
    pub(crate) train_top1: bool,
    /// The descriptor head (ARF in the reference).
    #[arg(long, value_enum)]
    pub(crate) aggregator: Option<Aggregator>,
    /// Points kept per scan, at random (0: all).
    #[arg(long, value_name = "N")]
    pub(crate) points_per_scan: Option<usize>,
    /// Leave the visibility masks out of the network input.
    #[arg(long)]
    pub(crate) no_visibility: bool,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

/// A place-recognition method.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum MethodName {
    /// The network (needs --model).
    Opal,
    /// Building¹ (Cho et al., RA-L 2022): every tile ranked by the L1 distance of the keys,
    /// the counts of ceil(d / 5 m) over the non-empty 1° bins.
    Building1,
    /// Building² (Cho et al.): the key's 200 nearest tiles re-ranked by the smallest L1
    /// difference of the 360 distances over the circular shifts.
    Building2,
    /// This project's variant: every tile ranked by the smallest RMS difference over the
    /// shifts, on the bins valid in both.
    BuildingRms,
    /// Scan Context (Kim and Kim, IROS 2018) as published: 20 rings x 60 sectors over 80 m,
    /// heights, ring key, 10 candidates re-ranked over all column shifts.
    ScanContext,
    /// Scan Context over a tile's 50 m with binary cells, every reported rank re-ranked.
    ScanContextBinary,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum MapName {
    /// Rays cast from the footprint polygons at the tile's exact position (stored in the
    /// database).
    Vector,
    /// OPAL's building visibility rays through the tile's raster, from the crop centre.
    Raster,
}

/// The baselines' parameters (defaults: the authors'; the README's section on the baselines).
#[derive(Args)]
#[command(next_help_heading = "Baselines")]
pub(crate) struct BaselineArgs {
    /// Building: where the map side of the descriptor comes from.
    #[arg(long, value_enum, default_value_t = MapName::Vector)]
    pub(crate) building_map: MapName,
    /// Building: slices of 5 m in the key.
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub(crate) key_slices: usize,
    /// Building² and Scan Context: candidates the first stage passes to the second (default:
    /// the authors', 200 for Building² and 10 for Scan Context; scan-context-binary: as many
    /// as the metrics read, max(25, top-1 % k)).
    #[arg(long, value_name = "N")]
    pub(crate) candidates: Option<usize>,
    /// Scan Context: rings.
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub(crate) sc_rings: usize,
    /// Scan Context: sectors.
    #[arg(long, value_name = "N", default_value_t = 60)]
    pub(crate) sc_sectors: usize,
    /// Scan Context: radius of the outer ring, m (default: 80 m, the authors'; 50 m, a tile's
    /// reach, for scan-context-binary).
    #[arg(long, value_name = "M")]
    pub(crate) sc_range: Option<f32>,
}

#[derive(Args)]
pub(crate) struct EvalArgs {
    /// The method to evaluate.
    #[arg(long, value_enum, default_value_t = MethodName::Opal, conflicts_with = "methods")]
    pub(crate) method: MethodName,
    /// Several methods, comma-separated (for example opal,building1,building2,building-rms,scan-context).
    #[arg(long, value_enum, value_delimiter = ',', value_name = "M,M,...")]
    pub(crate) methods: Vec<MethodName>,
    #[command(flatten)]
    pub(crate) network: NetworkArgs,
    /// Shard set folder (from `opal-build shards`).
    #[arg(long, value_name = "DIR")]
    pub(crate) shards: PathBuf,
    /// The set to evaluate (an `eval` set: scans + road database; or a `pairs` set).
    #[arg(long, value_name = "NAME")]
    pub(crate) set: String,
    /// Output folder: metrics.json, recall_curve.csv/png, queries.csv, trajectory.png.
    #[arg(long, value_name = "EVAL_DIR")]
    pub(crate) out: PathBuf,
    /// Rotate every query scan by a random yaw drawn from this seed (OPAL-Rot).
    #[arg(long, value_name = "SEED")]
    pub(crate) rotate_queries: Option<u64>,
    /// Tile database folder whose preview.png is the background of trajectory.png.
    #[arg(long, value_name = "DB_DIR")]
    pub(crate) map: Option<PathBuf>,
    /// Re-rank the network's first K candidates by the sum of their rank and their rank by
    /// Building²'s shift distance (opal only; the baselines rank as their authors do).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(2..))]
    pub(crate) rerank: Option<u64>,
    /// Keep the network's database descriptors in this folder and reuse them when the same
    /// network meets the same database again (another drive, OPAL-Rot, --rerank).
    #[arg(long, value_name = "DIR")]
    pub(crate) descriptor_cache: Option<PathBuf>,
    #[command(flatten)]
    pub(crate) baselines: BaselineArgs,
    /// Print the recall table only.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

#[derive(Args)]
pub(crate) struct EmbedArgs {
    /// The method whose descriptors to write.
    #[arg(long, value_enum, default_value_t = MethodName::Opal)]
    pub(crate) method: MethodName,
    #[command(flatten)]
    pub(crate) network: NetworkArgs,
    /// Shard set folder (from `opal-build shards`).
    #[arg(long, value_name = "DIR")]
    pub(crate) shards: PathBuf,
    /// The set whose scans and tiles to describe.
    #[arg(long, value_name = "NAME")]
    pub(crate) set: String,
    /// Output Parquet file (schemas/descriptors.json), written atomically.
    #[arg(long, value_name = "FILE.parquet")]
    pub(crate) out: PathBuf,
    #[command(flatten)]
    pub(crate) baselines: BaselineArgs,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

/// Where the opal method's network comes from.
#[derive(Args)]
pub(crate) struct NetworkArgs {
    /// For opal: a checkpoint folder (run/checkpoints/epoch-NNNN or run/best), a run folder (its
    /// best), or a file of `opal-train export` under this project's names (NAME.config.json beside it).
    #[arg(long, value_name = "CKPT", conflicts_with = "reference_weights")]
    pub(crate) model: Option<PathBuf>,
    /// For opal: the reference's weights in its configuration: a PyTorch checkpoint (.pth,
    /// .pth.tar, .pt), a .safetensors file, or a folder of safetensors shards with their
    /// *.safetensors.index.json.
    #[arg(long, value_name = "PATH")]
    pub(crate) reference_weights: Option<PathBuf>,
}

#[derive(Args)]
pub(crate) struct ExportArgs {
    #[command(flatten)]
    pub(crate) network: NetworkArgs,
    /// File format.
    #[arg(long, value_enum)]
    pub(crate) format: Format,
    /// Output file (.safetensors, or .pth / .pth.tar / .pt), written atomically.
    #[arg(long, value_name = "FILE")]
    pub(crate) out: PathBuf,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

#[derive(Args)]
pub(crate) struct InfoArgs {
    /// A PyTorch checkpoint, a .safetensors file, a folder of safetensors shards, a checkpoint
    /// folder or a run folder.
    #[arg(value_name = "FILE_OR_RUN")]
    pub(crate) path: PathBuf,
}

#[derive(Args)]
pub(crate) struct IndexArgs {
    #[command(flatten)]
    pub(crate) network: NetworkArgs,
    /// Tile database folders (from `opal-build tiles`); repeat for several.
    #[arg(long = "tiles", value_name = "DB_DIR", required = true)]
    pub(crate) tiles: Vec<PathBuf>,
    /// Index folder: index.json, descriptors-NNNNN.parquet, descriptors.f32, compact.parquet,
    /// projection.parquet. An interrupted build resumes from its finished parts.
    #[arg(long, value_name = "INDEX")]
    pub(crate) out: PathBuf,
    /// Axes of the compact codes (int8 each, at most 512; the descriptor's size keeps every
    /// coordinate).
    #[arg(long, value_name = "N", default_value_t = COMPACT_DIMS)]
    pub(crate) compact_dims: usize,
    /// Tiles per descriptor part (the unit a resumed build keeps).
    #[arg(long, value_name = "N", default_value_t = PART_TILES)]
    pub(crate) part_tiles: usize,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

#[derive(Args)]
pub(crate) struct LocateArgs {
    /// Index folder (from `opal-train index`).
    #[arg(long, value_name = "INDEX")]
    pub(crate) index: PathBuf,
    #[command(flatten)]
    pub(crate) network: NetworkArgs,
    /// Root of the scans (KITTI: ROOT/sequences/SS/velodyne; KITTI-360: ROOT/data_3d_raw/SEQ/...).
    #[arg(long, value_name = "ROOT", requires = "sequences", conflicts_with = "scan")]
    pub(crate) scans: Option<PathBuf>,
    /// Folder layout of --scans.
    #[arg(long, value_enum, default_value = "kitti")]
    pub(crate) layout: Layout,
    /// Sequences to locate, comma-separated.
    #[arg(long, value_name = "SEQS", value_delimiter = ',')]
    pub(crate) sequences: Vec<String>,
    /// Only these frames of each sequence: A..B, both included.
    #[arg(long, value_name = "A..B")]
    pub(crate) frames: Option<String>,
    /// One scan file (KITTI .bin) instead of --scans; its frame is the number in its name.
    #[arg(long, value_name = "FILE.bin")]
    pub(crate) scan: Option<PathBuf>,
    /// With --scans: the label folder name beside velodyne/ or `none`; with --scan: its
    /// .label file (none by default).
    #[arg(long, value_name = "FOLDER|FILE|none")]
    pub(crate) labels: Option<String>,
    /// Drop the moving-object classes first (a network trained on shards built so).
    #[arg(long)]
    pub(crate) drop_moving: bool,
    /// Trajectory CSVs with the scans' true positions (matched to sequences by the file name's
    /// trailing digits): adds each result's error and prints the recall table.
    #[arg(long, value_name = "CSV")]
    pub(crate) trajectory: Vec<PathBuf>,
    /// Results per scan.
    #[arg(long, value_name = "K", default_value_t = 5)]
    pub(crate) top_k: usize,
    /// Rank with every float32 descriptor instead of the compact codes and re-ranking.
    #[arg(long)]
    pub(crate) exact: bool,
    /// Candidates the compact codes pass to the float32 re-ranking.
    #[arg(long, value_name = "N", default_value_t = CANDIDATES, conflicts_with = "exact")]
    pub(crate) candidates: usize,
    /// Re-rank the network's first K candidates by the sum of their rank and their rank by
    /// Building²'s shift distance (as `eval --rerank`; the scans' labels give their buildings).
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(2..))]
    pub(crate) rerank: Option<u64>,
    /// Refuse a scan with fewer points than this after the filter (by default one with fewer
    /// than 1000 is located with a warning, and every result has its scan's `points`).
    #[arg(long, value_name = "N")]
    pub(crate) min_points: Option<usize>,
    /// Results: .csv, .parquet or .geojson, written atomically.
    #[arg(long, value_name = "RESULT")]
    pub(crate) out: PathBuf,
    /// Print the recall table only.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}

#[derive(Args)]
pub(crate) struct VerifyArgs {
    /// Index folder (from `opal-train index`).
    #[arg(value_name = "INDEX")]
    pub(crate) index: PathBuf,
}

#[derive(Args)]
pub(crate) struct TrackArgs {
    /// Index folder (from `opal-train index` over a road database).
    #[arg(long, value_name = "INDEX")]
    pub(crate) index: PathBuf,
    /// How each scan is scored: the network (--model or --reference-weights) or a baseline
    /// against the index's tiles.
    #[arg(long, value_enum, default_value = "opal")]
    pub(crate) method: MethodName,
    #[command(flatten)]
    pub(crate) network: NetworkArgs,
    /// Root of the scans (KITTI: ROOT/sequences/SS/velodyne; KITTI-360: ROOT/data_3d_raw/SEQ/...).
    #[arg(long, value_name = "ROOT")]
    pub(crate) scans: PathBuf,
    /// Folder layout of --scans.
    #[arg(long, value_enum, default_value = "kitti")]
    pub(crate) layout: Layout,
    /// The sequence to track.
    #[arg(long, value_name = "SS")]
    pub(crate) sequences: String,
    /// Only these frames: A..B, both included.
    #[arg(long, value_name = "A..B")]
    pub(crate) frames: Option<String>,
    /// The label folder name beside velodyne/, or `none` (the baselines need labels).
    #[arg(long, value_name = "FOLDER|none")]
    pub(crate) labels: Option<String>,
    /// Drop the moving-object classes first (a network trained on shards built so).
    #[arg(long)]
    pub(crate) drop_moving: bool,
    /// Odometry from KITTI poses (with --calib); without poses or --oxts, from the scans.
    #[arg(long, value_name = "POSES.txt", requires = "calib", conflicts_with = "oxts")]
    pub(crate) poses: Option<PathBuf>,
    /// The KITTI calib.txt of --poses.
    #[arg(long, value_name = "calib.txt")]
    pub(crate) calib: Option<PathBuf>,
    /// Odometry from an OXTS folder (with --imu-to-velo).
    #[arg(long, value_name = "DIR", requires = "imu_to_velo")]
    pub(crate) oxts: Option<PathBuf>,
    /// The calib_imu_to_velo.txt of --oxts.
    #[arg(long, value_name = "FILE")]
    pub(crate) imu_to_velo: Option<PathBuf>,
    /// Register the scans for the odometry even with --poses or --oxts (they then measure its
    /// drift, in metrics.json).
    #[arg(long)]
    pub(crate) scan_odometry: bool,
    /// Add a systematic odometry error: distances scaled by 1 + SCALE, the heading turning
    /// DEG degrees per 100 m (e.g. 0.02:1).
    #[arg(long, value_name = "SCALE:DEG_PER_100M")]
    pub(crate) odometry_noise: Option<String>,
    /// Trajectory CSV with the true positions (and headings): errors and figures only, never
    /// given to the filter.
    #[arg(long, value_name = "CSV")]
    pub(crate) trajectory: Option<PathBuf>,
    /// From FRAME on, the scans of OFFSET frames later, without telling the filter (its
    /// recovery is measured).
    #[arg(long, value_name = "FRAME:OFFSET")]
    pub(crate) kidnap: Option<String>,
    /// The likelihood's temperature, in the scores' unit (fit it on a validation drive with
    /// --fit-temperature; by default the drive's median spread of scores, best to 200th).
    #[arg(long, value_name = "T", conflicts_with = "fit_temperature")]
    pub(crate) temperature: Option<f64>,
    /// Fit the temperature on this drive's trajectory (for validation drives) and use it.
    #[arg(long, requires = "trajectory")]
    pub(crate) fit_temperature: bool,
    /// Particles of the filter.
    #[arg(long, value_name = "N", default_value_t = opal::track::filter::PARTICLES)]
    pub(crate) particles: usize,
    /// The estimate leaves the cluster of particles it follows only for one this many times
    /// as large (1: always the densest).
    #[arg(long, value_name = "R", default_value_t = opal::track::filter::SWITCH_RATIO)]
    pub(crate) switch_ratio: f64,
    /// Seed of the filter.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub(crate) seed: u64,
    /// Rank with every float32 descriptor instead of the compact codes and re-ranking.
    #[arg(long)]
    pub(crate) exact: bool,
    /// Candidates the compact codes pass to the float32 re-ranking (at least the 200 tiles the
    /// filter weighs).
    #[arg(long, value_name = "N", default_value_t = 400, conflicts_with = "exact")]
    pub(crate) candidates: usize,
    /// Output folder: track.csv, track.geojson, metrics.json, track.png.
    #[arg(long, value_name = "DIR")]
    pub(crate) out: PathBuf,
    /// Print the figures only.
    #[arg(long, short)]
    pub(crate) quiet: bool,
}
