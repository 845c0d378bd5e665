//! Run ids as a user meets them, with real processes: an id names exactly one set of files
//! (`X` never touches the live run `X1`), a live run holds a lock (a second run with its id
//! exits with code 3 naming the holder's PID), and `platoon clean` removes only a dead run's
//! own files, never other files with a similar name.

mod common;

use common::{json, short_scenario, RunGuard};
use platoon_emu::ipc::{CleanupGuard, RunPrefix};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// These tests overlap two runs on purpose; one test at a time keeps it at two.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A `platoon run` in the background; stopped with SIGTERM (the launcher then stops its
/// processes and removes its files) if the test ends before it does.
struct Launcher(Option<Child>);

impl Launcher {
    fn start(scenario: &Path, run_id: &str, out: &Path, speed: &str) -> Self {
        let child = Command::new(env!("CARGO_BIN_EXE_platoon"))
            .args(["run", &scenario.to_string_lossy(), "--run-id", run_id])
            .args(["--out", &out.to_string_lossy(), "--speed", speed])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
        Self(Some(child))
    }

    fn pid(&self) -> u32 {
        self.0.as_ref().map_or(0, Child::id)
    }

    fn finish(mut self) -> Output {
        let child = self.0.take().unwrap_or_else(|| panic!("finished twice"));
        child.wait_with_output().unwrap_or_else(|e| panic!("{e}"))
    }
}

impl Drop for Launcher {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            signal(child.id() as i32, libc::SIGTERM);
            let _ = child.wait();
        }
    }
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: plain kill(2) on a process this test started (directly or through the launcher).
    unsafe {
        libc::kill(pid, sig);
    }
}

fn alive(pid: i32) -> bool {
    // A zombie still has /proc/<pid>; its state is Z.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.contains(") Z "))
        .unwrap_or(false)
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let until = Instant::now() + limit;
    while !done() {
        assert!(Instant::now() < until, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until the run in `out` has streamed `rows` steps; returns its processes' PIDs.
fn running(out: &Path, rows: usize) -> Vec<i32> {
    // A running launcher works in its staging folder beside `out`.
    let dir = || {
        common::partials(out)
            .pop()
            .unwrap_or_default()
            .join("processes")
    };
    wait_for(
        &format!("{} to reach {rows} steps", out.display()),
        Duration::from_secs(30),
        || {
            let dir = dir();
            let lines = std::fs::read_to_string(dir.join("plant_trajectory.csv"))
                .map(|t| t.lines().count())
                .unwrap_or(0);
            lines >= rows && dir.join("pids.json").exists()
        },
    );
    json(&dir().join("pids.json"))
        .as_object()
        .map(|o| {
            o.values()
                .filter_map(|p| Some(p.as_i64()? as i32))
                .collect()
        })
        .unwrap_or_default()
}

/// Every file in /dev/shm and under /tmp/iceoryx2 whose name starts with `start`: found
/// independently of the library's naming rules.
fn files_starting_with(start: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, start: &str, recurse: bool, out: &mut Vec<PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
            if e.file_name().to_string_lossy().starts_with(start) {
                out.push(e.path());
            } else if recurse && is_dir {
                walk(&e.path(), start, true, out);
            }
        }
    }
    let mut out = Vec::new();
    walk(Path::new("/dev/shm"), start, false, &mut out);
    walk(Path::new("/tmp/iceoryx2"), start, true, &mut out);
    out.sort();
    out
}

fn lock_path(run_id: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/{run_id}.run.lock"))
}

fn clean(run_id: &str) -> String {
    let out = common::platoon(&["clean", "--run-id", run_id]);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "clean failed: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn assert_complete(out: &Output, dir: &Path) {
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = json(&dir.join("summary.json"));
    assert_eq!(summary["emulator"]["complete"], true, "{summary}");
}

#[test]
fn a_second_run_with_a_live_runs_id_exits_3_naming_its_pid() {
    let _serial = serial();
    let g = RunGuard::new("sameid");
    let scn = short_scenario(&g.out, "no_attack", 6.0);
    let first = Launcher::start(&scn, &g.run_id, &g.out.join("first"), "2");
    std::thread::sleep(Duration::from_millis(150));
    let lock = lock_path(&g.run_id);
    let pid = first.pid().to_string();
    wait_for("the first run's lock", Duration::from_secs(10), || {
        std::fs::read_to_string(&lock).is_ok_and(|t| t.trim() == pid)
    });
    let second = || {
        let started = Instant::now();
        let second = common::platoon(&[
            "run",
            &scn.to_string_lossy(),
            "--run-id",
            &g.run_id,
            "--out",
            &g.out.join("second").to_string_lossy(),
            "--speed",
            "2",
        ]);
        let took = started.elapsed();
        let stderr = String::from_utf8_lossy(&second.stderr).to_string();
        assert_eq!(second.status.code(), Some(3), "{stderr}");
        assert!(took < Duration::from_secs(5), "refused after {took:?}");
        assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
        assert!(stderr.contains(&format!("pid {pid}")), "{stderr}");
        assert!(stderr.contains(&g.run_id), "{stderr}");
        assert!(
            !g.out.join("second").exists() && common::partials(&g.out.join("second")).is_empty(),
            "the refused run wrote nothing"
        );
        (took, stderr)
    };
    // during the first run's start-up, and once it runs (its leftover removal, which
    // must spare its own lock file, is behind it then)
    let (took, stderr) = second();
    running(&g.out.join("first"), 10);
    let (took_running, _) = second();
    let out = first.finish();
    assert_complete(&out, &g.out.join("first"));
    println!(
        "second run refused in {:.3} s (start-up) and {:.3} s (running): {}",
        took.as_secs_f64(),
        took_running.as_secs_f64(),
        stderr.trim()
    );
    assert!(!lock.exists(), "the lock file goes with its run");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn run_id_x_and_clean_x_leave_the_live_run_x1_alone() {
    let _serial = serial();
    let g = RunGuard::new("prefix");
    let x = g.run_id.clone();
    let x1 = format!("{x}1");
    let _x1_files = CleanupGuard::new(RunPrefix::new(&x1).unwrap_or_else(|e| panic!("{e}")));
    let long = short_scenario(&g.out, "no_attack", 8.0);
    let short = short_scenario(&g.out, "no_attack", 1.0);
    let run_x1 = Launcher::start(&long, &x1, &g.out.join("x1"), "2");
    running(&g.out.join("x1"), 50);
    let before = files_starting_with(&format!("{x1}."));
    assert!(before.len() > 20, "X1 has its files: {before:?}");
    assert!(before.contains(&lock_path(&x1)), "X1 holds its lock");
    let missing = |when: &str| {
        let gone: Vec<&PathBuf> = before.iter().filter(|p| !p.exists()).collect();
        assert!(gone.is_empty(), "{when} removed X1's files: {gone:?}");
    };

    // `clean --run-id X` while X1 runs: nothing of X1 goes (X has no files at all).
    let said = clean(&x);
    missing("clean --run-id X");
    // `clean --run-id X1` while X1 runs: left alone, naming the launcher.
    let said1 = clean(&x1);
    assert!(
        said1.contains(&format!("{x1} (locked by pid {})", run_x1.pid())),
        "{said1}"
    );
    missing("clean --run-id X1");

    // `run --run-id X` starts (removing X's leftovers) and runs next to X1.
    let run_x = Launcher::start(&short, &x, &g.out.join("x"), "2");
    running(&g.out.join("x"), 1);
    missing("the start of run X");
    let out_x = run_x.finish();
    assert_complete(&out_x, &g.out.join("x"));
    missing("run X");

    let out_x1 = run_x1.finish();
    assert_complete(&out_x1, &g.out.join("x1"));
    println!(
        "X1 kept its {} files through `clean --run-id X` ({}), `clean --run-id X1` ({}) and run X",
        before.len(),
        said.trim(),
        said1.trim().replace('\n', "; ")
    );
    assert!(files_starting_with(&format!("{x1}.")).is_empty());
    assert!(files_starting_with(&format!("{x}.")).is_empty());
}

/// Files the test puts next to a run's; removed at the end, also on failure.
struct Foreign(Vec<PathBuf>);

impl Drop for Foreign {
    fn drop(&mut self) {
        for p in &self.0 {
            let _ = std::fs::remove_file(p);
        }
    }
}

#[test]
fn clean_removes_a_dead_runs_files_and_leaves_foreign_ones() {
    let _serial = serial();
    let g = RunGuard::new("dead");
    let x = g.run_id.clone();
    let foreign = Foreign(vec![
        PathBuf::from(format!("/dev/shm/{x}_not_ours")),
        PathBuf::from(format!("/dev/shm/{x}.not_ours")),
    ]);
    for p in &foreign.0 {
        std::fs::write(p, "someone else's\n").unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    }
    // A run whose launcher and processes all die at once (stopped first, so none cleans up).
    let scn = short_scenario(&g.out, "no_attack", 30.0);
    let run = Launcher::start(&scn, &x, &g.out.join("run"), "1");
    let launcher = run.pid() as i32;
    let mut pids = running(&g.out.join("run"), 20);
    pids.push(launcher);
    for &p in &pids {
        signal(p, libc::SIGSTOP);
    }
    for &p in &pids {
        signal(p, libc::SIGKILL);
    }
    let _ = run.finish();
    wait_for(
        "the run's processes to die",
        Duration::from_secs(10),
        || pids.iter().all(|&p| !alive(p)),
    );
    let dead = files_starting_with(&format!("{x}."));
    assert!(
        dead.contains(&lock_path(&x)),
        "the dead launcher's lock file: {dead:?}"
    );
    assert!(dead.len() > 20, "{dead:?}");

    let said = clean(&x);
    let removed = said.lines().next().unwrap_or_default();
    assert!(
        removed.split([' ', ',']).any(|w| w == x),
        "{x} cleaned: {said}"
    );
    assert!(
        said.contains(&format!("/dev/shm/{x}.not_ours")),
        "listed as skipped: {said}"
    );
    assert_eq!(
        files_starting_with(&format!("{x}.")),
        vec![PathBuf::from(format!("/dev/shm/{x}.not_ours"))],
        "only the foreign file is left"
    );
    for p in &foreign.0 {
        assert!(p.exists(), "{} was removed", p.display());
    }
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
    println!(
        "clean removed {} files of the dead run: {}",
        dead.len(),
        said.trim().replace('\n', "; ")
    );
}
