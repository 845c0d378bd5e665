//! Helpers shared by the tests that start emulator processes.
#![allow(dead_code)]

use platoon_emu::ipc::{list_prefix_files, CleanupGuard, RunPrefix};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A unique run id and output folder per test; removes the run's files (iceoryx2's and the
/// lock file) and the folder when dropped, also when the test fails.
pub struct RunGuard {
    /// Run id passed to `--run-id`.
    pub run_id: String,
    /// Output folder.
    pub out: PathBuf,
    _cleanup: CleanupGuard,
}

impl RunGuard {
    /// Guard for a test named `name`: run id `pet_<name>_<pid>`.
    pub fn new(name: &str) -> Self {
        let run_id = format!("pet_{}_{}", name, std::process::id());
        let prefix = RunPrefix::new(&run_id).unwrap_or_else(|e| panic!("{e}"));
        let out = std::env::temp_dir().join(format!("platoon-test-{run_id}"));
        let _ = std::fs::remove_dir_all(&out);
        Self {
            run_id,
            out,
            _cleanup: CleanupGuard::new(prefix),
        }
    }

    /// Files of this run still in /dev/shm or /tmp/iceoryx2 (the lock file included).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        RunPrefix::new(&self.run_id)
            .ok()
            .and_then(|p| list_prefix_files(&p).ok())
            .unwrap_or_default()
    }
}

impl Drop for RunGuard {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.out);
        // A failed run keeps its staging folder beside `out`.
        for p in partials(&self.out) {
            let _ = std::fs::remove_dir_all(p);
        }
    }
}

/// The staging folder a `platoon` process with `pid` writes `out` into while it runs.
pub fn partial(out: &Path, pid: u32) -> PathBuf {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!("{name}.partial-{pid}"))
}

/// Every staging folder (`<out>.partial-*`) beside `out`.
pub fn partials(out: &Path) -> Vec<PathBuf> {
    let (Some(parent), Some(name)) = (out.parent(), out.file_name()) else {
        return Vec::new();
    };
    let start = format!("{}.partial-", name.to_string_lossy());
    let mut found: Vec<PathBuf> = std::fs::read_dir(parent)
        .map(|r| {
            r.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&start))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default();
    found.sort();
    found
}

/// Path of a file in the repository.
pub fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// Runs `platoon` with arguments.
pub fn platoon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"))
}

/// Reads a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A copy of a thesis scenario with a shorter duration, written into `dir`.
pub fn short_scenario(dir: &Path, case: &str, duration: f64) -> PathBuf {
    let text = std::fs::read_to_string(repo(&format!("config/thesis_{case}.toml")))
        .unwrap_or_else(|e| panic!("{e}"))
        .replace("duration = 65.0", &format!("duration = {duration:?}"));
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{e}"));
    let path = dir.join(format!("{case}-{duration}.toml"));
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// Asserts two text files are equal, reporting only the first differing line.
pub fn assert_same_lines(a: &Path, b: &Path) {
    let ta = std::fs::read_to_string(a).unwrap_or_else(|e| panic!("{}: {e}", a.display()));
    let tb = std::fs::read_to_string(b).unwrap_or_else(|e| panic!("{}: {e}", b.display()));
    let (la, lb): (Vec<&str>, Vec<&str>) = (ta.lines().collect(), tb.lines().collect());
    if let Some(i) = (0..la.len().max(lb.len())).find(|&i| la.get(i) != lb.get(i)) {
        panic!(
            "{} and {} differ at line {} ({} vs {} lines):\n  {:?}\n  {:?}",
            a.display(),
            b.display(),
            i + 1,
            la.len(),
            lb.len(),
            la.get(i),
            lb.get(i)
        );
    }
}

/// Asserts a command succeeded, showing its output when it did not.
pub fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Starts `platoon run SCENARIO --lockstep --external SEAT` into `out` and waits (up to
/// 30 s) until the launcher has written the run's scenario in its staging folder; returns
/// the launcher and that `processes/` folder, where the outside seat is to be started.
pub fn launch_external_lockstep(
    g: &RunGuard,
    scenario: &Path,
    out: &Path,
    seat: usize,
) -> (std::process::Child, PathBuf) {
    let launcher = Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(["run", &scenario.to_string_lossy(), "--lockstep"])
        .args(["--external", &seat.to_string()])
        .args(["--run-id", &g.run_id, "--out", &out.to_string_lossy()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
    let run_dir = partial(out, launcher.id()).join("processes");
    let until = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while !run_dir.join("scenario.toml").exists() && std::time::Instant::now() < until {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    (launcher, run_dir)
}

/// A scratch folder `platoon-<tag>-<pid>` in the temp dir, removed when dropped (also when
/// the test fails).
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// A fresh, empty folder.
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("platoon-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap_or_else(|e| panic!("{e}"));
        Self(p)
    }

    /// `name` inside it, as a string for a command line.
    pub fn path(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }

    /// `name` inside it.
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The arguments of follower `seat`'s process in the run `run_id` (lockstep), as the
/// launcher would give them, for a seat run inside a test.
pub fn seat_args(
    run_dir: PathBuf,
    run_id: &str,
    launcher_pid: Option<u32>,
) -> platoon_emu::emulator::ProcessArgs {
    platoon_emu::emulator::ProcessArgs {
        run_dir,
        run_id: run_id.to_string(),
        lockstep: true,
        busy_poll: false,
        pin: None,
        fifo: None,
        speed: 1.0,
        launcher_pid,
    }
}

/// A campaign file `<tag>.toml` in `dir`: thesis case 2 with the `[set.*]` tables of `set`
/// merged in, 20 s runs under random DoS (eta 2), one repeat per point of `strategy` x
/// `frequencies` x `fractions`, drawn with `seed`; its path.
pub fn random_dos_campaign(
    dir: &TempDir,
    tag: &str,
    set: &str,
    strategy: &str,
    (frequencies, fractions): (&[f64], &[f64]),
    seed: u64,
) -> String {
    let text = format!(
        r#"base = "{}"
[campaign]
name = "{tag}"
sample = "grid"
repeats = 1
seed = {seed}
[set.scenario]
duration = 20.0
{set}
[set.attack]
windows = []
generator = "random"
eta = 2.0
[[axis]]
key = "controller.strategy"
values = ["{strategy}"]
[[axis]]
key = "attack.frequency"
values = {frequencies:?}
[[axis]]
key = "attack.fraction"
values = {fractions:?}
"#,
        repo("config/thesis_case2.toml").display()
    );
    let path = dir.path(&format!("{tag}.toml"));
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// The campaign file `campaign` run with the certificate `cert` (written as `TAG.json` in
/// `dir`, the output in `out-TAG`): its summary.
pub fn campaign_with(
    dir: &TempDir,
    campaign: &str,
    cert: &serde_json::Value,
    tag: &str,
) -> serde_json::Value {
    let path = dir.path(&format!("{tag}.json"));
    std::fs::write(&path, cert.to_string()).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path(&format!("out-{tag}"));
    ok(&platoon(&[
        "campaign",
        campaign,
        "--out",
        &out,
        "--certificate",
        &path,
    ]));
    json(Path::new(&format!("{out}/summary.json")))
}
