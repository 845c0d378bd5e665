//! `platoon synth --maximize-tolerance` as a user runs it (two followers, strategy zero: a
//! few seconds): every grid point reported, the best one written back, bad flags refused.

use std::path::PathBuf;
use std::process::Command;

fn temp_dir(tag: &str) -> PathBuf {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    std::env::temp_dir().join(format!("platoon-codesign-{tag}-{}-{t}", std::process::id()))
}

const SCENARIO: &str = r#"
[scenario]
name = "codesign-test"
duration = 5.0
plant_dt = 0.002
control_dt = 0.01
stale_after = 1
[vehicle]
tau = 0.54
C = [[1.0, 1.0, 0.0]]
[platoon]
followers = 2
gap = 10.0
initial_positions = [-8.0, -21.0]
initial_speed = 15.0
topology = "plf"
[leader]
initial_speed = 15.0
[controller]
strategy = "zero"
[attack]
windows = [[1.0, 2.0]]
targets = "all"
"#;

#[test]
fn co_design_reports_every_point_and_writes_the_best() {
    let dir = temp_dir("run");
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let scn = dir.join("in.toml");
    std::fs::write(&scn, SCENARIO).unwrap_or_else(|e| panic!("{e}"));
    let best_toml = dir.join("best.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_platoon"))
        .arg("synth")
        .arg(&scn)
        .args(["--maximize-tolerance", "--frequency", "0.1", "--out"])
        .arg(dir.join("out"))
        .arg("--write-scenario")
        .arg(&best_toml)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("out/gains.json")).unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
    let points = v["points"].as_array().cloned().unwrap_or_default();
    // 3 |K| bounds x 2 |G| bounds x 3 decay targets, one radar pole set (zero does not read
    // the radar observer).
    assert_eq!(points.len(), 18, "{text}");
    assert!(points.iter().any(|p| p["decay_target"].is_null()));
    assert!(points
        .iter()
        .any(|p| p["decay_target"].as_f64() == Some(0.5)));
    assert_eq!(v["frequency"].as_f64(), Some(0.1));
    let f = |p: &serde_json::Value| p["f_max"].as_f64().unwrap_or(-1.0);
    let best = v["best"]
        .as_u64()
        .unwrap_or_else(|| panic!("no best: {text}")) as usize;
    assert!(points.iter().all(|p| f(p) <= f(&points[best])));
    assert!(f(&points[best]) > 0.0 && f(&points[best]) <= 1.0);
    // The written scenario carries the best point's K.
    let written = platoon_emu::config::load_scenario(&best_toml).unwrap_or_else(|e| panic!("{e}"));
    let k = points[best]["k"].as_array().cloned().unwrap_or_default();
    for (i, ki) in k.iter().enumerate() {
        assert!((written.k[i] - ki.as_f64().unwrap_or(f64::NAN)).abs() < 1e-12);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn co_design_flags_are_checked() {
    let dir = temp_dir("bad");
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let scn = dir.join("in.toml");
    std::fs::write(&scn, SCENARIO).unwrap_or_else(|e| panic!("{e}"));
    for args in [
        vec!["--frequency", "0.1"],
        vec!["--maximize-tolerance", "--frequency", "0"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_platoon"))
            .arg("synth")
            .arg(&scn)
            .args(&args)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(out.status.code(), Some(2), "{args:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
