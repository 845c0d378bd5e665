//! Transactional output folders: a command writes into a fresh folder next to `--out` and
//! only a finished command moves it into place, so a failed, interrupted or out-of-space run
//! never leaves new files beside old ones and never loses the previous results.
//!
//! The staging folder is `<out>.partial-<pid>` in the parent of `--out` (the same file
//! system, so the final rename is atomic). [`Staging::commit`] swaps it with an existing
//! `--out` by `renameat2(RENAME_EXCHANGE)` and removes the old folder, or renames it when
//! `--out` does not exist. Uncommitted, the staging folder stays where it is: it is the
//! partial output (removed only if nothing was written into it).

use super::OutputError;
use std::ffi::CString;
use std::io::ErrorKind;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

/// Files that mark a folder as a platoon output folder that `--out` may replace: a run
/// folder's `summary.json`, a comparison's `compare.svg`, a campaign's `campaign.json`,
/// `platoon synth`'s `gains.json`, `platoon analyze`'s `sign_check.json`.
pub const OUTPUT_MARKERS: [&str; 5] = [
    "summary.json",
    "compare.svg",
    "campaign.json",
    "gains.json",
    "sign_check.json",
];

/// Outputs being written into a staging folder next to `--out` (see the module docs).
#[derive(Debug)]
pub struct Staging {
    /// The folder the outputs end up in (`--out`, a symlink resolved).
    target: PathBuf,
    /// The staging folder.
    dir: PathBuf,
    /// Committed or handed back: nothing left for `Drop` to do.
    settled: bool,
}

/// What `--out` is now.
enum OutState {
    /// Nothing there yet.
    Absent,
    /// An empty folder or a platoon output folder: may be replaced.
    Replaceable,
}

fn refuse(path: &Path, reason: impl Into<String>) -> OutputError {
    OutputError::NotReplaceable {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Whether `dir` (an existing folder) may be replaced: empty, or holding a marker file.
fn replaceable(dir: &Path) -> Result<bool, OutputError> {
    let mut entries = std::fs::read_dir(dir).map_err(io(dir))?;
    if entries.next().is_none() {
        return Ok(true);
    }
    Ok(OUTPUT_MARKERS.iter().any(|m| dir.join(m).is_file()))
}

/// Whether the current folder is `dir` or lies below it.
fn holds_current_dir(dir: &Path) -> bool {
    match (std::env::current_dir(), std::fs::canonicalize(dir)) {
        (Ok(cwd), Ok(dir)) => std::fs::canonicalize(&cwd).unwrap_or(cwd).starts_with(dir),
        _ => false,
    }
}

/// What `--out` is; refuses a file, a dangling symlink and a folder of other files.
fn out_state(out: &Path) -> Result<OutState, OutputError> {
    match std::fs::metadata(out) {
        Err(e) if e.kind() == ErrorKind::NotFound => {
            if std::fs::symlink_metadata(out).is_ok() {
                return Err(refuse(out, "is a symlink to nothing"));
            }
            Ok(OutState::Absent)
        }
        Err(e) => Err(io(out)(e)),
        Ok(m) if !m.is_dir() => Err(refuse(out, "exists and is not a folder")),
        // Replacing it would leave the user's shell in a removed folder.
        Ok(_) if holds_current_dir(out) => Err(refuse(
            out,
            "is the current folder or holds it: give a folder below it",
        )),
        Ok(_) if replaceable(out)? => Ok(OutState::Replaceable),
        Ok(_) => Err(refuse(
            out,
            format!(
                "exists, is not empty and is not a platoon output folder (no {}): \
                 refusing to replace it; give a new or empty folder",
                OUTPUT_MARKERS.join(" or ")
            ),
        )),
    }
}

/// The folder the outputs replace: `out` itself, resolved when it is a symlink or has no
/// plain last component (`.`, `..`), so that the rename acts on a real folder entry.
fn resolve(out: &Path) -> Result<PathBuf, OutputError> {
    if out.as_os_str().is_empty() {
        return Err(refuse(out, "is empty"));
    }
    let plain = out.file_name().is_some()
        && !std::fs::symlink_metadata(out).is_ok_and(|m| m.file_type().is_symlink());
    if plain {
        return Ok(out.to_path_buf());
    }
    std::fs::canonicalize(out).map_err(io(out))
}

/// `renameat2(a, b, RENAME_EXCHANGE)`: swaps two existing folder entries atomically.
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    let ca = CString::new(a.as_os_str().as_bytes())?;
    let cb = CString::new(b.as_os_str().as_bytes())?;
    // SAFETY: two NUL-terminated paths that live across the call; no other memory is touched.
    let rc = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            ca.as_ptr(),
            libc::AT_FDCWD,
            cb.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// A fresh sibling of `target` named `<name>.<tag>-<pid>` (then `-1`, `-2`, ... if taken).
fn fresh_sibling(target: &Path, tag: &str, create: bool) -> Result<PathBuf, OutputError> {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| refuse(target, "names no folder"))?;
    let pid = std::process::id();
    for k in 0..1000u32 {
        let suffix = if k == 0 {
            String::new()
        } else {
            format!("-{k}")
        };
        let path = target.with_file_name(format!("{name}.{tag}-{pid}{suffix}"));
        if !create {
            if std::fs::symlink_metadata(&path).is_err() {
                return Ok(path);
            }
            continue;
        }
        match std::fs::create_dir(&path) {
            Ok(()) => return Ok(path),
            Err(e) if e.kind() == ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(io(&path)(e)),
        }
    }
    Err(refuse(
        target,
        format!("no free `{name}.{tag}-{pid}-*` name"),
    ))
}

impl Staging {
    /// Checks that `out` may be replaced (absent, empty, or a platoon output folder) and
    /// creates the staging folder; touches nothing that exists.
    pub fn begin(out: &Path) -> Result<Self, OutputError> {
        let target = resolve(out)?;
        out_state(&target)?;
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io(parent))?;
        }
        let dir = fresh_sibling(&target, "partial", true)?;
        Ok(Self {
            target,
            dir,
            settled: false,
        })
    }

    /// The staging folder: write every output here.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// The folder the outputs replace on commit.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Moves the outputs into place: swaps them with the previous folder (then removes it),
    /// or renames them when there is none. On an error before the move the staging folder
    /// stays, named in the error.
    pub fn commit(mut self) -> Result<(), OutputError> {
        // Checked again: a long emulator run gives the user time to put files there.
        let state = out_state(&self.target).map_err(|e| match e {
            OutputError::NotReplaceable { path, reason } => OutputError::NotReplaceable {
                path,
                reason: format!("{reason} (the new outputs stay in {})", self.dir.display()),
            },
            other => other,
        })?;
        if let (OutState::Replaceable, Ok(m)) = (&state, std::fs::metadata(&self.target)) {
            // The folder keeps the mode the user gave it (the files follow the umask).
            let _ = std::fs::set_permissions(&self.dir, m.permissions());
        }
        let moved = match state {
            OutState::Absent => std::fs::rename(&self.dir, &self.target).map(|()| false),
            OutState::Replaceable => match exchange(&self.dir, &self.target) {
                Ok(()) => Ok(true),
                // Gone in the meantime: a plain rename does.
                Err(e) if e.kind() == ErrorKind::NotFound => {
                    std::fs::rename(&self.dir, &self.target).map(|()| false)
                }
                // A file system without RENAME_EXCHANGE: two renames, never losing either.
                Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS)) => {
                    self.swap_in_two_steps().map(|()| true)
                }
                Err(e) => Err(e),
            },
        };
        let replaced = moved.map_err(|source| OutputError::Commit {
            partial: self.dir.clone(),
            target: self.target.clone(),
            source,
        })?;
        self.settled = true;
        if replaced {
            // The staging name now holds the previous outputs.
            std::fs::remove_dir_all(&self.dir).map_err(|source| OutputError::OldNotRemoved {
                target: self.target.clone(),
                old: self.dir.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// `target` -> a fresh `.old-<pid>` name, staging -> `target`, then the old folder to the
    /// staging name (where `commit` removes it); undoes the first rename if the second fails.
    fn swap_in_two_steps(&self) -> std::io::Result<()> {
        let old = fresh_sibling(&self.target, "old", false)
            .map_err(|e| std::io::Error::new(ErrorKind::AlreadyExists, e.to_string()))?;
        std::fs::rename(&self.target, &old)?;
        if let Err(e) = std::fs::rename(&self.dir, &self.target) {
            let _ = std::fs::rename(&old, &self.target);
            return Err(e);
        }
        std::fs::rename(&old, &self.dir)
    }

    /// Gives up on the outputs: the staging folder stays as the partial output and its path
    /// is returned, or it is removed when nothing was written into it (`None`).
    pub fn keep(mut self) -> Option<PathBuf> {
        self.settled = true;
        match std::fs::remove_dir(&self.dir) {
            Ok(()) => None,
            Err(_) => Some(self.dir.clone()),
        }
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        // A panic or an early return: an empty staging folder goes, a partial one stays.
        if !self.settled {
            let _ = std::fs::remove_dir(&self.dir);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("platoon-staging-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        let _ = std::fs::create_dir_all(&p);
        p
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .map(|r| {
                r.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }

    #[test]
    fn commit_replaces_the_previous_folder_and_leaves_no_staging() -> Result<(), OutputError> {
        let root = tmp("swap");
        let out = root.join("run");
        for (file, text) in [("summary.json", "old"), ("latency.csv", "old")] {
            let s = Staging::begin(&out)?;
            assert!(s.path().starts_with(&root) && s.path() != out);
            std::fs::write(s.path().join(file), text).map_err(io(&out))?;
            s.commit()?;
        }
        // The second commit replaced the first folder as a whole.
        assert_eq!(names(&out), ["latency.csv"]);
        assert_eq!(names(&root), ["run"]);
        let _ = std::fs::remove_dir_all(&root);
        Ok(())
    }

    #[test]
    fn a_kept_staging_folder_stays_and_an_empty_one_goes() -> Result<(), OutputError> {
        let root = tmp("keep");
        let out = root.join("run");
        let empty = Staging::begin(&out)?;
        assert_eq!(empty.keep(), None);
        let s = Staging::begin(&out)?;
        std::fs::write(s.path().join("trajectory.csv"), "t").map_err(io(&out))?;
        let kept = s.keep();
        assert!(kept
            .as_ref()
            .is_some_and(|p| p.join("trajectory.csv").is_file()));
        assert!(!out.exists());
        let _ = std::fs::remove_dir_all(&root);
        Ok(())
    }

    #[test]
    fn a_folder_of_other_files_or_a_file_is_refused() {
        let root = tmp("refuse");
        let _ = std::fs::write(root.join("notes.txt"), "mine");
        let file = root.join("notes.txt");
        for out in [root.as_path(), file.as_path(), Path::new("")] {
            match Staging::begin(out) {
                Err(OutputError::NotReplaceable { .. }) => {}
                other => panic!("{}: {other:?}", out.display()),
            }
        }
        assert_eq!(names(&root), ["notes.txt"]);
        let _ = std::fs::remove_dir_all(&root);
    }
}
