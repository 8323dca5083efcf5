//! One writer per output folder: a lock file (`.opal-lock`, holding the writer's pid and
//! command line) created exclusively while a command writes the folder and removed when it ends.
//! A second writer is refused with the holder's pid and command; the lock of a process that no
//! longer runs (killed) is taken over, with a warning.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The lock file's name in a folder.
pub const LOCK_FILE: &str = ".opal-lock";

/// Whether process `pid` runs (this one included).
pub fn process_alive(pid: u32) -> bool {
    pid == std::process::id() || Path::new("/proc").join(pid.to_string()).exists()
}

/// A held lock on a folder; dropping it releases the folder.
#[derive(Debug)]
pub struct FolderLock {
    path: PathBuf,
}

impl FolderLock {
    /// Lock `dir` (created if missing) for writing.
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(LOCK_FILE);
        let me = format!(
            "{}\n{}\n",
            std::process::id(),
            std::env::args_os().map(|a| a.to_string_lossy().into_owned()).collect::<Vec<_>>().join(" ")
        );
        for _ in 0..3 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    f.write_all(me.as_bytes()).map_err(|e| Error::io(&path, e))?;
                    return Ok(FolderLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let held = std::fs::read_to_string(&path).unwrap_or_default();
                    let mut lines = held.lines();
                    let pid: Option<u32> = lines.next().and_then(|l| l.trim().parse().ok());
                    let command = lines.next().unwrap_or("").to_string();
                    match pid {
                        Some(pid) if process_alive(pid) => {
                            return Err(Error::Invalid {
                                path: dir.into(),
                                msg: format!(
                                    "another command is writing this folder (process {pid}: {command}); wait for it \
                                     or choose another output (its lock: {LOCK_FILE})"
                                ),
                            });
                        }
                        _ => {
                            eprintln!(
                                "warning: {}: taking over the lock of process {} ({command}), which no longer runs",
                                dir.display(),
                                pid.map_or("?".into(), |p| p.to_string())
                            );
                            let _ = std::fs::remove_file(&path);
                        }
                    }
                }
                Err(e) => return Err(Error::io(&path, e)),
            }
        }
        Err(Error::Invalid { path: path.clone(), msg: "could not take the folder's lock".into() })
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}
