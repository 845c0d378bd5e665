//! Output folders are transactions: a command that fails (out of space, a bad flag) leaves the
//! previous results byte for byte and names its partial folder; a successful one replaces the
//! folder as a whole; `--out` never replaces a folder of other files. Output files follow the
//! user's umask while the run's shared-memory files stay owner-only.

mod common;

use common::{json, partials, repo, short_scenario, RunGuard};
use std::collections::BTreeMap;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// How the spawned `platoon` runs: its umask and a file-size limit (an injected write error).
#[derive(Clone, Copy, Default)]
struct Env {
    umask: Option<libc::mode_t>,
    file_size_limit: Option<u64>,
}

fn command(args: &[&str], env: Env) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_platoon"));
    c.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
    // SAFETY: umask, setrlimit and signal are async-signal-safe and touch only the child.
    unsafe {
        c.pre_exec(move || {
            if let Some(m) = env.umask {
                libc::umask(m);
            }
            if let Some(bytes) = env.file_size_limit {
                // A write past the limit then fails with EFBIG instead of killing the process.
                libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
                let lim = libc::rlimit {
                    rlim_cur: bytes,
                    rlim_max: bytes,
                };
                if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
    c
}

fn platoon(args: &[&str], env: Env) -> Output {
    command(args, env)
        .output()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "exit {:?}: {}", o.status, stderr(o));
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// A fresh temporary folder, removed when dropped.
struct Temp(PathBuf);

impl Temp {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("platoon-outputs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap_or_else(|e| panic!("{e}"));
        Self(p)
    }
}

impl Drop for Temp {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A small tmpfs mounted for the test, unmounted (and its mount point removed) when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: PathBuf, size: &str) -> Option<Self> {
        std::fs::create_dir_all(&dir).ok()?;
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .stderr(Stdio::null())
            .status();
        match status {
            Ok(s) if s.success() => Some(Self(dir)),
            _ => {
                let _ = std::fs::remove_dir(&dir);
                None
            }
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let done = Command::new("umount").arg(&self.0).status();
        if !done.is_ok_and(|s| s.success()) {
            let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        }
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Every file below `dir` (relative path -> bytes), folders as empty entries.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Option<Vec<u8>>> {
    let mut out = BTreeMap::new();
    for (path, is_dir) in walk(dir) {
        let rel = path.strip_prefix(dir).unwrap_or(&path).to_path_buf();
        let bytes = (!is_dir).then(|| std::fs::read(&path).unwrap_or_default());
        out.insert(rel, bytes);
    }
    out
}

/// `dir` and everything below it, with whether each is a folder.
fn walk(dir: &Path) -> Vec<(PathBuf, bool)> {
    let mut out = vec![(dir.to_path_buf(), true)];
    let mut i = 0;
    while i < out.len() {
        let (p, is_dir) = out[i].clone();
        if is_dir {
            let mut entries: Vec<(PathBuf, bool)> = std::fs::read_dir(&p)
                .map(|r| {
                    r.flatten()
                        .map(|e| (e.path(), e.file_type().is_ok_and(|t| t.is_dir())))
                        .collect()
                })
                .unwrap_or_default();
            entries.sort();
            out.extend(entries);
        }
        i += 1;
    }
    out
}

fn mode(p: &Path) -> u32 {
    std::fs::symlink_metadata(p)
        .map(|m| m.permissions().mode() & 0o7777)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Every folder below (and including) `dir` has `dir_mode`, every file `file_mode`.
fn assert_modes(dir: &Path, file_mode: u32, dir_mode: u32) {
    let all = walk(dir);
    assert!(all.len() > 3, "{all:?}");
    for (p, is_dir) in all {
        let want = if is_dir { dir_mode } else { file_mode };
        assert_eq!(mode(&p), want, "{} is {:o}", p.display(), mode(&p));
    }
}

/// A first command succeeds into `out`; a second that cannot write (`second_env`) fails,
/// leaves `out` byte-identical and names its partial folder, which holds what it wrote.
fn failed_write_keeps_previous(out: &Path, args: &[&str], big: &Path, second_env: Env, why: &str) {
    let small_args: Vec<&str> = args.to_vec();
    let o = platoon(&small_args, Env::default());
    ok(&o);
    assert!(partials(out).is_empty(), "{:?}", partials(out));
    let before = snapshot(out);
    assert!(
        before.keys().any(|k| k.ends_with("summary.json")),
        "{before:?}"
    );
    let mut big_args = small_args.clone();
    let big = s(big);
    big_args[1] = &big;
    let o = platoon(&big_args, second_env);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(why), "{err}");
    let kept = partials(out);
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(err.contains(&s(&kept[0])), "{err}");
    assert!(err.contains("left as it was"), "{err}");
    assert!(!walk(&kept[0]).is_empty());
    assert!(snapshot(out) == before, "{} changed", out.display());
    let _ = std::fs::remove_dir_all(&kept[0]);
}

#[test]
fn a_write_error_keeps_the_previous_results_and_names_the_partial_folder() {
    let t = Temp::new("enospc");
    let small = short_scenario(&t.0, "case2", 1.0);
    let big = repo("config/thesis_case2.toml");
    let cases = |root: &Path, env: Env, why: &str| {
        let one = root.join("one");
        failed_write_keeps_previous(
            &one,
            &["sim", &s(&small), "--out", &s(&one)],
            &big,
            env,
            why,
        );
        let cmp = root.join("cmp");
        let args = [
            "sim",
            &s(&small),
            "--compare",
            "zero,observer",
            "--out",
            &s(&cmp),
        ];
        failed_write_keeps_previous(&cmp, &args, &big, env, why);
    };
    // Out of space for real: the thesis trajectory (about 4 MB) does not fit in 1 MB.
    match Tmpfs::mount(t.0.join("tmpfs"), "1m") {
        Some(fs) => cases(&fs.0, Env::default(), "No space left on device"),
        None => eprintln!("cannot mount a tmpfs here: only the injected write error is checked"),
    }
    // An injected write error (no mount needed): no file may grow past 512 KiB.
    let limited = Env {
        file_size_limit: Some(512 * 1024),
        ..Env::default()
    };
    cases(&t.0.join("rlimit"), limited, "File too large");
}

#[test]
fn out_that_holds_other_files_is_refused_and_left_alone() {
    let g = RunGuard::new("outrefuse");
    let t = Temp::new("refuse");
    let scn = short_scenario(&t.0.join("scenarios"), "no_attack", 1.0);
    let mine = t.0.join("mine");
    std::fs::create_dir_all(mine.join("sub")).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(mine.join("notes.txt"), "my notes").unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(mine.join("sub/data.csv"), "1,2").unwrap_or_else(|e| panic!("{e}"));
    let file = mine.join("notes.txt");
    let before = snapshot(&t.0);
    let scn = s(&scn);
    for out in [&mine, &file] {
        let out = s(out);
        let attempts: [Vec<&str>; 3] = [
            vec!["sim", &scn, "--out", &out],
            vec!["sim", &scn, "--compare", "zero,observer", "--out", &out],
            vec![
                "run",
                &scn,
                "--lockstep",
                "--run-id",
                &g.run_id,
                "--out",
                &out,
            ],
        ];
        for args in attempts {
            let o = platoon(&args, Env::default());
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert!(err.contains("--out"), "{err}");
        }
    }
    // Nothing changed, nothing was added (no partial folder either).
    assert!(snapshot(&t.0) == before, "{:?}", snapshot(&t.0).keys());
    // An empty folder may be replaced, but not while it is the current folder (or holds it).
    let here = t.0.join("here");
    std::fs::create_dir_all(here.join("below")).unwrap_or_else(|e| panic!("{e}"));
    let before = snapshot(&t.0);
    for (cwd, out) in [(&here, "."), (&here.join("below"), "..")] {
        let o = command(&["sim", &scn, "--out", out], Env::default())
            .current_dir(cwd)
            .output()
            .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("current folder"), "{}", stderr(&o));
    }
    assert!(snapshot(&t.0) == before, "{:?}", snapshot(&t.0).keys());
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn sim_outputs_follow_the_umask() {
    let t = Temp::new("simumask");
    let scn = short_scenario(&t.0.join("scenarios"), "no_attack", 1.0);
    for (umask, file_mode, dir_mode) in [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700)] {
        let env = Env {
            umask: Some(umask),
            ..Env::default()
        };
        let one = t.0.join(format!("one-{umask:o}"));
        ok(&platoon(&["sim", &s(&scn), "--out", &s(&one)], env));
        assert_modes(&one, file_mode, dir_mode);
        let cmp = t.0.join(format!("cmp-{umask:o}"));
        let args = [
            "sim",
            &s(&scn),
            "--compare",
            "zero,observer",
            "--out",
            &s(&cmp),
        ];
        ok(&platoon(&args, env));
        assert_modes(&cmp, file_mode, dir_mode);
        assert!(cmp.join("zero/summary.json").is_file() && cmp.join("compare.svg").is_file());
        assert!(partials(&one).is_empty() && partials(&cmp).is_empty());
    }
}

/// Files of the live run in /dev/shm and /tmp/iceoryx2 (and below listed folders) that are
/// group- or world-accessible; the count of those checked.
fn open_run_files(g: &RunGuard) -> (Vec<String>, usize) {
    let mut bad = Vec::new();
    let mut checked = 0;
    for f in g.leftovers() {
        for (p, _) in walk(&f) {
            // Files come and go while the run sets up and tears down.
            let Ok(m) = std::fs::symlink_metadata(&p) else {
                continue;
            };
            checked += 1;
            let m = m.permissions().mode() & 0o7777;
            if m & 0o077 != 0 {
                bad.push(format!("{} {m:o}", p.display()));
            }
        }
    }
    (bad, checked)
}

/// The emulator's outputs: umask 022 gives 0644/0755 while the shared-memory files stay
/// owner-only; a bad `--run-id` exits 2 and leaves the previous `processes/`; `sim` into the
/// emulator's folder replaces it as a whole; umask 077 gives 0600/0700.
#[test]
fn emulator_outputs_follow_the_umask_and_are_replaced_as_a_whole() {
    let g = RunGuard::new("outputs");
    let scn = short_scenario(&g.out.join("scenarios"), "no_attack", 3.0);
    let scn = s(&scn);
    let out = g.out.join("run");
    let open = Env {
        umask: Some(0o022),
        ..Env::default()
    };
    let args = [
        "run",
        &scn,
        "--speed",
        "4",
        "--run-id",
        &g.run_id,
        "--out",
        &s(&out),
    ];
    let child = command(&args, open)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
    // Once the run streams (the handshake and the launcher's chmod are behind it), every
    // file of the run is checked until the launcher exits.
    let stream = common::partial(&out, child.id()).join("processes/plant_trajectory.csv");
    let until = Instant::now() + Duration::from_secs(60);
    let mut streaming = false;
    let (mut bad, mut checked) = (Vec::new(), 0);
    let mut child = child;
    while child.try_wait().ok().flatten().is_none() && Instant::now() < until {
        let rows = std::fs::read_to_string(&stream).map_or(0, |t| t.lines().count());
        streaming |= rows > 20;
        if streaming {
            let (b, c) = open_run_files(&g);
            bad.extend(b);
            checked += c;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let o = child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("waiting for platoon: {e}"));
    ok(&o);
    assert!(checked > 0, "no file of the live run was seen");
    assert!(bad.is_empty(), "not owner-only: {bad:?}");
    assert!(partials(&out).is_empty(), "{:?}", partials(&out));
    assert_modes(&out, 0o644, 0o755);
    assert!(out.join("latency.csv").is_file() && out.join("processes/plant.json").is_file());

    // A bad run id is refused before the previous run folder is touched.
    let before = snapshot(&out);
    let bad_id = ["run", &scn, "--run-id", "bad id", "--out", &s(&out)];
    let o = platoon(&bad_id, open);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--run-id"), "{}", stderr(&o));
    assert!(snapshot(&out) == before, "the previous run folder changed");
    assert!(partials(&out).is_empty());

    // `sim` into the emulator's folder leaves none of the emulator's files.
    ok(&platoon(&["sim", &scn, "--out", &s(&out)], open));
    for gone in ["latency.csv", "latency.svg", "processes"] {
        assert!(
            !out.join(gone).exists(),
            "{gone} left from the emulator run"
        );
    }
    assert_eq!(json(&out.join("summary.json"))["engine"], "sim");

    let closed = Env {
        umask: Some(0o077),
        ..Env::default()
    };
    let out = g.out.join("run077");
    let args = [
        "run",
        &scn,
        "--lockstep",
        "--run-id",
        &g.run_id,
        "--out",
        &s(&out),
    ];
    ok(&platoon(&args, closed));
    assert_modes(&out, 0o600, 0o700);
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
