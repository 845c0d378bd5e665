//! The Python seat library (`python/platoon_seat`) in real runs: its reference seat in
//! lockstep equals the offline simulator, a SIGKILLed Python seat gets the brake fail-safe,
//! and a stopped one (SIGSTOP) is declared lost within `peer_timeout`.
//!
//! Needs a Python with `iceoryx2` and `platoon_seat` (`.ci/setup` installs them): the
//! interpreter is `$PLATOON_SEAT_PYTHON`, else `/tmp/platoon-seat-venv/bin/python` (the venv
//! `.ci/setup` makes) when it exists, else `python3`; the library is this work tree's
//! (`PYTHONPATH=python`). Without them each test says
//! `SKIPPED` on stderr and returns, except under CI (`CI` set), where that is a failure.

mod common;

use common::{json, partial, platoon, repo, short_scenario, RunGuard};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// One emulator run at a time (the real-time test measures liveness on a shared machine).
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The Python that has `iceoryx2` and `platoon_seat`, or `None` (with a SKIPPED line) when
/// there is none and this is not CI.
fn seat_python(test: &str) -> Option<PathBuf> {
    let venv = PathBuf::from("/tmp/platoon-seat-venv/bin/python");
    let python = std::env::var_os("PLATOON_SEAT_PYTHON")
        .map(PathBuf::from)
        .or_else(|| venv.exists().then_some(venv))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let ok = Command::new(&python)
        .args(["-c", "import iceoryx2, platoon_seat"])
        .env("PYTHONPATH", python_path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        return Some(python);
    }
    let why = format!(
        "`{} -c \"import iceoryx2, platoon_seat\"` failed (`bash .ci/setup` installs both \
         into /tmp/platoon-seat-venv; or set PLATOON_SEAT_PYTHON)",
        python.display()
    );
    assert!(std::env::var_os("CI").is_none(), "{test}: {why}");
    // Straight to the stream, past the test harness's capture: a skip must be seen.
    let _ = writeln!(std::io::stderr(), "SKIPPED python_seat::{test}: {why}");
    None
}

/// `PYTHONPATH` with the repository's `python/` first: the tests run the library of this
/// work tree, not a copy installed earlier.
fn python_path() -> std::ffi::OsString {
    let mut paths = vec![repo("python")];
    if let Some(old) = std::env::var_os("PYTHONPATH") {
        paths.extend(std::env::split_paths(&old));
    }
    std::env::join_paths(paths).unwrap_or_default()
}

/// A child killed (and reaped) when the test ends, also when it fails.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: plain kill(2) on a process this test started.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

/// `platoon run SCENARIO --external 2` with stderr piped.
fn launch(g: &RunGuard, scenario: &Path, extra: &[&str]) -> Proc {
    let child = Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(["run", &scenario.to_string_lossy(), "--external", "2"])
        .args(["--run-id", &g.run_id, "--out", &out(g).to_string_lossy()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
    Proc(child)
}

fn out(g: &RunGuard) -> PathBuf {
    g.out.join("run")
}

/// The launcher's seat file, once it is there.
fn seat_file(g: &RunGuard, launcher: &Proc) -> PathBuf {
    let path = partial(&out(g), launcher.0.id()).join("processes/seat-2.json");
    let until = Instant::now() + Duration::from_secs(30);
    while !path.exists() {
        assert!(Instant::now() < until, "no seat file {}", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
    path
}

/// A Python example in the seat, its output into `g.out/seat.log`.
fn start_seat(g: &RunGuard, python: &Path, example: &str, seat: &Path) -> Proc {
    let log = std::fs::File::create(g.out.join("seat.log")).unwrap_or_else(|e| panic!("{e}"));
    let err = log.try_clone().unwrap_or_else(|e| panic!("{e}"));
    let child = Command::new(python)
        .arg(repo(&format!("python/examples/{example}")))
        .env("PYTHONPATH", python_path())
        .args(["--seat", &seat.to_string_lossy()])
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {}: {e}", python.display()));
    Proc(child)
}

fn seat_log(g: &RunGuard) -> String {
    std::fs::read_to_string(g.out.join("seat.log")).unwrap_or_default()
}

/// Waits for a child with a bound; its exit code.
fn exit_within(p: &mut Proc, limit: Duration, what: &str) -> Option<i32> {
    let until = Instant::now() + limit;
    loop {
        match p.0.try_wait() {
            Ok(Some(status)) => return status.code(),
            Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(20)),
            other => panic!("{what} did not exit within {limit:?}: {other:?}"),
        }
    }
}

/// The launcher's stderr line by line, each with the instant it was read.
fn stderr_lines(p: &mut Proc) -> mpsc::Receiver<(Instant, String)> {
    let (tx, rx) = mpsc::channel();
    if let Some(err) = p.0.stderr.take() {
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send((Instant::now(), line)).is_err() {
                    break;
                }
            }
        });
    }
    rx
}

/// Waits until the plant has streamed `rows` control steps.
fn wait_rows(g: &RunGuard, launcher: &Proc, rows: usize) {
    let stream = partial(&out(g), launcher.0.id()).join("processes/plant_trajectory.csv");
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let lines = std::fs::read_to_string(&stream)
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if lines >= rows {
            return;
        }
        assert!(Instant::now() < until, "the run did not reach {rows} rows");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A short no-attack thesis scenario with `[emulator] peer_timeout` set, with predecessor
/// following (`pf`): under `plf` the thesis law has follower 3 track the leader as much as a
/// braking follower 2, and it runs into it (t = 6.07 s after a loss at 2.2 s), whoever
/// controls follower 2.
fn pf_scenario(g: &RunGuard, duration: f64, timeout: f64) -> PathBuf {
    let path = short_scenario(&g.out, "no_attack", duration);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{e}"));
    assert!(text.contains("topology = \"plf\""), "{text}");
    let text = text.replace("topology = \"plf\"", "topology = \"pf\"");
    let text = format!("{text}\n[emulator]\npeer_timeout = {timeout:?}\n");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn fault<'a>(summary: &'a serde_json::Value, process: &str) -> &'a serde_json::Value {
    summary["emulator"]["faults"]
        .as_array()
        .and_then(|f| f.iter().find(|f| f["process"] == process))
        .unwrap_or_else(|| panic!("no fault for {process}: {}", summary["emulator"]))
}

#[test]
fn reference_python_seat_in_lockstep_equals_the_simulator() {
    let Some(python) = seat_python("reference_python_seat_in_lockstep_equals_the_simulator") else {
        return;
    };
    let _serial = serial();
    let g = RunGuard::new("pyseat_lock");
    // Both DoS windows of case 1 ([0, 10) and from 16 s) within 20 s.
    let scn = short_scenario(&g.out, "case1", 20.0);
    let mut launcher = launch(&g, &scn, &["--lockstep"]);
    let seat_path = seat_file(&g, &launcher);
    let seat_json = json(&seat_path);
    assert_eq!(
        seat_json["services"]["sensor"]["name"],
        format!("{}/sensor/2", g.run_id)
    );
    assert_eq!(
        seat_json["services"]["command"]["payload"],
        "platoon_emu::Command.v1"
    );
    let mut seat = start_seat(&g, &python, "reference_seat.py", &seat_path);
    let seat_code = exit_within(&mut seat, Duration::from_secs(60), "the seat");
    let code = exit_within(&mut launcher, Duration::from_secs(60), "the launcher");
    assert_eq!(seat_code, Some(0), "seat log:\n{}", seat_log(&g));
    assert_eq!(code, Some(0), "seat log:\n{}", seat_log(&g));
    let sim = g.out.join("sim");
    let s = platoon(&[
        "sim",
        &scn.to_string_lossy(),
        "--out",
        &sim.to_string_lossy(),
    ]);
    assert!(s.status.success(), "{s:?}");
    let (a, b) = (
        csv_rows(&out(&g).join("trajectory.csv")),
        csv_rows(&sim.join("trajectory.csv")),
    );
    assert_eq!(a.len(), 2001 * 7 + 1, "six followers and the leader");
    assert_eq!(a.len(), b.len());
    assert_eq!(a[0], b[0]);
    let mut worst = 0.0f64;
    for (ra, rb) in a.iter().zip(&b).skip(1) {
        assert_eq!(
            (&ra[1], &ra[7]),
            (&rb[1], &rb[7]),
            "vehicle and mode: {ra:?} {rb:?}"
        );
        for (x, y) in ra.iter().zip(rb) {
            let (x, y) = (x.parse::<f64>(), y.parse::<f64>());
            if let (Ok(x), Ok(y)) = (x, y) {
                worst = worst.max((x - y).abs());
            }
        }
    }
    eprintln!("reference seat vs sim: largest difference {worst:e}");
    assert!(worst <= 1e-9, "largest difference {worst:e}");
    let summary = json(&out(&g).join("summary.json"));
    let emu = &summary["emulator"];
    assert_eq!(emu["missing_reports"], serde_json::json!([]), "{emu}");
    assert_eq!(emu["faults"], serde_json::json!([]), "{emu}");
    let report = emu["processes"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["process"] == "vehicle-2"))
        .unwrap_or_else(|| panic!("no vehicle-2 report: {emu}"));
    assert_eq!(report["counters"]["steps"], 2001, "{report}");
    assert_eq!(report["counters"]["invalid_packets"], 0, "{report}");
    // The seat's own latency, labelled as outside, beside the five built-in vehicles'.
    let latency = &summary["latency"];
    // The report is in place before the last command goes out (the launcher does not wait
    // for an outside seat), so the last step's compute time may miss it.
    let compute = latency["outside_vehicle_compute"]["samples"].as_u64();
    assert!(matches!(compute, Some(2000 | 2001)), "{latency}");
    assert_eq!(
        latency["outside_vehicle_wakeup"]["samples"], 2001,
        "{latency}"
    );
    assert_eq!(latency["vehicle_compute"]["samples"], 5 * 2001, "{latency}");
    assert!(
        latency["outside_v2v_pickup"]["samples"].as_u64() > Some(0),
        "{latency}"
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn a_killed_python_seat_gets_the_brake_fail_safe() {
    let Some(python) = seat_python("a_killed_python_seat_gets_the_brake_fail_safe") else {
        return;
    };
    let _serial = serial();
    let g = RunGuard::new("pyseat_kill");
    // Long enough for follower 2 to brake to a stop (15 m/s at 3 m/s²) after its loss.
    let scn = pf_scenario(&g, 12.0, 0.5);
    let mut launcher = launch(&g, &scn, &["--speed", "2"]);
    let lines = stderr_lines(&mut launcher);
    let seat_path = seat_file(&g, &launcher);
    let mut seat = start_seat(&g, &python, "reference_seat.py", &seat_path);
    wait_rows(&g, &launcher, 150);
    assert!(
        seat.0.try_wait().ok().flatten().is_none(),
        "the seat ended early:\n{}",
        seat_log(&g)
    );
    signal(&seat.0, libc::SIGKILL);
    let _ = seat.0.wait();
    let code = exit_within(&mut launcher, Duration::from_secs(60), "the launcher");
    let stderr: Vec<String> = lines.try_iter().map(|(_, l)| l).collect();
    let stderr = stderr.join("\n");
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("vehicle-2 lost"), "{stderr}");
    let summary = json(&out(&g).join("summary.json"));
    let f = fault(&summary, "vehicle-2");
    assert_eq!(f["action"], "brake", "{f}");
    assert!(f["step"].as_u64().unwrap_or(0) >= 150, "{f}");
    assert_eq!(summary["collision"], false, "{summary}");
    assert_eq!(
        csv_rows(&out(&g).join("trajectory.csv")).len(),
        1201 * 7 + 1,
        "the run goes on to the end"
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn a_stopped_python_seat_ends_the_lockstep_run_naming_seat_and_step() {
    let Some(python) =
        seat_python("a_stopped_python_seat_ends_the_lockstep_run_naming_seat_and_step")
    else {
        return;
    };
    let _serial = serial();
    let g = RunGuard::new("pyseat_stop");
    let timeout = 1.0;
    let scn = pf_scenario(&g, 12.0, timeout);
    let mut launcher = launch(&g, &scn, &["--lockstep"]);
    let lines = stderr_lines(&mut launcher);
    let seat_path = seat_file(&g, &launcher);
    let mut seat = start_seat(&g, &python, "reference_seat.py", &seat_path);
    wait_rows(&g, &launcher, 100);
    signal(&seat.0, libc::SIGSTOP);
    let stopped = Instant::now();
    let mut seen = Vec::new();
    let lost_at = loop {
        match lines.recv_timeout(Duration::from_secs(20)) {
            Ok((at, line)) if line.contains("vehicle-2 lost") => break at,
            Ok((_, line)) => seen.push(line),
            Err(e) => panic!("no loss of vehicle-2 ({e}); stderr:\n{}", seen.join("\n")),
        }
    };
    let after = lost_at.duration_since(stopped).as_secs_f64();
    eprintln!("stopped seat declared lost {after:.2} s after SIGSTOP (peer_timeout {timeout} s)");
    // Silence counts from the last heartbeat, at most 0.25 s before the stop.
    assert!(
        after >= timeout - 0.3,
        "lost after {after} s, before peer_timeout"
    );
    assert!(after <= timeout + 3.0, "lost only after {after} s");
    let code = exit_within(&mut launcher, Duration::from_secs(10), "the launcher");
    let ended = stopped.elapsed().as_secs_f64();
    assert_eq!(code, Some(1));
    assert!(
        ended <= timeout + 5.0,
        "the run ended {ended} s after the stop"
    );
    // Let go on, the seat finds the launcher gone (or reads its Stop) and stops by itself.
    signal(&seat.0, libc::SIGCONT);
    let seat_code = exit_within(&mut seat, Duration::from_secs(10), "the resumed seat");
    assert!(
        matches!(seat_code, Some(0 | 1)),
        "seat log:\n{}",
        seat_log(&g)
    );
    // An ended run is not committed: its outputs stay in the staging folder.
    assert!(!out(&g).exists());
    let summary = json(&partial(&out(&g), launcher.0.id()).join("summary.json"));
    let f = fault(&summary, "vehicle-2");
    assert_eq!(f["action"], "lockstep run stopped", "{f}");
    let step = f["step"].as_u64().unwrap_or(0);
    assert!(step >= 99, "{f}");
    let why = summary["emulator"]["ended_early"].as_str().unwrap_or("");
    assert!(
        why.contains("vehicle-2") && why.contains(&format!("step {step}")),
        "{why}"
    );
    assert_eq!(summary["emulator"]["complete"], false);
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

#[test]
fn a_paused_python_seat_catches_up_with_the_newest_sample() {
    let Some(python) = seat_python("a_paused_python_seat_catches_up_with_the_newest_sample") else {
        return;
    };
    let _serial = serial();
    let g = RunGuard::new("pyseat_pause");
    let scn = pf_scenario(&g, 6.0, 3.0);
    let mut launcher = launch(&g, &scn, &["--speed", "2"]);
    let seat_path = seat_file(&g, &launcher);
    let mut seat = start_seat(&g, &python, "reference_seat.py", &seat_path);
    wait_rows(&g, &launcher, 150);
    // 0.4 s at speed 2: 80 samples, of which the channel keeps the newest 4.
    signal(&seat.0, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(400));
    signal(&seat.0, libc::SIGCONT);
    let seat_code = exit_within(&mut seat, Duration::from_secs(60), "the seat");
    let code = exit_within(&mut launcher, Duration::from_secs(60), "the launcher");
    assert_eq!(seat_code, Some(0), "seat log:\n{}", seat_log(&g));
    assert_eq!(
        code,
        Some(0),
        "a pause shorter than peer_timeout is no loss"
    );
    let summary = json(&out(&g).join("summary.json"));
    let emu = &summary["emulator"];
    assert_eq!(emu["faults"], serde_json::json!([]), "{emu}");
    assert_eq!(emu["missing_reports"], serde_json::json!([]), "{emu}");
    let report = emu["processes"]
        .as_array()
        .and_then(|p| p.iter().find(|p| p["process"] == "vehicle-2"))
        .unwrap_or_else(|| panic!("no vehicle-2 report: {emu}"));
    let skipped = report["counters"]["skipped_samples"].as_u64().unwrap_or(0);
    eprintln!(
        "paused seat: {skipped} samples skipped, {} deadline misses",
        summary["deadline_misses"]
    );
    assert!(
        skipped >= 1,
        "the seat answered the newest sample only: {report}"
    );
    assert!(
        summary["deadline_misses"].as_u64().unwrap_or(0) >= 10,
        "{summary}"
    );
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// The seat library's histograms are the built-in ones: the same samples give the same V2
/// encoding byte for byte, so the launcher merges an outside seat's latency exactly.
#[test]
fn python_latency_histograms_encode_like_the_built_in_ones() {
    let Some(python) = seat_python("python_latency_histograms_encode_like_the_built_in_ones")
    else {
        return;
    };
    // Both sides of bucket edges, a repeat, the clamps at 1 ns and 60 s.
    let samples: [u64; 11] = [
        0,
        1,
        1500,
        2047,
        2048,
        4097,
        123_456,
        123_456,
        9_999_999,
        60_000_000_000,
        70_000_000_000,
    ];
    let list = samples.map(|s| s.to_string()).join(",");
    let script = format!(
        "from platoon_seat.latency import LatencyHistogram\n\
         h = LatencyHistogram()\n\
         for v in [{list}]: h.record_ns(v)\n\
         print(h.to_hex())\n"
    );
    let out = Command::new(&python)
        .args(["-c", &script])
        .env("PYTHONPATH", python_path())
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", python.display()));
    assert!(out.status.success(), "{out:?}");
    let mut built_in = platoon_emu::emulator::report::LatencyRecorder::new();
    for s in samples {
        built_in.record_ns(s);
    }
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        built_in.to_hex()
    );
}
