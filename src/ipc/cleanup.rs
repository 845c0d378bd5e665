//! Removal and listing of a run's iceoryx2 files, dead-node clean-up, owner-only file modes.
//!
//! iceoryx2 puts a run's files (names start with `config.global.prefix`) in `/dev/shm` and
//! under its root path `/tmp/iceoryx2/` (services, nodes, event sockets). A clean shutdown
//! removes all but one 16-byte `<prefix>…global_mgmt` file in `/dev/shm`, hence
//! [`remove_prefix_files`] after every run.

use super::error::IpcError;
use super::names::RunPrefix;
use super::service::{run_config, Svc};
use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::CallbackProgression;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

/// Directory of POSIX shared memory objects on Linux.
pub const SHM_DIR: &str = "/dev/shm";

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

fn starts_with_prefix(path: &Path, prefix: &str) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with(prefix))
}

/// Collects entries of `dir` (recursively, without following symlinks) whose name starts
/// with `prefix`; a matching directory is listed itself, not its contents.
fn collect(
    dir: &Path,
    prefix: &str,
    recurse: bool,
    out: &mut Vec<PathBuf>,
) -> Result<(), IpcError> {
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
        if starts_with_prefix(&path, prefix) {
            out.push(path);
        } else if recurse && entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            collect(&path, prefix, true, out)?;
        }
    }
    Ok(())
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

/// Every file or directory of the run `prefix` in `/dev/shm` and the iceoryx2 root path.
pub fn list_prefix_files(prefix: &RunPrefix) -> Result<Vec<PathBuf>, IpcError> {
    let mut out = Vec::new();
    collect(Path::new(SHM_DIR), prefix.as_str(), false, &mut out)?;
    collect(&root_dir(prefix)?, prefix.as_str(), true, &mut out)?;
    out.sort();
    Ok(out)
}

/// Removes every file of the run `prefix` (including the never-deleted `global_mgmt` file);
/// returns how many entries were removed. Call it only when no process of the run is alive.
pub fn remove_prefix_files(prefix: &RunPrefix) -> Result<usize, IpcError> {
    let mut removed = 0;
    let files = list_prefix_files(prefix)?;
    let dirs = node_dirs(prefix, &files)?;
    for path in files {
        let is_dir = std::fs::symlink_metadata(&path)
            .map(|m| m.is_dir())
            .unwrap_or(false);
        let res = if is_dir {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        match res {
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

/// What `clean_stale_runs` found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StaleCleanup {
    /// Prefixes whose nodes were all dead: their files were removed.
    pub removed_runs: Vec<String>,
    /// Files and directories removed.
    pub removed_files: usize,
    /// Prefixes with a live node, left alone.
    pub live_runs: Vec<String>,
}

/// Run prefixes (`<tag>_<id>_`) that own files in `/dev/shm` or the iceoryx2 root path, for
/// every `tag` in `tags` (the launcher's default ids are `pe_<id>_`).
pub fn prefixes_on_disk(tags: &[&str]) -> Result<Vec<RunPrefix>, IpcError> {
    let root = root_dir(&RunPrefix::new("probe_")?)?;
    let mut names = Vec::new();
    for tag in tags {
        let start = format!("{tag}_");
        let mut found = Vec::new();
        collect(Path::new(SHM_DIR), &start, false, &mut found)?;
        collect(&root, &start, true, &mut found)?;
        for f in found {
            let Some(name) = f.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            // The prefix ends at the underscore after the id.
            if let Some(end) = name[start.len()..].find('_') {
                names.push(name[..start.len() + end + 1].to_string());
            }
        }
    }
    names.sort();
    names.dedup();
    names.iter().map(|n| RunPrefix::new(n)).collect()
}

/// Removes the files of every run with one of `tags` whose processes are all dead (a
/// crashed or killed run); runs with a live node are left alone.
pub fn clean_stale_runs(tags: &[&str]) -> Result<StaleCleanup, IpcError> {
    let mut out = StaleCleanup::default();
    for prefix in prefixes_on_disk(tags)? {
        let report = cleanup_dead_nodes(&prefix)?;
        if report.alive > 0 {
            out.live_runs.push(prefix.as_str().to_string());
            continue;
        }
        out.removed_files += remove_prefix_files(&prefix)?;
        out.removed_runs.push(prefix.as_str().to_string());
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

/// Removes every file of its prefix when dropped (also on panic): hold one per run/test,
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
    }
}
