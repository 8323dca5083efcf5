//! The output-folder protocol every stage follows. A stage states the kind of folder it writes
//! and the files it reads; [`claim`] then, before any work:
//! - refuses an output that is one of the inputs or lies inside an input folder;
//! - refuses a folder that holds another kind of output, or files that no run of this kind
//!   wrote (real scans where a simulation would go), naming one of them;
//! - takes the folder's lock (a second writer is refused while the first runs);
//! - removes the temporaries that killed runs left.
//!
//! What the stage then writes it writes under temporary names and renames into place, its
//! manifest last; a resumed run keeps what its manifest lists with the same inputs and sha256.
//! A command that writes one file instead of a folder claims it with [`claim_file`].
//! The fault-injection points of the kill tests end the stage with [`Error::Interrupted`].

use crate::error::{Error, Result};
use crate::util::lock::FolderLock;
use crate::util::output::{refuse_output_over_inputs, remove_stale_temporaries};
use std::path::Path;

/// A kind of output folder: how one is recognised, and the names a run of it writes.
#[derive(Debug)]
pub struct Kind {
    /// In messages: "a tile database".
    pub name: &'static str,
    /// Whether a folder holds one (its manifest or record).
    is: fn(&Path) -> bool,
    /// Whether an entry of that name can be left by a run of this kind before its manifest is
    /// written (an interrupted first run).
    owns: fn(&str) -> bool,
}

/// The JSON object in `dir/name`, if any.
fn json(dir: &Path, name: &str) -> Option<serde_json::Value> {
    serde_json::from_slice(&std::fs::read(dir.join(name)).ok()?).ok()
}

/// `opal-build tiles --out`: its manifest is written last, after its parts and pictures.
pub const TILE_DATABASE: Kind = Kind {
    name: "tile database",
    is: |d| json(d, "manifest.json").is_some_and(|m| m.get("kind").is_some()),
    owns: |n| matches!(n, "mosaic.png" | "preview.png" | "tiles.parquet") || n.starts_with("tiles-"),
};

/// `opal-build shards --out`: its manifest is written after every shard.
pub const SHARD_SET: Kind = Kind {
    name: "shard set",
    is: |d| json(d, "manifest.json").is_some_and(|m| m.get("shards").is_some()),
    owns: |n| n.ends_with(".parquet"),
};

/// `opal-train index --out`: its manifest (`index.json`, named here too: the index module is
/// built with the `train` feature only) is written after every part.
pub const DESCRIPTOR_INDEX: Kind =
    Kind { name: "descriptor index", is: |d| d.join("index.json").is_file(), owns: |n| n.starts_with("descriptors-") };

/// `opal-train train --out`: the log and the configuration come first, the checkpoints after.
pub const TRAINING_RUN: Kind = Kind {
    name: "training run",
    is: |d| d.join("epochs.csv").exists() || d.join("checkpoints").is_dir(),
    owns: |n| matches!(n, "config.json" | "metrics.csv" | "training.png"),
};

/// `opal-build simulate`'s `ROOT/sequences/SEQ`: its record is written before any frame.
pub const SIMULATED_SEQUENCE: Kind =
    Kind { name: "simulated sequence", is: |d| d.join("simulation.json").is_file(), owns: NOTHING };

/// `opal-train eval --out`: its files are renamed into place together.
pub const EVALUATION: Kind = Kind { name: "evaluation", is: |d| d.join("metrics.json").is_file(), owns: NOTHING };

/// `opal-train track --out`: its files are renamed into place together.
pub const TRACK: Kind = Kind { name: "track", is: |d| d.join("track.csv").is_file(), owns: NOTHING };

/// Every kind, in the order a folder is recognised (a track before an evaluation: both write
/// a metrics.json).
const KINDS: [&Kind; 7] =
    [&DESCRIPTOR_INDEX, &TRAINING_RUN, &SHARD_SET, &TILE_DATABASE, &SIMULATED_SEQUENCE, &TRACK, &EVALUATION];

/// What an existing folder holds, by the files this project writes into its folders.
pub fn folder_kind(dir: &Path) -> Option<&'static Kind> {
    KINDS.into_iter().find(|k| (k.is)(dir))
}

/// A claimed output folder: locked until dropped. The folders the claim created are removed
/// again when it ends with nothing written into them (a stage that failed on its input).
#[derive(Debug)]
pub struct Claim {
    lock: Option<FolderLock>,
    /// The folder, and its created ancestors below the first that existed, deepest first.
    created: Vec<std::path::PathBuf>,
}

impl Drop for Claim {
    fn drop(&mut self) {
        drop(self.lock.take());
        // removing a folder that is not empty fails, and leaves it and those above it
        let _ = self.created.iter().try_for_each(std::fs::remove_dir);
    }
}

/// Claim `out` (created if missing) for a stage writing a `kind` from `inputs`: see the module
/// documentation.
pub fn claim(kind: &Kind, out: &Path, inputs: &[&Path]) -> Result<Claim> {
    claim_with(kind, out, &[], inputs)
}

/// [`claim`] for a stage that also writes into folders `beside` its output (a KITTI-360
/// sequence: scans, labels and poses in three trees): while `out` holds no `kind`, they must
/// hold nothing either.
pub fn claim_with(kind: &Kind, out: &Path, beside: &[&Path], inputs: &[&Path]) -> Result<Claim> {
    refuse_output_over_inputs(out, inputs)?;
    for b in beside {
        refuse_output_over_inputs(b, inputs)?;
    }
    match folder_kind(out) {
        Some(k) if k.name != kind.name => {
            return Err(Error::Usage(format!(
                "{} holds a {}, not a {}: choose another output (or remove it first)",
                out.display(),
                k.name,
                kind.name
            )));
        }
        Some(_) => {}
        None => {
            let own = std::iter::once((out, kind.owns)).chain(beside.iter().map(|b| (*b, NOTHING)));
            if let Some(path) = own.into_iter().find_map(|(dir, owns)| foreign_entry(dir, owns).map(|n| dir.join(n))) {
                return Err(Error::Invalid {
                    path,
                    msg: format!(
                        "this was not written by a {} run, and the {} would replace it: choose another output \
                         (or remove it first)",
                        kind.name, kind.name
                    ),
                });
            }
        }
    }
    let created: Vec<std::path::PathBuf> =
        out.ancestors().take_while(|d| !d.as_os_str().is_empty() && !d.exists()).map(|d| d.to_path_buf()).collect();
    let claim = Claim { lock: Some(FolderLock::acquire(out)?), created };
    remove_stale_temporaries(out)?;
    Ok(claim)
}

/// Names that no run writes before its record.
const NOTHING: fn(&str) -> bool = |_| false;

/// Claim the output file `out` of a command reading `inputs` (`tiles --mosaic`, `embed`,
/// `locate`): refused when it is one of them or lies inside an input folder. The caller writes
/// it atomically ([`crate::util::output::write_atomic`]), so a failed command leaves no part of
/// it.
pub fn claim_file(out: &Path, inputs: &[&Path]) -> Result<()> {
    refuse_output_over_inputs(out, inputs)
}

/// An entry of `dir` (not hidden: locks and temporaries are) that `owns` does not claim.
fn foreign_entry(dir: &Path, owns: fn(&str) -> bool) -> Option<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.') && !owns(n))
        .collect();
    names.sort();
    names.into_iter().next()
}

/// A fault-injection point of the kill tests: once `done` units are in place and `abort_after`
/// says stop there, the stage ends as a killed run would, before any more work.
pub fn abort_point(abort_after: Option<usize>, done: usize, units: &str) -> Result<()> {
    match abort_after {
        Some(n) if done >= n => Err(Error::Interrupted(format!("{done} {units}"))),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("opal-job-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_folder_of_files_no_run_wrote_is_refused_and_an_interrupted_first_run_is_not() {
        let d = scratch("foreign");
        // an empty folder, or one with an interrupted first database's parts and a dead temporary
        drop(claim(&TILE_DATABASE, &d, &[]).unwrap());
        std::fs::write(d.join("tiles-00000.parquet"), b"x").unwrap();
        std::fs::write(d.join(".tiles-00001.parquet.tmp-4000000000"), b"x").unwrap();
        drop(claim(&TILE_DATABASE, &d, &[]).unwrap());
        assert!(!d.join(".tiles-00001.parquet.tmp-4000000000").exists(), "the stale temporary is gone");
        // a file of the user's
        std::fs::write(d.join("notes.txt"), b"mine").unwrap();
        let e = claim(&TILE_DATABASE, &d, &[]).unwrap_err().to_string();
        assert!(e.contains("notes.txt") && e.contains("not written by a tile database run"), "{e}");
        // a sequence folder of real scans: nothing may be there before simulation.json
        let seq = scratch("sequence");
        std::fs::create_dir_all(seq.join("velodyne")).unwrap();
        let e = claim(&SIMULATED_SEQUENCE, &seq, &[]).unwrap_err().to_string();
        assert!(e.contains("velodyne"), "{e}");
        // a fresh KITTI-360 sequence whose labels folder holds someone's files
        let (home, labels) = (seq.join("raw"), seq.join("labels"));
        std::fs::create_dir_all(&labels).unwrap();
        std::fs::write(labels.join("0000000000.label"), b"x").unwrap();
        let e = claim_with(&SIMULATED_SEQUENCE, &home, &[&labels], &[]).unwrap_err().to_string();
        assert!(e.contains("labels/0000000000.label"), "{e}");
        std::fs::write(seq.join("simulation.json"), b"{}").unwrap();
        drop(claim(&SIMULATED_SEQUENCE, &seq, &[]).unwrap());
        let e = claim(&TILE_DATABASE, &seq, &[]).unwrap_err().to_string();
        assert!(e.contains("holds a simulated sequence, not a tile database"), "{e}");
        let _ = std::fs::remove_dir_all(d);
        let _ = std::fs::remove_dir_all(seq);
    }

    #[test]
    fn a_claim_that_wrote_nothing_leaves_no_folder_behind() {
        let d = scratch("unused");
        drop(claim(&EVALUATION, &d.join("a/b"), &[]).unwrap());
        assert!(!d.join("a").exists());
        let kept = claim(&EVALUATION, &d.join("a/b"), &[]).unwrap();
        std::fs::write(d.join("a/b/metrics.json"), b"{}").unwrap();
        drop(kept);
        assert!(d.join("a/b/metrics.json").exists() && !d.join("a/b").join(crate::util::lock::LOCK_FILE).exists());
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn a_claimed_folder_refuses_a_second_claim_until_released() {
        let d = scratch("twice");
        let first = claim(&SHARD_SET, &d, &[]).unwrap();
        let e = claim(&SHARD_SET, &d, &[]).unwrap_err().to_string();
        assert!(e.contains("another command is writing this folder"), "{e}");
        drop(first);
        drop(claim(&SHARD_SET, &d, &[]).unwrap());
        let _ = std::fs::remove_dir_all(d);
    }

    #[test]
    fn the_abort_point_stops_once_its_count_is_reached() {
        assert!(abort_point(None, 5, "parts").is_ok());
        assert!(abort_point(Some(3), 2, "parts").is_ok());
        assert!(matches!(abort_point(Some(3), 3, "parts"), Err(Error::Interrupted(m)) if m == "3 parts"));
    }
}
