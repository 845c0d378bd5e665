//! A full or closed standard output never panics `platoon`: the output files are completed,
//! a full stdout is reported with exit 1, a closed pipe is a quiet exit.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn sim_command(out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_platoon"));
    c.arg("sim")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml"))
        .args(["--compare", "zero,observer", "--out"])
        .arg(out);
    c
}

fn out_dir(tag: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("platoon-stdout-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

fn complete(out: &Path) -> bool {
    ["compare.svg", "zero/summary.json", "observer/summary.json"]
        .iter()
        .all(|f| out.join(f).exists())
}

#[test]
fn full_stdout_is_an_error_not_a_panic() {
    let out = out_dir("full");
    let Ok(full) = std::fs::File::create("/dev/full") else {
        return; // no /dev/full on this system: nothing to check
    };
    let res = sim_command(&out)
        .stdout(full)
        .output()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("writing to standard output"), "{stderr}");
    assert!(complete(&out), "the output files are completed");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn closed_pipe_is_a_quiet_exit() {
    let out = out_dir("pipe");
    let mut child = sim_command(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
    // The reader goes away before the first line, as `| head -0` would.
    drop(child.stdout.take());
    let res = child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("waiting for platoon: {e}"));
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(0), "{stderr}");
    assert!(stderr.is_empty(), "{stderr}");
    assert!(complete(&out), "the output files are completed");
    let _ = std::fs::remove_dir_all(&out);
}
