//! `platoon bench` as a user runs it: a short ipc and sim bench, the structure of bench.json,
//! and no iceoryx2 file of the run left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_platoon")
}

fn temp_dir(tag: &str) -> PathBuf {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    std::env::temp_dir().join(format!(
        "platoon-bench-test-{tag}-{}-{t}",
        std::process::id()
    ))
}

/// Every entry below `dir` (recursively) whose name starts with `prefix`.
fn files_with_prefix(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if e.file_name().to_string_lossy().starts_with(prefix) {
            out.push(p.clone());
        }
        if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            files_with_prefix(&p, prefix, out);
        }
    }
}

fn entries(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("bench.json")).unwrap_or_default();
    match serde_json::from_str::<serde_json::Value>(&text) {
        Ok(serde_json::Value::Array(v)) => v,
        other => panic!("bench.json is not a list: {other:?}"),
    }
}

/// `bench-meta.json` of a bench's output folder (null when absent or not JSON).
fn meta(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("bench-meta.json")).unwrap_or_default())
        .unwrap_or_default()
}

/// The list under `key` of a JSON object (empty when absent).
fn list(v: &serde_json::Value, key: &str) -> Vec<serde_json::Value> {
    v.get(key)
        .and_then(|r| r.as_array())
        .cloned()
        .unwrap_or_default()
}

fn num(e: &serde_json::Value, key: &str) -> f64 {
    e.get(key)
        .and_then(|v| v.as_f64())
        .unwrap_or_else(|| panic!("{key} missing in {e}"))
}

fn check_rows(rows: &[serde_json::Value], samples: f64) {
    for e in rows {
        assert!(e.get("name").and_then(|n| n.as_str()).is_some(), "{e}");
        let p = ["p50_us", "p90_us", "p99_us", "p999_us", "max_us"].map(|k| num(e, k));
        assert!(p[0] > 0.0, "{e}");
        assert!(
            p.windows(2).all(|w| w[0] <= w[1]),
            "percentiles out of order: {e}"
        );
        assert_eq!(num(e, "samples"), samples, "{e}");
        assert!(num(e, "cpu_us_per_op") > 0.0, "{e}");
    }
}

#[test]
fn ipc_bench_writes_results_and_leaves_no_shared_memory() {
    let out = temp_dir("ipc");
    let only = "emulator/blocking/56B/none,iceoryx2-waitset/blocking/64B/none,unix-dgram/blocking/64B/none";
    let running = Command::new(exe())
        .args([
            "bench",
            "ipc",
            "--samples",
            "200",
            "--warmup",
            "50",
            "--only",
            only,
        ])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("running platoon: {e}"));
    let pid = running.id();
    let child = running
        .wait_with_output()
        .unwrap_or_else(|e| panic!("waiting for platoon: {e}"));
    let stdout = String::from_utf8_lossy(&child.stdout);
    assert!(
        child.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&child.stderr)
    );
    let rows = entries(&out);
    let ids: Vec<&str> = rows
        .iter()
        .filter_map(|e| e.get("id").and_then(|v| v.as_str()))
        .collect();
    assert_eq!(ids, only.split(',').collect::<Vec<_>>());
    let names: Vec<&str> = rows
        .iter()
        .filter_map(|e| e.get("name").and_then(|v| v.as_str()))
        .collect();
    assert_eq!(names, ["emulator", "iceoryx2-waitset", "unix-dgram"]);
    check_rows(&rows, 200.0);
    let meta = meta(&out);
    let ratios = list(&meta, "ratios");
    assert_eq!(
        ratios.len(),
        2,
        "emulator/raw and iceoryx2/unix ratios: {meta}"
    );
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap_or_default();
    assert!(
        md.contains("| emulator/blocking/56B/none |") && md.contains("load average"),
        "{md}"
    );
    assert!(stdout.contains("Ratios (same run)"), "{stdout}");

    // Every iceoryx2 prefix of the run starts with pe_<pid of the bench process in hex>x.
    let prefix = format!("pe_{pid:x}x");
    let mut left = Vec::new();
    files_with_prefix(Path::new("/dev/shm"), &prefix, &mut left);
    files_with_prefix(Path::new("/tmp/iceoryx2"), &prefix, &mut left);
    assert!(left.is_empty(), "files of the run left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn sim_bench_writes_results() {
    let out = temp_dir("sim");
    let status = Command::new(exe())
        .args([
            "bench",
            "sim",
            "--samples",
            "3",
            "--only",
            "sim-thesis,sim-every-rule-kind,sim-n10",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap_or_else(|e| panic!("running platoon: {e}"));
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let rows = entries(&out);
    let names: Vec<&str> = rows
        .iter()
        .filter_map(|e| e.get("name").and_then(|v| v.as_str()))
        .collect();
    assert_eq!(names, ["sim-thesis", "sim-every-rule-kind", "sim-n10"]);
    check_rows(&rows, 3.0);
    // The every-kind row is compared with the thesis row against its target.
    let meta = std::fs::read_to_string(out.join("bench-meta.json")).unwrap_or_default();
    let meta: serde_json::Value = serde_json::from_str(&meta).unwrap_or_default();
    let ratio = meta["ratios"]
        .as_array()
        .and_then(|r| r.iter().find(|x| x["numerator"] == "sim-every-rule-kind"))
        .unwrap_or_else(|| panic!("no every-kind ratio in {meta}"));
    assert_eq!(ratio["denominator"], "sim-thesis");
    assert_eq!(ratio["target"], 1.5);
    assert!(num(ratio, "value") > 0.0, "{ratio}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn unknown_variant_is_a_usage_error() {
    let out = temp_dir("usage");
    let status = Command::new(exe())
        .args(["bench", "ipc", "--only", "carrier-pigeon"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap_or_else(|e| panic!("running platoon: {e}"));
    assert_eq!(status.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&status.stderr).contains("carrier-pigeon"));
    assert!(!out.exists());
}

#[test]
fn loop_bench_judges_the_emulator_apart_from_the_machine() {
    let out = temp_dir("loop");
    let child = Command::new(exe())
        .args(["bench", "loop", "--duration", "0.5", "--only", "default"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap_or_else(|e| panic!("running platoon: {e}"));
    let stdout = String::from_utf8_lossy(&child.stdout);
    assert!(
        child.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&child.stderr)
    );
    let meta = meta(&out);
    let targets = list(&meta, "targets");
    let target = |what: &str| {
        targets
            .iter()
            .find(|t| t["what"] == what)
            .unwrap_or_else(|| panic!("no target {what:?} in {meta}"))
            .clone()
    };
    let stalls = target("default: misses not caused by machine stalls");
    assert_eq!(stalls["limit"], 0.01, "{stalls}");
    let cpu = target("default: CPU of every process (1 kHz aim)");
    assert!(num(&cpu, "value") > 0.0 && cpu["limit"] == 15.0, "{cpu}");
    for path in ["control_loop", "control_loop_unstalled"] {
        let t = target(&format!("default: {path} p99 (1 kHz aim)"));
        assert_eq!(t["limit"], 120.0, "{t}");
    }
    // The answers the machine did not hold are some of all answers.
    let rows = entries(&out);
    let samples = |id: &str| {
        rows.iter()
            .find(|e| e["id"] == id)
            .map(|e| num(e, "samples"))
            .unwrap_or_else(|| panic!("no row {id}"))
    };
    let (all, unstalled) = (
        samples("default/control_loop"),
        samples("default/control_loop_unstalled"),
    );
    assert!(unstalled > 0.0 && unstalled <= all, "{unstalled} of {all}");
    // The machine's floor ran beside it: the vehicles woke at the ticks (at most one wake-up
    // per vehicle and tick; a loaded machine may drop some), and its CPU is compared with the
    // emulator's.
    let floor = samples("default/floor_vehicle_wakeup");
    assert!(
        (0.5 * 6.0 * 500.0..=6.0 * 500.0).contains(&floor),
        "floor wake-ups {floor}"
    );
    let ratio = meta["ratios"]
        .as_array()
        .and_then(|r| {
            r.iter()
                .find(|r| r["denominator"] == "default/floor_vehicle_wakeup")
        })
        .unwrap_or_else(|| panic!("no floor ratio in {meta}"));
    assert!(num(ratio, "value") > 0.0, "{ratio}");
    let _ = std::fs::remove_dir_all(&out);
}
