//! Every file in `tests/bad_input/` is malformed: `platoon sim` must exit with code 2 and a
//! message naming the file and the key (the file's first line says what to expect), no panic.

mod common;

use std::path::Path;
use std::process::Command;

#[test]
fn malformed_scenarios_are_rejected_clearly() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad_input");
    let mut checked = 0;
    let mut failures = Vec::new();
    let mut entries: Vec<_> = std::fs::read_dir(&dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    entries.sort();
    let out_dir = std::env::temp_dir().join(format!("platoon-bad-input-{}", std::process::id()));
    for path in entries
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
    {
        let text = std::fs::read(path).unwrap_or_default();
        let first = String::from_utf8_lossy(&text)
            .lines()
            .next()
            .unwrap_or("")
            .to_string();
        let expect = first.trim_start_matches("# expect:").trim().to_string();
        assert!(
            !expect.is_empty(),
            "{} has no `# expect:` line",
            path.display()
        );
        let out = Command::new(env!("CARGO_BIN_EXE_platoon"))
            .arg("sim")
            .arg(path)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
        let stderr = String::from_utf8_lossy(&out.stderr);
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        if out.status.code() != Some(2) || stderr.contains("panicked") {
            failures.push(format!("{name}: exit {:?}, stderr {stderr}", out.status));
        } else if !stderr.contains(&name) {
            failures.push(format!("{name}: message does not name the file: {stderr}"));
        } else if !stderr.contains(&expect) {
            failures.push(format!("{name}: expected `{expect}` in: {stderr}"));
        }
        checked += 1;
    }
    let _ = std::fs::remove_dir_all(&out_dir);
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert!(checked >= 30, "only {checked} malformed files");
}

/// `platoon run` refuses plant and control rates its real-time clock cannot serve, naming the
/// flag (or the key when the file sets the rate), within seconds and before starting any
/// process (no `processes/` folder appears).
#[test]
fn run_refuses_rates_the_clock_cannot_serve() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = root.join("config/thesis_case2.toml");
    let fast_file = root.join("tests/bad_input/plant_steps_too_many.toml");
    let out = std::env::temp_dir().join(format!("platoon-bad-rate-{}", std::process::id()));
    let cases = [
        (
            &scenario,
            vec!["--plant-rate", "1e12"],
            "key `--plant-rate`: 1e12 Hz",
        ),
        (
            &scenario,
            vec!["--control-rate", "1e6"],
            "key `--control-rate`: 1000000 Hz",
        ),
        (
            &fast_file,
            vec![],
            "key `scenario.plant_dt`: 1e-7 s (10000000 Hz)",
        ),
        // 1 kHz plant, fine at real time, but not a hundred and fifty times faster
        (
            &scenario,
            vec!["--speed", "150"],
            "key `--speed`: 150 (the 1000 Hz of scenario.plant_dt run at 150000 Hz)",
        ),
        (&scenario, vec!["--timeout", "0"], "--timeout must be in (0"),
    ];
    for (file, flags, expect) in cases {
        let started = std::time::Instant::now();
        let o = Command::new(env!("CARGO_BIN_EXE_platoon"))
            .arg("run")
            .arg(file)
            .args(&flags)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap_or_else(|e| panic!("cannot start platoon: {e}"));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flags:?}: {err}");
        assert!(
            err.contains(expect),
            "{flags:?}: expected `{expect}` in {err}"
        );
        assert!(started.elapsed().as_secs() < 10, "{flags:?}");
        assert!(
            !out.join("processes").exists() && common::partials(&out).is_empty(),
            "{flags:?}: a process was started"
        );
    }
    let _ = std::fs::remove_dir_all(&out);
}
