//! Removal and listing of a run's files, dead-node clean-up, owner-only file modes.
//!
//! iceoryx2 puts a run's files (names start with `config.global.prefix` = `<id>.`) in
//! `/dev/shm` and under its root path `/tmp/iceoryx2/` (services, nodes, event sockets); the
//! launcher adds its lock file `/dev/shm/<id>.run.lock` ([`RunLock`]). A clean shutdown removes
//! all but one 16-byte `<id>.…global_mgmt` file in `/dev/shm`, hence [`remove_prefix_files`]
//! after every run. Only names `<id>.<rest>` whose rest is iceoryx2's naming or the lock are
//! ever removed ([`RunFile`]): other files with a similar name are left alone.

use super::error::IpcError;
use super::lock::{RunLock, TryLock};
use super::names::{RunFile, RunPrefix, SHM_DIR};
use super::service::{run_config, Svc};
use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::CallbackProgression;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

fn root_dir(prefix: &RunPrefix) -> Result<PathBuf, IpcError> {
    let config = run_config(prefix)?;
    Ok(PathBuf::from(config.global.root_path().to_string()))
}

fn io_err(path: &Path, source: std::io::Error) -> IpcError {
    IpcError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Calls `visit(path, name, is_dir)` for every entry of `dir` (recursively into directories
/// for which `visit` returns true, never following symlinks).
fn walk(dir: &Path, visit: &mut dyn FnMut(&Path, &str, bool) -> bool) -> Result<(), IpcError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(dir, e)),
    };
    for entry in entries {
        let entry = match entry {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => return Err(io_err(dir, e)),
        };
        let path = entry.path();
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        let name = entry.file_name();
        let descend = visit(&path, &name.to_string_lossy(), is_dir);
        if descend && is_dir {
            walk(&path, visit)?;
        }
    }
    Ok(())
}

/// The files of one run on disk.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunFiles {
    /// iceoryx2's files of the run.
    pub iceoryx2: Vec<PathBuf>,
    /// The run's lock file, if present.
    pub lock: Option<PathBuf>,
    /// Entries named `<id>.…` that are neither (directories, other programs' files): kept.
    pub skipped: Vec<PathBuf>,
}

impl RunFiles {
    /// True if nothing of the run is on disk.
    pub fn is_empty(&self) -> bool {
        self.iceoryx2.is_empty() && self.lock.is_none()
    }
}

/// Finds the files of run `prefix` in `/dev/shm` and the iceoryx2 root path.
pub fn run_files(prefix: &RunPrefix) -> Result<RunFiles, IpcError> {
    let mut out = RunFiles::default();
    for (dir, recurse) in [(PathBuf::from(SHM_DIR), false), (root_dir(prefix)?, true)] {
        let in_shm = !recurse;
        walk(&dir, &mut |path, name, is_dir| {
            match prefix.classify(name) {
                Some(_) if is_dir => out.skipped.push(path.to_path_buf()),
                Some(RunFile::Iceoryx2) => out.iceoryx2.push(path.to_path_buf()),
                Some(RunFile::Lock) if in_shm => out.lock = Some(path.to_path_buf()),
                Some(_) => out.skipped.push(path.to_path_buf()),
                None => return recurse,
            }
            false
        })?;
    }
    out.iceoryx2.sort();
    out.skipped.sort();
    Ok(out)
}

/// Per-node directories (`<root>/nodes/<node id>/`, named without the prefix) that hold
/// files of the run: parents of listed files strictly below a top-level root subdirectory.
fn node_dirs(prefix: &RunPrefix, files: &[PathBuf]) -> Result<Vec<PathBuf>, IpcError> {
    let root = root_dir(prefix)?;
    let mut dirs: Vec<PathBuf> = files
        .iter()
        .filter_map(|f| f.parent())
        .filter(|d| d.starts_with(&root) && d.parent().is_some_and(|pp| pp != root) && *d != root)
        .map(Path::to_path_buf)
        .collect();
    dirs.sort();
    dirs.dedup();
    Ok(dirs)
}

/// Every file of the run `prefix`: iceoryx2's in `/dev/shm` and the iceoryx2 root path, and
/// the lock file.
pub fn list_prefix_files(prefix: &RunPrefix) -> Result<Vec<PathBuf>, IpcError> {
    let files = run_files(prefix)?;
    let mut out = files.iceoryx2;
    out.extend(files.lock);
    out.sort();
    Ok(out)
}

/// Removes iceoryx2's files of the run `prefix` (including the never-deleted `global_mgmt`
/// file) and the node directories they leave empty; returns how many entries were removed.
/// The lock file stays: its holder removes it last ([`RunLock`]). Call it only when no process
/// of the run is alive.
pub fn remove_prefix_files(prefix: &RunPrefix) -> Result<usize, IpcError> {
    let mut removed = 0;
    let files = run_files(prefix)?.iceoryx2;
    let dirs = node_dirs(prefix, &files)?;
    for path in files {
        match std::fs::remove_file(&path) {
            Ok(()) => removed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_err(&path, e)),
        }
    }
    // node directories left empty by a crashed node; remove_dir fails on non-empty ones
    for dir in dirs {
        if std::fs::remove_dir(&dir).is_ok() {
            removed += 1;
        }
    }
    Ok(removed)
}

/// Why a run was left alone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Liveness {
    /// A process holds the run's lock (its launcher, or a clean-up in progress).
    Locked {
        /// The holder's PID, as written in the lock file.
        pid: Option<u32>,
    },
    /// No lock is held but some of the run's iceoryx2 nodes are alive (children of a killed
    /// launcher still exiting, an external controller).
    Nodes {
        /// Live nodes.
        alive: usize,
    },
}

/// A run left alone by a clean-up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveRun {
    /// The run id.
    pub run_id: String,
    /// How it was found live.
    pub why: Liveness,
}

impl std::fmt::Display for LiveRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.why {
            Liveness::Locked { pid: Some(pid) } => {
                write!(f, "{} (locked by pid {pid})", self.run_id)
            }
            Liveness::Locked { pid: None } => write!(f, "{} (locked)", self.run_id),
            Liveness::Nodes { alive } => write!(f, "{} ({alive} live nodes)", self.run_id),
        }
    }
}

/// What a clean-up found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StaleCleanup {
    /// Runs found dead: their files were removed.
    pub removed_runs: Vec<String>,
    /// Files and directories removed.
    pub removed_files: usize,
    /// Live runs, left alone.
    pub live_runs: Vec<LiveRun>,
    /// Files named like a cleaned run's but not iceoryx2's or its lock: left alone.
    pub skipped: Vec<PathBuf>,
}

impl StaleCleanup {
    /// Removes the files of run `prefix` if it is dead: its lock is free (taken while
    /// cleaning, so no launcher can start with the id meanwhile) and none of its nodes is
    /// alive. A live run is left alone and recorded; the lock file goes last.
    pub fn clean_run(&mut self, prefix: &RunPrefix) -> Result<(), IpcError> {
        let found = run_files(prefix)?;
        self.skipped.extend(found.skipped.iter().cloned());
        if found.is_empty() {
            return Ok(());
        }
        let lock = match RunLock::try_acquire(prefix)? {
            TryLock::Acquired(lock) => lock,
            TryLock::Held { pid } => {
                self.live_runs.push(LiveRun {
                    run_id: prefix.as_str().to_string(),
                    why: Liveness::Locked { pid },
                });
                return Ok(());
            }
        };
        // A lock file of the run stays with its other files unless they all went; one made
        // just now goes in any case.
        let keep = |lock: RunLock| {
            if found.lock.is_some() {
                lock.release_keeping_file();
            }
        };
        let report = match cleanup_dead_nodes(prefix) {
            Ok(r) => r,
            Err(e) => {
                keep(lock);
                return Err(e);
            }
        };
        if report.alive > 0 {
            self.live_runs.push(LiveRun {
                run_id: prefix.as_str().to_string(),
                why: Liveness::Nodes {
                    alive: report.alive,
                },
            });
            keep(lock);
            return Ok(());
        }
        if let Err(e) = remove_prefix_files(prefix) {
            keep(lock);
            return Err(e);
        }
        drop(lock);
        // Counted as found before and gone now: iceoryx2's dead-node clean-up above removes
        // most of them itself.
        self.removed_files += found
            .iceoryx2
            .iter()
            .chain(&found.lock)
            .filter(|p| std::fs::symlink_metadata(p).is_err())
            .count();
        self.removed_runs.push(prefix.as_str().to_string());
        Ok(())
    }
}

/// Run ids with one of `tags` (ids `<tag>_…`; the launcher's default ids are `pe_<id>`) that
/// own files in `/dev/shm` or the iceoryx2 root path: iceoryx2's files or a lock file.
pub fn prefixes_on_disk(tags: &[&str]) -> Result<Vec<RunPrefix>, IpcError> {
    let probe = RunPrefix::new("probe")?;
    let mut ids = Vec::new();
    for (dir, recurse) in [(PathBuf::from(SHM_DIR), false), (root_dir(&probe)?, true)] {
        walk(
            &dir,
            &mut |_, name, is_dir| match RunPrefix::of_file_name(name) {
                Some((prefix, RunFile::Iceoryx2 | RunFile::Lock)) if !is_dir => {
                    let id = prefix.as_str();
                    if tags
                        .iter()
                        .any(|t| id.strip_prefix(t).is_some_and(|r| r.starts_with('_')))
                    {
                        ids.push(prefix);
                    }
                    false
                }
                Some(_) => false,
                None => recurse,
            },
        )?;
    }
    ids.sort_by(|a, b| a.as_str().cmp(b.as_str()));
    ids.dedup();
    Ok(ids)
}

/// Removes the files of every run with one of `tags`, and of each run in `also`, that is dead
/// (a crashed or killed run); live runs (lock held, or a live node) are left alone.
pub fn clean_stale_runs(tags: &[&str], also: &[RunPrefix]) -> Result<StaleCleanup, IpcError> {
    let mut prefixes = prefixes_on_disk(tags)?;
    prefixes.extend(also.iter().cloned());
    prefixes.sort_by(|a, b| a.as_str().cmp(b.as_str()));
    prefixes.dedup();
    let mut out = StaleCleanup::default();
    for prefix in prefixes {
        out.clean_run(&prefix)?;
    }
    Ok(out)
}

fn tighten(path: &Path, changed: &mut usize) -> Result<(), IpcError> {
    let meta = match std::fs::symlink_metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io_err(path, e)),
    };
    if meta.file_type().is_symlink() {
        return Ok(());
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        let new = mode & 0o700;
        match std::fs::set_permissions(path, std::fs::Permissions::from_mode(new)) {
            Ok(()) => *changed += 1,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_err(path, e)),
        }
    }
    if meta.is_dir() {
        let entries = match std::fs::read_dir(path) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(io_err(path, e)),
        };
        for entry in entries.flatten() {
            tighten(&entry.path(), changed)?;
        }
    }
    Ok(())
}

/// Removes group/other permission bits from every file of the run and its per-node
/// directories (iceoryx2 sets `global_mgmt` to 0666 and node directories to 0750 despite the
/// umask); returns how many entries were changed. Call after the run's ports exist.
pub fn restrict_file_modes(prefix: &RunPrefix) -> Result<usize, IpcError> {
    let mut changed = 0;
    let files = list_prefix_files(prefix)?;
    for dir in node_dirs(prefix, &files)? {
        let mode = match std::fs::metadata(&dir) {
            Ok(m) => m.permissions().mode() & 0o7777,
            Err(_) => continue,
        };
        if mode & 0o077 != 0 {
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode & 0o700))
                .map_err(|e| io_err(&dir, e))?;
            changed += 1;
        }
    }
    for path in files {
        tighten(&path, &mut changed)?;
    }
    Ok(changed)
}

/// Outcome of [`cleanup_dead_nodes`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeadNodeReport {
    /// Nodes still alive.
    pub alive: usize,
    /// Dead nodes whose resources were removed.
    pub cleaned: usize,
    /// Dead, inaccessible or undefined nodes that could not be cleaned.
    pub failed: usize,
}

/// Removes the resources (port slots, files) of every dead node of the run, e.g. after a
/// SIGKILLed process; nothing is detected until someone calls this (or opens a service).
pub fn cleanup_dead_nodes(prefix: &RunPrefix) -> Result<DeadNodeReport, IpcError> {
    let config = run_config(prefix)?;
    let mut report = DeadNodeReport::default();
    Node::<Svc>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(()) => report.cleaned += 1,
                Err(_) => report.failed += 1,
            },
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => report.failed += 1,
        }
        CallbackProgression::Continue
    })?;
    Ok(report)
}

/// Removes every file of its run, the lock file last, when dropped (also on panic): hold one per run/test,
/// declared before the nodes so that it is dropped after them.
#[derive(Debug)]
pub struct CleanupGuard {
    prefix: RunPrefix,
}

impl CleanupGuard {
    /// Guards `prefix`.
    pub fn new(prefix: RunPrefix) -> Self {
        Self { prefix }
    }

    /// The guarded prefix.
    pub fn prefix(&self) -> &RunPrefix {
        &self.prefix
    }
}

impl Drop for CleanupGuard {
    fn drop(&mut self) {
        let _ = cleanup_dead_nodes(&self.prefix);
        if let Err(e) = remove_prefix_files(&self.prefix) {
            eprintln!("ipc: cleanup of {} failed: {e}", self.prefix);
        }
        // The lock file last, unless a live launcher still holds it (it removes it itself).
        if self.prefix.lock_path().exists() {
            match RunLock::try_acquire(&self.prefix) {
                Ok(TryLock::Acquired(lock)) => drop(lock),
                Ok(TryLock::Held { pid }) => eprintln!(
                    "ipc: {} is still locked by pid {pid:?}",
                    self.prefix.lock_path().display()
                ),
                Err(e) => eprintln!("ipc: cleanup of {} failed: {e}", self.prefix),
            }
        }
    }
}
