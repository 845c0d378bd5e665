//! `platoon bench soak`: the 1 kHz emulator (the loop bench's scenario: thesis, no attack, N
//! followers) for S seconds, and its per-second series: the control loop's p50 and p99 and
//! the deadline misses by cause (`soak.csv`, `soak.svg`), so a long run shows when it missed
//! and why (docs/benchmarks.md).

use super::cycle::scenario_text;
use super::BenchError;
use crate::emulator::launcher::{self, EmulatorRun, RunOptions};
use crate::emulator::report::ProcessReport;
use crate::emulator::{report_path, Role};
use crate::output::latency_figure::TimelineSecond;
use crate::output::plot::{self, Panel, Series, Shading};
use crate::output::{write_text, MissCauses};
use std::path::{Path, PathBuf};

/// Longest soak accepted (s): a day.
pub const MAX_SOAK_S: f64 = 86_400.0;

/// Header of `soak.csv`.
pub const SOAK_HEADER: &str =
    "second,samples,p50_us,p99_us,max_us,misses_stall,misses_vehicle_late,misses_gate_late,misses_other";

/// What `platoon bench soak` was asked to do.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// Output folder: the emulator run in `run/`, then `soak.csv` and `soak.svg`.
    pub out: PathBuf,
    /// Number of followers N.
    pub followers: usize,
    /// Emulated (= wall) seconds.
    pub duration_s: f64,
    /// `--pin`: CPU affinity for every process.
    pub pin: bool,
    /// `--fifo`: SCHED_FIFO priority for every process.
    pub fifo: Option<i32>,
}

/// A finished soak: the run's summary figures and its per-second series.
#[derive(Debug, Clone)]
pub struct Soak {
    /// The emulator run.
    pub run: EmulatorRun,
    /// One entry per second: the plant's timeline with the gate's late packets merged in.
    pub seconds: Vec<TimelineSecond>,
    /// The misses by cause over the run.
    pub misses: MissCauses,
}

/// Checks the options: `--duration` in (0, [`MAX_SOAK_S`]], `--followers` 1..=max.
pub fn check_options(opts: &SoakOptions) -> Result<(), BenchError> {
    if !(opts.duration_s.is_finite() && opts.duration_s > 0.0 && opts.duration_s <= MAX_SOAK_S) {
        return Err(BenchError::Usage(format!(
            "--duration must be more than 0 and at most {MAX_SOAK_S} s, got {}",
            opts.duration_s
        )));
    }
    let max = crate::config::MAX_FOLLOWERS;
    if opts.followers == 0 || opts.followers > max {
        return Err(BenchError::Usage(format!(
            "--followers must be 1..={max}, got {}",
            opts.followers
        )));
    }
    Ok(())
}

/// Runs the soak and writes `soak.csv` and `soak.svg` into `opts.out`.
pub fn soak(opts: &SoakOptions) -> Result<Soak, BenchError> {
    check_options(opts)?;
    let write_err = |path: &Path, e: &dyn std::fmt::Display| BenchError::Write {
        path: path.display().to_string(),
        reason: e.to_string(),
    };
    std::fs::create_dir_all(&opts.out).map_err(|e| write_err(&opts.out, &e))?;
    let scenario = opts.out.join("soak-scenario.toml");
    let text = scenario_text(opts.followers, opts.duration_s.max(0.001))?;
    std::fs::write(&scenario, text).map_err(|e| write_err(&scenario, &e))?;
    let run = launcher::run(&run_options(opts, scenario)).map_err(BenchError::Emulator)?;
    let run_dir = run.out.join("processes");
    let read = |role: Role| ProcessReport::read(&report_path(&run_dir, &role.name())).ok();
    let plant = read(Role::Plant).map(|r| r.timeline).unwrap_or_default();
    let gate = read(Role::Gate).map(|r| r.timeline).unwrap_or_default();
    let seconds = merge_gate(plant, &gate);
    let misses = run
        .summary
        .emulator
        .as_ref()
        .and_then(|e| e.misses.clone())
        .unwrap_or_default();
    let deadline_us = run.scenario.timing.control_dt * 1e6;
    let out_err = |e: crate::output::OutputError| write_err(&opts.out, &e);
    write_text(&opts.out, "soak.csv", &csv(&seconds)).map_err(out_err)?;
    write_text(&opts.out, "soak.svg", &figure(&seconds, deadline_us)).map_err(out_err)?;
    Ok(Soak {
        run,
        seconds,
        misses,
    })
}

/// The emulator run of a soak: real time, default waits unless `--pin`/`--fifo`.
fn run_options(opts: &SoakOptions, scenario: PathBuf) -> RunOptions {
    RunOptions {
        scenario,
        out: opts.out.join("run"),
        set: Default::default(),
        strategy: None,
        lockstep: false,
        control_rate: None,
        plant_rate: None,
        speed: 1.0,
        busy_poll: false,
        pin: opts.pin,
        fifo: opts.fifo,
        run_id: None,
        external: Vec::new(),
        seat_wait: None,
        progress: true,
        timeout: None,
    }
}

/// The plant's seconds with the gate's late packets of the same second.
pub fn merge_gate(mut plant: Vec<TimelineSecond>, gate: &[TimelineSecond]) -> Vec<TimelineSecond> {
    for s in &mut plant {
        s.gate_late = gate
            .iter()
            .find(|g| g.second == s.second)
            .map_or(0, |g| g.gate_late);
    }
    plant
}

/// `soak.csv`: one line per second (empty cells for a second without samples).
pub fn csv(seconds: &[TimelineSecond]) -> String {
    let opt = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
    let mut csv = format!("{SOAK_HEADER}\n");
    for s in seconds {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            s.second,
            s.samples,
            opt(s.p50_us),
            opt(s.p99_us),
            opt(s.max_us),
            s.misses_stall,
            s.misses_vehicle_late,
            s.gate_late,
            s.misses_other
        ));
    }
    csv
}

/// `soak.svg`: the control loop's p50, p99 and max per second against the deadline, and the
/// misses per second by cause (the seconds with a command miss shaded in both).
pub fn figure(seconds: &[TimelineSecond], deadline_us: f64) -> String {
    let at = |s: &TimelineSecond, v: f64| (s.second as f64 + 0.5, v);
    let line = |label: &str, f: &dyn Fn(&TimelineSecond) -> f64| Series {
        label: label.into(),
        points: seconds.iter().map(|s| at(s, f(s))).collect(),
    };
    let nan = |v: Option<f64>| v.unwrap_or(f64::NAN);
    let shading = vec![Shading {
        label: "deadline misses".into(),
        colour: "#d62728",
        intervals: seconds
            .iter()
            .filter(|s| s.deadline_misses > 0)
            .map(|s| (s.second as f64, s.second as f64 + 1.0))
            .collect(),
    }];
    let x_range = Some((0.0, seconds.len().max(1) as f64));
    let latency = Panel {
        title: "control_loop per second".into(),
        x_label: "time t (s)".into(),
        y_label: "latency (µs, log scale)".into(),
        series: vec![
            line("p50", &|s| nan(s.p50_us)),
            line("p99", &|s| nan(s.p99_us)),
            line("max", &|s| nan(s.max_us)),
        ],
        shading: shading.clone(),
        log_y: true,
        hlines: vec![(deadline_us, format!("deadline {deadline_us} µs"))],
        x_range,
        markers: true,
        ..Panel::default()
    };
    let count = |v: u64| v as f64;
    let misses = Panel {
        title: "deadline misses per second, by cause".into(),
        x_label: "time t (s)".into(),
        y_label: "misses".into(),
        series: vec![
            line("stall", &|s| count(s.misses_stall)),
            line("vehicle_late", &|s| count(s.misses_vehicle_late)),
            line("gate_late (packets)", &|s| count(s.gate_late)),
            line("other", &|s| count(s.misses_other)),
        ],
        shading,
        x_range,
        markers: true,
        ..Panel::default()
    };
    plot::render(&[latency, misses])
}

/// The short table `platoon bench soak` prints.
pub fn table(soak: &Soak) -> String {
    let s = &soak.run.summary;
    let m = &soak.misses;
    let commands = soak.run.scenario.timing.steps * soak.run.scenario.followers() as u64;
    let mut t = String::new();
    for name in ["control_loop", "control_loop_unstalled"] {
        if let Some((_, l)) = s.latency.iter().flatten().find(|(p, _)| p.name() == name) {
            t.push_str(&format!(
                "{name:<22}  p50 {:.1} us  p99 {:.1} us  p99.9 {:.1} us  max {:.1} us  ({} samples)\n",
                l.p50, l.p99, l.p999, l.max, l.samples
            ));
        }
    }
    let cpu = s
        .emulator
        .as_ref()
        .map_or(0.0, |e| e.cpu_percent_of_one_core);
    t.push_str(&format!(
        "deadline misses: {} of {commands} commands (stall {}, vehicle_late {}, other {}); \
         gate_late packets {}\n",
        s.deadline_misses.unwrap_or(0),
        m.stall,
        m.vehicle_late,
        m.other,
        m.gate_late
    ));
    if let Some(k) = m.longest_stall_step {
        t.push_str(&format!(
            "longest stall: {:.1} ms (step {k})\n",
            m.longest_stall_ms
        ));
    }
    t.push_str(&format!("CPU: {cpu:.1} % of one core, every process\n"));
    let worst = soak.seconds.iter().max_by_key(|x| x.deadline_misses);
    if let Some(w) = worst.filter(|w| w.deadline_misses > 0) {
        t.push_str(&format!(
            "worst second: {} ({} misses)\n",
            w.second, w.deadline_misses
        ));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn second(i: u64, stall: u64, late: u64) -> TimelineSecond {
        TimelineSecond {
            second: i,
            samples: 6000,
            p50_us: Some(50.0),
            p99_us: Some(120.0),
            max_us: Some(900.0),
            deadline_misses: stall + late,
            misses_stall: stall,
            misses_vehicle_late: late,
            ..TimelineSecond::default()
        }
    }

    #[test]
    fn series_merges_the_gate_and_writes_one_line_per_second() {
        let gate = [TimelineSecond {
            second: 1,
            gate_late: 4,
            ..TimelineSecond::default()
        }];
        let seconds = merge_gate(vec![second(0, 0, 0), second(1, 12, 1)], &gate);
        let text = csv(&seconds);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], SOAK_HEADER);
        assert_eq!(lines[1], "0,6000,50,120,900,0,0,0,0");
        assert_eq!(lines[2], "1,6000,50,120,900,12,1,4,0");
        let svg = figure(&seconds, 1000.0);
        assert!(svg.contains("vehicle_late") && svg.contains("deadline 1000 µs"));
    }

    #[test]
    fn duration_is_checked() {
        let opts = |d: f64| SoakOptions {
            out: PathBuf::from("unused"),
            followers: 6,
            duration_s: d,
            pin: false,
            fifo: None,
        };
        for bad in [0.0, -1.0, f64::NAN, MAX_SOAK_S * 2.0] {
            let e = check_options(&opts(bad));
            assert!(
                matches!(&e, Err(BenchError::Usage(m)) if m.contains("--duration")),
                "{bad}"
            );
        }
        assert!(check_options(&opts(60.0)).is_ok());
    }
}
