//! Process faults during `platoon run`, with real SIGKILLs: a lost vehicle gets its fail-safe,
//! a lost gate leaves every link stale, a lost plant stops the run with its outputs kept (in
//! the partial folder), a
//! killed launcher takes its children with it, and no shared-memory file outlives any of it.

mod common;

use common::{json, partials, short_scenario, RunGuard};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn launch(g: &RunGuard, scenario: &Path, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args([
            "run",
            &scenario.to_string_lossy(),
            "--run-id",
            &g.run_id,
            "--out",
            &g.out.join("run").to_string_lossy(),
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"))
}

/// Waits until the run has streamed `rows` control steps, then returns the pids of its processes.
fn pids_after(g: &RunGuard, rows: usize) -> BTreeMap<String, i32> {
    let until = Instant::now() + Duration::from_secs(60);
    let mut dir;
    loop {
        // A running launcher works in its staging folder beside `--out`.
        dir = partials(&g.out.join("run"))
            .pop()
            .unwrap_or_default()
            .join("processes");
        let lines = std::fs::read_to_string(dir.join("plant_trajectory.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if lines >= rows && dir.join("pids.json").exists() {
            break;
        }
        assert!(Instant::now() < until, "run did not reach {rows} steps");
        std::thread::sleep(Duration::from_millis(20));
    }
    let v = json(&dir.join("pids.json"));
    v.as_object()
        .map(|o| {
            o.iter()
                .filter_map(|(k, p)| Some((k.clone(), p.as_i64()? as i32)))
                .collect()
        })
        .unwrap_or_default()
}

fn kill9(pid: i32) {
    // SAFETY: plain kill(2) on a process this test started (through the launcher).
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
}

/// Stops `pid` for `pause` (SIGSTOP), then lets it go on (SIGCONT): a debugger or a VM stall.
fn pause(pid: i32, pause: Duration) {
    // SAFETY: plain kill(2) on a process this test started (through the launcher).
    unsafe {
        libc::kill(pid, libc::SIGSTOP);
    }
    std::thread::sleep(pause);
    // SAFETY: as above.
    unsafe {
        libc::kill(pid, libc::SIGCONT);
    }
}

fn alive(pid: i32) -> bool {
    // A zombie still has /proc/<pid>; its state is Z.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s.contains(") Z "))
        .unwrap_or(false)
}

fn finish(child: Child) -> (Option<i32>, String) {
    let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn rows(g: &RunGuard) -> Vec<Vec<String>> {
    rows_in(&g.out.join("run"))
}

fn rows_in(dir: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(dir.join("trajectory.csv"))
        .unwrap_or_default()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn fault_step(g: &RunGuard, process: &str) -> u64 {
    let s = json(&g.out.join("run/summary.json"));
    let faults = s["emulator"]["faults"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let f = faults
        .iter()
        .find(|f| f["process"] == process)
        .unwrap_or_else(|| panic!("no fault for {process} in {faults:?}"));
    assert!(f["time"].as_f64().is_some());
    f["step"].as_u64().unwrap_or(0)
}

#[test]
fn killed_vehicle_brakes_and_its_neighbours_degrade() {
    let g = RunGuard::new("killveh");
    let scn = short_scenario(&g.out, "no_attack", 6.0);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let pids = pids_after(&g, 150);
    kill9(pids["vehicle-3"]);
    let (code, stderr) = finish(child);
    assert_ne!(code, Some(0), "{stderr}");
    assert!(stderr.contains("vehicle-3"), "{stderr}");
    let k = fault_step(&g, "vehicle-3");
    let s = json(&g.out.join("run/summary.json"));
    assert_eq!(s["emulator"]["faults"][0]["action"], "brake");
    let all = rows(&g);
    assert_eq!(all.len(), 601 * 7, "the run goes on to the end");
    let at = |step: u64, v: &str| {
        all.iter()
            .find(|r| {
                r[1] == v && (r[0].parse::<f64>().unwrap_or(-1.0) * 100.0).round() as u64 == step
            })
            .cloned()
            .unwrap_or_default()
    };
    // Vehicle 3 brakes; vehicle 4 (which hears 3) is degraded a couple of steps later.
    let v3 = at(k + 5, "3");
    assert!(v3[5].parse::<f64>().unwrap_or(0.0) < 0.0, "{v3:?}");
    assert_eq!(at(k + 5, "4")[7], "1");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// A pause is lateness, not a loss: a vehicle, the gate, the plant and the launcher, each
/// stopped for `pause_for` (SIGSTOP, SIGCONT) in one real-time run, and the run still
/// completes with exit 0, every row written and no fault declared; a long pause shows up as
/// deadline misses.
fn paused_processes_resume(tag: &str, pause_for: Duration, misses: bool) {
    let g = RunGuard::new(tag);
    let scn = short_scenario(&g.out, "no_attack", 6.0);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let pids = pids_after(&g, 100);
    let mut pids = pids;
    // The launcher too (Ctrl-Z, then `fg`): the judge itself paused judges nobody.
    pids.insert("launcher".into(), child.id() as i32);
    let order = [
        ("vehicle-3", 200),
        ("launcher", 250),
        ("gate", 300),
        ("plant", 400),
    ];
    for (process, rows) in order {
        pids_after(&g, rows);
        pause(pids[process], pause_for);
    }
    let (code, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    assert_eq!(rows(&g).len(), 601 * 7, "the run goes on to the end");
    let s = json(&g.out.join("run/summary.json"));
    assert_eq!(s["emulator"]["faults"], serde_json::json!([]), "{stderr}");
    if misses {
        let counted = s["deadline_misses"].as_u64().unwrap_or(0);
        assert!(counted > 0, "a 1 s pause must miss deadlines: {counted}");
    }
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn processes_paused_50ms_resume_and_the_run_completes() {
    paused_processes_resume("pause50ms", Duration::from_millis(50), false);
}

#[test]
fn processes_paused_1s_resume_and_the_run_completes() {
    paused_processes_resume("pause1s", Duration::from_secs(1), true);
}

#[test]
fn killed_gate_leaves_every_link_stale() {
    let g = RunGuard::new("killgate");
    let scn = short_scenario(&g.out, "no_attack", 5.0);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let pids = pids_after(&g, 150);
    kill9(pids["gate"]);
    let (code, stderr) = finish(child);
    assert_ne!(code, Some(0), "{stderr}");
    let k = fault_step(&g, "gate");
    let all = rows(&g);
    assert_eq!(all.len(), 501 * 7);
    // Follower rows only: the leader's (vehicle 0) has no mode.
    let late: Vec<&Vec<String>> = all
        .iter()
        .filter(|r| r[1] != "0")
        .filter(|r| (r[0].parse::<f64>().unwrap_or(0.0) * 100.0).round() as u64 > k + 5)
        .collect();
    assert!(!late.is_empty());
    assert!(
        late.iter().all(|r| r[7] == "1"),
        "every follower degraded after the gate died"
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn killed_plant_stops_the_run_and_keeps_the_outputs() {
    let g = RunGuard::new("killplant");
    let scn = short_scenario(&g.out, "case2", 20.0);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let pids = pids_after(&g, 200);
    kill9(pids["plant"]);
    let started = Instant::now();
    let (code, stderr) = finish(child);
    assert_ne!(code, Some(0), "{stderr}");
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "stopped in bounded time"
    );
    assert!(stderr.contains("plant"), "{stderr}");
    // An early-ended run is not committed: `--out` stays absent, the partial folder is named.
    assert!(!g.out.join("run").exists());
    let kept = partials(&g.out.join("run"));
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(stderr.contains(&kept[0].display().to_string()), "{stderr}");
    let all = rows_in(&kept[0]);
    assert!(
        all.len() >= 150 * 7 && all.len() < 2001 * 7,
        "{} rows",
        all.len()
    );
    for (name, pid) in &pids {
        assert!(!alive(*pid), "{name} still running");
    }
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn killed_launcher_takes_its_children_and_clean_removes_the_files() {
    let g = RunGuard::new("killlaunch");
    let scn = short_scenario(&g.out, "case2", 30.0);
    let child = launch(&g, &scn, &[]);
    let pids = pids_after(&g, 100);
    kill9(child.id() as i32);
    let _ = finish(child);
    let until = Instant::now() + Duration::from_secs(10);
    while pids.values().any(|&p| alive(p)) && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(50));
    }
    for (name, pid) in &pids {
        assert!(!alive(*pid), "{name} outlived its launcher");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(["clean", "--run-id", &g.run_id])
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(out.status.success());
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn run_files_are_owner_only() {
    use std::os::unix::fs::PermissionsExt;
    let g = RunGuard::new("modes");
    let scn = short_scenario(&g.out, "case2", 4.0);
    let child = launch(&g, &scn, &[]);
    let _ = pids_after(&g, 100);
    let files = g.leftovers();
    assert!(!files.is_empty(), "a live run has files");
    for f in &files {
        let mode = std::fs::symlink_metadata(f)
            .map(|m| m.permissions().mode())
            .unwrap_or(0);
        if std::fs::symlink_metadata(f).is_ok() {
            assert_eq!(mode & 0o077, 0, "{} has mode {:o}", f.display(), mode);
        }
    }
    let (code, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn divergence_stops_the_emulator_with_vehicle_and_step() {
    let g = RunGuard::new("diverge");
    let text = std::fs::read_to_string(common::repo("config/thesis_no_attack.toml"))
        .unwrap_or_default()
        .replace("K = [-2.7386, -5.3068, -2.7725]", "K = [50.0, 50.0, 50.0]")
        .replace("duration = 65.0", "duration = 600.0");
    std::fs::create_dir_all(&g.out).unwrap_or_else(|e| panic!("{e}"));
    let scn = g.out.join("unstable.toml");
    std::fs::write(&scn, text).unwrap_or_else(|e| panic!("{e}"));
    let (code, stderr) = finish(launch(&g, &scn, &["--lockstep"]));
    assert_ne!(code, Some(0));
    assert!(
        stderr.contains("not finite") && stderr.contains("vehicle"),
        "{stderr}"
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// A scenario like `short_scenario`, with `[emulator] peer_timeout` set.
fn with_peer_timeout(g: &RunGuard, case: &str, duration: f64, timeout: f64) -> std::path::PathBuf {
    let path = short_scenario(&g.out, case, duration);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}"));
    let text = format!("{text}\n[emulator]\npeer_timeout = {timeout:?}\n");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// The liveness rule: a vehicle stopped (SIGSTOP) for longer than `peer_timeout` has sent
/// nothing for that long and is lost; the brake fail-safe, a fault, exit 1; the run goes on
/// to its end, and the vehicle, once it is let go on, stops itself.
#[test]
fn a_vehicle_silent_for_peer_timeout_is_lost() {
    let g = RunGuard::new("silentveh");
    let scn = with_peer_timeout(&g, "no_attack", 6.0, 0.5);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let pids = pids_after(&g, 150);
    pause(pids["vehicle-2"], Duration::from_secs(2));
    let (code, stderr) = finish(child);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("vehicle-2 lost") && stderr.contains("sent nothing for 0.5 s"),
        "{stderr}"
    );
    let k = fault_step(&g, "vehicle-2");
    assert!(k >= 150, "lost after the pause began, at step {k}");
    let s = json(&g.out.join("run/summary.json"));
    assert_eq!(s["emulator"]["faults"][0]["action"], "brake");
    assert_eq!(s["emulator"]["faults"].as_array().map(Vec::len), Some(1));
    assert_eq!(rows(&g).len(), 601 * 7, "the run goes on to the end");
    assert!(!alive(pids["vehicle-2"]), "the lost vehicle stopped");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// The plant silent for longer than `peer_timeout`: the run ends early, exit 1, with the
/// reason on stderr and in summary.json.
#[test]
fn a_plant_silent_for_peer_timeout_ends_the_run() {
    let g = RunGuard::new("silentplant");
    let scn = with_peer_timeout(&g, "no_attack", 20.0, 0.5);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let pids = pids_after(&g, 150);
    pause(pids["plant"], Duration::from_secs(2));
    let (code, stderr) = finish(child);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("run ended early (the plant was lost"),
        "{stderr}"
    );
    // Not committed: the summary is in the partial folder the message names.
    let kept = partials(&g.out.join("run"));
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(stderr.contains(&kept[0].display().to_string()), "{stderr}");
    let s = json(&kept[0].join("summary.json"));
    assert_eq!(s["emulator"]["complete"], false);
    assert!(
        s["emulator"]["ended_early"]
            .as_str()
            .is_some_and(|r| r.contains("plant")),
        "{s}"
    );
    for (name, pid) in &pids {
        assert!(!alive(*pid), "{name} still running");
    }
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// Forged control messages: another process of the same user joins the run's services and
/// tries to publish a `Done` as the plant and a `Stop` as the launcher. Each channel has
/// exactly one publisher, taken by its legitimate sender, so both attempts are refused and
/// the run completes as configured.
#[test]
fn forged_done_and_stop_are_refused() {
    use platoon_emu::ipc::{RunNode, RunPrefix, ServiceNames, PROCESS_PLANT};
    let g = RunGuard::new("forge");
    let scn = short_scenario(&g.out, "no_attack", 4.0);
    let child = launch(&g, &scn, &["--speed", "2"]);
    let _ = pids_after(&g, 50);
    let prefix = RunPrefix::new(&g.run_id).unwrap_or_else(|e| panic!("{e}"));
    let forger = RunNode::new(ServiceNames::new(prefix, 6), "forger")
        .unwrap_or_else(|e| panic!("forger node: {e}"));
    assert!(
        forger.control_up_sender(PROCESS_PLANT).is_err(),
        "a second publisher of the plant's Done channel"
    );
    assert!(
        forger.control_down_sender().is_err(),
        "a second publisher of the launcher's Stop channel"
    );
    assert!(
        forger.sensor_sender(1).is_err(),
        "a forged sensor publisher"
    );
    assert!(forger.v2v_down_sender(1).is_err(), "a forged V2V publisher");
    drop(forger);
    let (code, stderr) = finish(child);
    assert_eq!(code, Some(0), "{stderr}");
    let s = json(&g.out.join("run/summary.json"));
    assert_eq!(s["emulator"]["complete"], true);
    assert_eq!(rows(&g).len(), 401 * 7);
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// `--timeout`: the wall-clock limit stops the run, exit 1 with the reason, in bounded time.
#[test]
fn timeout_stops_the_run() {
    let g = RunGuard::new("timeout");
    let scn = short_scenario(&g.out, "no_attack", 30.0);
    let started = Instant::now();
    let (code, stderr) = finish(launch(&g, &scn, &["--timeout", "2"]));
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("timed out after 2 s (--timeout)"),
        "{stderr}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "{:?}",
        started.elapsed()
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
