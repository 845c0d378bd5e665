//! A killed launcher takes its busy-polling children with it. In its own test binary: the
//! spinning processes (a core each) would starve the other emulator tests on two cores.

mod common;

use common::{partials, RunGuard};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn alive(pid: i32) -> bool {
    // A zombie still has /proc/<pid>; its state is Z.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.contains(") Z "))
        .unwrap_or(false)
}

#[test]
fn busy_polling_children_exit_when_their_launcher_is_killed() {
    let g = RunGuard::new("orphans");
    // Two followers: four spinning processes.
    let text = std::fs::read_to_string(common::repo("config/thesis_no_attack.toml"))
        .unwrap_or_else(|e| panic!("{e}"))
        .replace("followers = 6", "followers = 2")
        .replace(
            "initial_positions = [-7.0, -15.0, -35.0, -44.0, -57.0, -68.0]",
            "initial_positions = [-7.0, -15.0]",
        );
    std::fs::create_dir_all(&g.out).unwrap_or_else(|e| panic!("{e}"));
    let scn = g.out.join("two.toml");
    std::fs::write(&scn, text).unwrap_or_else(|e| panic!("{e}"));
    let out = g.out.join("run");
    let mut launcher = Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(["run", &scn.to_string_lossy(), "--busy-poll", "--run-id"])
        .arg(&g.run_id)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
    // Wait until the run is stepping, then read its processes' PIDs.
    let until = Instant::now() + Duration::from_secs(60);
    let pids = loop {
        let dir = partials(&out).pop().unwrap_or_default().join("processes");
        let rows = std::fs::read_to_string(dir.join("plant_trajectory.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if rows >= 50 {
            let text = std::fs::read_to_string(dir.join("pids.json")).unwrap_or_default();
            let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
            let pids: Vec<i32> = v
                .as_object()
                .map(|o| {
                    o.values()
                        .filter_map(|p| Some(p.as_i64()? as i32))
                        .collect()
                })
                .unwrap_or_default();
            if pids.len() == 4 {
                break pids;
            }
        }
        assert!(Instant::now() < until, "the run did not reach 50 steps");
        std::thread::sleep(Duration::from_millis(20));
    };
    let _ = launcher.kill(); // SIGKILL: no clean-up by the launcher
    let _ = launcher.wait();
    let until = Instant::now() + Duration::from_secs(10);
    while pids.iter().any(|&p| alive(p)) && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    let orphans: Vec<i32> = pids.iter().copied().filter(|&p| alive(p)).collect();
    for &p in &orphans {
        // SAFETY: kill(2) on a process this test started (through the launcher).
        unsafe {
            libc::kill(p, libc::SIGKILL);
        }
    }
    assert!(
        orphans.is_empty(),
        "children outlived their launcher: {orphans:?}"
    );
    let cleaned = common::platoon(&["clean", "--run-id", &g.run_id]);
    assert!(cleaned.status.success());
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
