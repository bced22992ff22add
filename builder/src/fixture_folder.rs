//! A folder for a phantom fixture that tests build once and share through a `static`.
//!
//! Rust never drops a `static`, so a `tempfile::TempDir` kept in one is never removed: every
//! test run used to leave its phantom folders (~50 MB each) in the system's temporary folder,
//! until a disk filled and a later run failed with "No space left on device". A
//! [`FixtureFolder`] is made under a parent the caller names (a test's `CARGO_TARGET_TMPDIR`),
//! holds a lock while its process lives, and each new one first removes the folders whose
//! process has ended. So a parent keeps at most the folders of the processes running now plus
//! the last one's, whatever runs the tests (`cargo test`, or nextest's process per test).

use std::fs::{self, File};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Held (locked) by the process that uses the folder, for as long as it lives.
const IN_USE: &str = ".in-use";
/// Held while one process cleans the parent and makes its folder, so that no process sees
/// another's folder between its making and its locking.
const CLEANING: &str = ".cleaning.lock";

/// A folder that lives as long as its process: removed when dropped, and removed by the next
/// [`FixtureFolder::new`] under the same parent when its process ended without dropping it.
#[derive(Debug)]
pub struct FixtureFolder {
    path: PathBuf,
    _in_use: File,
}

impl FixtureFolder {
    /// Removes the folders under `parent` whose process has ended, then makes a new one.
    pub fn new(parent: &Path) -> io::Result<Self> {
        // Two fixtures of one process get two folders: a second lock on the same file from
        // the same process would wait for ever.
        static MADE: AtomicUsize = AtomicUsize::new(0);
        fs::create_dir_all(parent)?;
        let cleaning = File::create(parent.join(CLEANING))?;
        cleaning.lock()?;
        for entry in fs::read_dir(parent)? {
            let path = entry?.path();
            if path.is_dir() && !in_use(&path) {
                fs::remove_dir_all(&path)?;
            }
        }
        let n = MADE.fetch_add(1, Ordering::Relaxed);
        let path = parent.join(format!("process-{}-{n}", std::process::id()));
        fs::create_dir_all(&path)?;
        let in_use = File::create(path.join(IN_USE))?;
        in_use.lock()?;
        Ok(Self { path, _in_use: in_use })
    }

    /// The folder to write the fixture into.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Whether a live process holds the folder's lock. A folder without one was left half made.
fn in_use(folder: &Path) -> bool {
    match File::open(folder.join(IN_USE)) {
        Ok(file) => file.try_lock().is_err(),
        Err(_) => false,
    }
}

impl Drop for FixtureFolder {
    fn drop(&mut self) {
        // Best effort: what is left is removed by the next `new` under the same parent.
        let _ = fs::remove_dir_all(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folders_of_ended_processes_are_removed_and_live_ones_kept() {
        let parent = tempfile::tempdir().unwrap();
        let live = FixtureFolder::new(parent.path()).unwrap();
        fs::write(live.path().join("scan.ply"), b"kept").unwrap();
        // What an ended process leaves: its lock file, no longer locked.
        let ended = parent.path().join("process-1-0");
        fs::create_dir_all(&ended).unwrap();
        File::create(ended.join(IN_USE)).unwrap();
        let half_made = parent.path().join("process-2-0");
        fs::create_dir_all(&half_made).unwrap();

        let second = FixtureFolder::new(parent.path()).unwrap();
        assert!(!ended.exists(), "the ended process's folder is still there");
        assert!(!half_made.exists(), "the folder without a lock file is still there");
        assert!(live.path().join("scan.ply").exists(), "the live folder was removed");
        assert_ne!(live.path(), second.path());

        let second_path = second.path().to_path_buf();
        drop(second);
        assert!(!second_path.exists(), "a dropped folder is not removed");
        assert!(live.path().exists());
    }
}
