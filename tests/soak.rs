//! `platoon bench soak`: a bounded duration, and a short soak's per-second series.

mod common;

use common::{platoon, RunGuard};

#[test]
fn soak_duration_is_checked() {
    for bad in ["0", "-3", "86401", "nan"] {
        let flag = format!("--duration={bad}");
        let out = platoon(&["bench", "soak", &flag, "--out", "/nonexistent/x"]);
        assert_eq!(out.status.code(), Some(2), "--duration {bad}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("--duration"), "--duration {bad}: {stderr}");
    }
}

#[test]
fn a_short_soak_writes_one_line_per_second_and_its_figure() {
    let g = RunGuard::new("soak");
    let out = g.out.join("soak");
    let run = platoon(&[
        "bench",
        "soak",
        "--duration",
        "2",
        "--followers",
        "3",
        "--out",
        &out.to_string_lossy(),
    ]);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert_eq!(
        run.status.code(),
        Some(0),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(stdout.contains("deadline misses:") && stdout.contains("of 6000 commands"));
    let csv = std::fs::read_to_string(out.join("soak.csv")).unwrap_or_default();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(
        lines[0].starts_with("second,samples,p50_us,p99_us"),
        "{csv}"
    );
    for (i, line) in lines[1..].iter().enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells[0], i.to_string(), "{csv}");
        let samples: u64 = cells[1].parse().unwrap_or(0);
        // Timing-free: at least one answered command per second (a loaded machine misses many).
        assert!(samples > 0, "{csv}");
        let p50: f64 = cells[2].parse().unwrap_or(f64::NAN);
        let p99: f64 = cells[3].parse().unwrap_or(f64::NAN);
        assert!(p50 > 0.0 && p50 <= p99, "{csv}");
    }
    let svg = std::fs::read_to_string(out.join("soak.svg")).unwrap_or_default();
    assert!(svg.contains("by cause") && svg.contains("vehicle_late"));
    assert!(out.join("run/summary.json").exists());
}
