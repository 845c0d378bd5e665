//! The lock of a live run: its launcher holds `flock(LOCK_EX)` on `/dev/shm/<id>.run.lock`
//! (the file holds the holder's PID as text) from before it touches any file of the run until
//! after it has removed them all, so that a second run or a clean-up with the same id can tell
//! the run is live.

use super::error::IpcError;
use super::names::RunPrefix;
use std::fs::File;
use std::io::ErrorKind;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{FileExt, MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A held run lock; dropping it removes the lock file, then releases the lock.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
    keep_file: bool,
}

/// Outcome of [`RunLock::try_acquire`].
#[derive(Debug)]
pub enum TryLock {
    /// This process now holds the lock.
    Acquired(RunLock),
    /// Another holder (a live run, or a clean-up of it) has it.
    Held {
        /// The holder's PID as written in the lock file (`None` if it could not be read).
        pid: Option<u32>,
    },
}

fn io_err(path: &Path, source: std::io::Error) -> IpcError {
    IpcError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The PID written in a lock file, if it holds one.
pub fn lock_holder_pid(path: &Path) -> Option<u32> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// (device, inode) of a file, to tell whether a path still names the file we locked.
fn identity(meta: &std::fs::Metadata) -> (u64, u64) {
    (meta.dev(), meta.ino())
}

impl RunLock {
    /// Takes the lock of run `prefix` without waiting (creating the file, mode 0600), and
    /// writes this process's PID into it.
    pub fn try_acquire(prefix: &RunPrefix) -> Result<TryLock, IpcError> {
        let path = prefix.lock_path();
        // A previous holder removes the file before it unlocks: a lock taken on a file that
        // is no longer at `path` guards nothing, so try again on the current file.
        for _ in 0..100 {
            let file = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .mode(0o600)
                .custom_flags(libc::O_NOFOLLOW)
                .open(&path)
                .map_err(|e| io_err(&path, e))?;
            if !flock_exclusive_nb(&file)? {
                return Ok(TryLock::Held {
                    pid: holder_pid_soon(&path),
                });
            }
            let ours = identity(&file.metadata().map_err(|e| io_err(&path, e))?);
            match std::fs::symlink_metadata(&path) {
                Ok(m) if identity(&m) == ours => {}
                Ok(_) => continue,
                Err(e) if e.kind() == ErrorKind::NotFound => continue,
                Err(e) => return Err(io_err(&path, e)),
            }
            file.set_len(0).map_err(|e| io_err(&path, e))?;
            file.write_all_at(format!("{}\n", std::process::id()).as_bytes(), 0)
                .map_err(|e| io_err(&path, e))?;
            return Ok(TryLock::Acquired(RunLock {
                file,
                path,
                keep_file: false,
            }));
        }
        Err(io_err(
            &path,
            std::io::Error::other("the lock file kept being replaced"),
        ))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Releases the lock but leaves the file (a run found live by its nodes keeps its files).
    pub fn release_keeping_file(mut self) {
        self.keep_file = true;
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        if self.keep_file {
            return;
        }
        // Only our own file: never one a later holder created at the same path.
        let ours = self.file.metadata().map(|m| identity(&m)).ok();
        let there = std::fs::symlink_metadata(&self.path)
            .map(|m| identity(&m))
            .ok();
        if ours.is_some() && ours == there {
            let _ = std::fs::remove_file(&self.path);
        }
        // Closing `self.file` (after this) releases the lock.
    }
}

/// `flock(LOCK_EX | LOCK_NB)`: true if taken, false if someone else holds it.
fn flock_exclusive_nb(file: &File) -> Result<bool, IpcError> {
    loop {
        // SAFETY: flock on a file descriptor we own.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
            return Ok(true);
        }
        let err = std::io::Error::last_os_error();
        match err.raw_os_error() {
            Some(libc::EINTR) => continue,
            Some(libc::EWOULDBLOCK) => return Ok(false),
            _ => {
                return Err(IpcError::Sys {
                    call: "flock",
                    source: err,
                })
            }
        }
    }
}

/// The holder's PID; a holder that has just taken the lock writes it a moment later.
fn holder_pid_soon(path: &Path) -> Option<u32> {
    for _ in 0..20 {
        if let Some(pid) = lock_holder_pid(path) {
            return Some(pid);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}
