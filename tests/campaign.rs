//! Attack generators and `platoon campaign`: generator bounds on realised schedules
//! (Assumptions 1-2), periodic exactness, Bernoulli determinism and rate, a small campaign end
//! to end through the binary, resume after interruptions, shard + merge, the emulator path.

use platoon_emu::config::parse_scenario;
use platoon_emu::core::{
    gate_forwards, DosSchedule, DosTargets, DosWindow, PacketLoss, PeriodicSpec, RandomSpec,
    WindowOrigin,
};
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Brute-force sup over intervals of `attacked(t1, t2) - rate (t2 - t1)`: t1 at a window
/// start, t2 at a window end (the extremes of a piecewise-linear function).
fn brute_duration_offset(w: &[DosWindow], rate: f64) -> f64 {
    let mut best = 0.0f64;
    for i in 0..w.len() {
        for j in i..w.len() {
            let attacked: f64 = w[i..=j].iter().map(|x| x.end - x.start).sum();
            best = best.max(attacked - rate * (w[j].end - w[i].start));
        }
    }
    best
}

/// Brute-force sup of `n[t1, t2) - rate (t2 - t1)`: t1 at an onset, t2 just after one.
fn brute_onset_offset(w: &[DosWindow], rate: f64) -> f64 {
    let mut best = 0.0f64;
    for i in 0..w.len() {
        for j in i..w.len() {
            best = best.max((j - i + 1) as f64 - rate * (w[j].start - w[i].start));
        }
    }
    best
}

fn random_spec(frequency: f64, fraction: f64, eta: f64, t0: f64, seed: u64) -> RandomSpec {
    RandomSpec {
        frequency,
        fraction,
        eta,
        t0,
        jitter: 0.5,
        seed,
        start: 0.0,
        stop: 400.0,
        grid: 0.01,
    }
}

#[test]
fn random_schedules_meet_assumptions_1_and_2() {
    let mut windows_seen = 0;
    for (n, &(freq, frac, eta, t0)) in [
        (0.5, 0.9, 1.0, 0.05),
        (0.5, 0.9, 2.0, 3.6),
        (0.2, 0.3, 1.5, 1.0),
        (0.05, 0.6, 3.0, 30.0),
        (1.0, 0.5, 1.0, 0.5),
        (0.3, 0.05, 2.0, 0.02),
    ]
    .iter()
    .enumerate()
    {
        for seed in 0..5u64 {
            let spec = random_spec(freq, frac, eta, t0, seed * 31 + n as u64);
            let w = spec.windows();
            windows_seen += w.len();
            for pair in w.windows(2) {
                assert!(pair[0].end < pair[1].start, "windows merge: {pair:?}");
            }
            for x in &w {
                assert!(x.end > x.start && x.start >= 0.0 && x.end <= spec.stop + 1e-9);
                // On the control grid.
                for t in [x.start, x.end] {
                    assert!((t / 0.01 - (t / 0.01).round()).abs() < 1e-6, "{t} off grid");
                }
            }
            let d = brute_duration_offset(&w, frac);
            let o = brute_onset_offset(&w, freq);
            assert!(
                d <= t0 + 1e-6,
                "Assumption 2 broken: {d} > T0 = {t0} ({spec:?})"
            );
            assert!(
                o <= eta + 1e-9,
                "Assumption 1 broken: {o} > eta = {eta} ({spec:?})"
            );
            let sched = DosSchedule {
                windows: w.clone(),
                targets: DosTargets::All,
                loss: None,
                origin: WindowOrigin::Explicit,
            };
            let h = spec.stop;
            assert!((sched.duration_offset(h, frac) - d).abs() < 1e-6);
            assert!((sched.onset_offset(h, freq) - o).abs() < 1e-9);
            let st = sched.stats(h);
            if st.onsets > 0 {
                assert!((st.t0 - brute_duration_offset(&w, st.fraction)).abs() < 1e-6);
                assert!((st.eta - brute_onset_offset(&w, st.frequency)).abs() < 1e-9);
                assert_eq!(st.tau_a, Some(1.0 / st.fraction));
                assert_eq!(st.tau_d, Some(1.0 / st.frequency));
            }
        }
    }
    assert!(windows_seen > 500, "only {windows_seen} windows generated");
    // With slack in the offsets the regulated pattern gets close to the targets.
    let st = DosSchedule {
        windows: random_spec(0.2, 0.4, 2.0, 4.0, 3).windows(),
        targets: DosTargets::All,
        loss: None,
        origin: WindowOrigin::Explicit,
    }
    .stats(400.0);
    assert!((st.frequency - 0.2).abs() < 0.04, "F = {}", st.frequency);
    assert!((st.fraction - 0.4).abs() < 0.08, "f = {}", st.fraction);
    // Seeded: same seed, same schedule; another seed, another one.
    let a = random_spec(0.2, 0.4, 2.0, 4.0, 9).windows();
    assert_eq!(a, random_spec(0.2, 0.4, 2.0, 4.0, 9).windows());
    assert_ne!(a, random_spec(0.2, 0.4, 2.0, 4.0, 10).windows());
}

#[test]
fn periodic_schedules_are_exact() {
    let spec = PeriodicSpec {
        period: 4.0,
        duration: 1.0,
        phase: 0.5,
        start: 0.0,
        stop: 40.0,
    };
    let w = spec.windows();
    assert_eq!(w.len(), 10);
    for (k, x) in w.iter().enumerate() {
        assert_eq!(x.start, 0.5 + 4.0 * k as f64);
        assert_eq!(x.end, x.start + 1.0);
    }
    let st = DosSchedule {
        windows: w,
        targets: DosTargets::All,
        loss: None,
        origin: WindowOrigin::Explicit,
    }
    .stats(40.0);
    assert_eq!(st.onsets, 10);
    assert!((st.fraction - 0.25).abs() < 1e-12);
    assert!((st.frequency - 0.25).abs() < 1e-12);
    // One window is the worst interval: T0 = d (1 - f); onsets exactly periodic: eta = 1.
    assert!((st.t0 - 0.75).abs() < 1e-9, "T0 = {}", st.t0);
    assert!((st.eta - 1.0).abs() < 1e-9, "eta = {}", st.eta);
    // From a scenario file: start/stop clip the pattern, the duty gives the duration.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/thesis_case2.toml"
    ))
    .unwrap_or_default();
    let head = &text[..text.find("[attack]").unwrap_or(text.len())];
    let scn = parse_scenario(
        &format!(
            "{head}[attack]\ngenerator = \"periodic\"\nfrequency = 0.2\nduty = 0.4\nstart = 10.0\nstop = 50.0\n"
        ),
        "periodic.toml",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let w = &scn.attack.windows;
    assert_eq!(w.len(), 8);
    assert_eq!((w[0].start, w[0].end), (10.0, 12.0));
    assert_eq!((w[7].start, w[7].end), (45.0, 47.0));
}

#[test]
fn bernoulli_loss_is_deterministic_with_the_right_rate() {
    let loss = PacketLoss {
        probability: 0.3,
        seed: 42,
    };
    let n = 200_000u64;
    let mut lost = 0u64;
    for step in 0..n {
        let d = loss.drops(0, 1 + (step % 6) as usize, step);
        assert_eq!(d, loss.drops(0, 1 + (step % 6) as usize, step));
        lost += u64::from(d);
    }
    let rate = lost as f64 / n as f64;
    // 5 sigma of a binomial(200000, 0.3) share is 0.005.
    assert!((rate - 0.3).abs() < 0.005, "loss rate {rate}");
    let other = PacketLoss { seed: 43, ..loss };
    let differ = (0..1000u64)
        .filter(|&s| loss.drops(2, 3, s) != other.drops(2, 3, s))
        .count();
    assert!(
        differ > 300,
        "seeds 42 and 43 agree on {} of 1000",
        1000 - differ
    );
    // In the gate rule: only targeted links, independent of the windows.
    let sched = DosSchedule {
        windows: vec![DosWindow {
            start: 10.0,
            end: 20.0,
        }],
        targets: DosTargets::Leader,
        loss: Some(PacketLoss {
            probability: 1.0,
            seed: 0,
        }),
        origin: WindowOrigin::Explicit,
    };
    assert!(!gate_forwards(&sched, 0, 2, 5, 0.05));
    assert!(gate_forwards(&sched, 1, 2, 5, 0.05));
    let none = DosSchedule {
        loss: Some(PacketLoss {
            probability: 0.0,
            seed: 0,
        }),
        ..sched.clone()
    };
    assert!(gate_forwards(&none, 0, 2, 5, 0.05));
    assert!(!gate_forwards(&none, 0, 2, 1500, 15.0));
}

// ---------------------------------------------------------------------------------------
// Through the binary.

fn platoon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"))
}

fn ok(out: &Output) {
    assert!(
        out.status.success(),
        "platoon failed: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

struct TempDir(PathBuf);
impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("platoon-campaign-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap_or_else(|e| panic!("{e}"));
        Self(p)
    }
    fn path(&self, s: &str) -> String {
        self.0.join(s).display().to_string()
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A small campaign: the thesis platoon for 20 s, 2 strategies x 2 fractions x 3 frequencies
/// x 2 repeats = 24 runs, plus a third fraction (another 12 runs): 36 runs.
fn small_campaign(dir: &TempDir) -> String {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let text = format!(
        r#"base = "{}"
[campaign]
name = "small"
repeats = 2
seed = 5
[outcome]
window = 2.0
frequency_bins = 4
fraction_bins = 4
[set.scenario]
duration = 20.0
[set.attack]
windows = []
generator = "random"
[[axis]]
key = "controller.strategy"
values = ["zero", "observer"]
[[axis]]
key = "attack.fraction"
values = [0.2, 0.6, 0.9]
[[axis]]
key = "attack.frequency"
from = 0.1
to = 0.5
steps = 3
"#,
        base.display()
    );
    let path = dir.path("small.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

fn rows(path: &str) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .skip(1)
        .map(String::from)
        .collect()
}

fn ids(rows: &[String]) -> Vec<u64> {
    rows.iter()
        .map(|r| {
            r.split(',')
                .next()
                .and_then(|s| s.parse().ok())
                .unwrap_or(u64::MAX)
        })
        .collect()
}

#[test]
fn small_campaign_end_to_end() {
    let dir = TempDir::new("e2e");
    let file = small_campaign(&dir);
    let cert = dir.path("certificate.json");
    std::fs::write(
        &cert,
        r#"{"strategy": "observer", "boundary": [[0.1, 0.5], [0.6, 0.3]]}"#,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out = dir.path("out");
    let o = platoon(&[
        "campaign",
        &file,
        "--out",
        &out,
        "--jobs",
        "2",
        "--certificate",
        &cert,
    ]);
    ok(&o);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("runs/s") && stderr.contains("ETA"),
        "no progress line: {stderr}"
    );
    let results = rows(&format!("{out}/results.csv"));
    assert_eq!(results.len(), 36);
    assert_eq!(ids(&results), (0..36).collect::<Vec<u64>>());
    let header = std::fs::read_to_string(format!("{out}/results.csv")).unwrap_or_default();
    let header = header.lines().next().unwrap_or("");
    for col in [
        "run_id",
        "seed",
        "controller.strategy",
        "attack.fraction",
        "attack.frequency",
        "converged",
        "collision_time",
        "recovery_time",
        "string_amplification",
        "attack_T0",
        "attack_tau_a",
        "attack_eta",
        "attack_tau_D",
    ] {
        assert!(
            header.split(',').any(|h| h == col),
            "no column {col}: {header}"
        );
    }
    // A bad axis value is refused before the first run (tests/campaign_replay.rs), so no
    // row of a campaign that ran is an error row.
    assert!(!results.iter().any(|r| r.contains(",invalid,")));
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{out}/summary.json")).unwrap_or_default(),
    )
    .unwrap_or_else(|e| panic!("summary.json: {e}"));
    assert_eq!(summary["counts"]["runs"], 36);
    assert_eq!(summary["counts"]["invalid"], 0);
    assert_eq!(summary["counts"]["ok"], 36);
    assert!(summary["soundness_count"].is_u64());
    let obs = &summary["strategies"]["observer"];
    assert_eq!(obs["runs"], 18);
    assert!(obs["soundness"]["inside"].as_u64().is_some_and(|n| n > 0));
    assert!(summary["timing"]["runs_per_s"]
        .as_f64()
        .is_some_and(|r| r > 0.0));
    let map = std::fs::read_to_string(format!("{out}/map.svg")).unwrap_or_default();
    assert!(map.starts_with("<svg") && map.contains("observer") && map.contains("zero"));
    assert!(map.contains("certified f_max"));
    // Without --resume an existing campaign folder is replaced once the new one is done.
    let before = std::fs::read_to_string(format!("{out}/results.csv")).unwrap_or_default();
    ok(&platoon(&["campaign", &file, "--out", &out, "--runs", "4"]));
    assert_eq!(rows(&format!("{out}/results.csv")).len(), 4);
    assert!(before
        .starts_with(&std::fs::read_to_string(format!("{out}/results.csv")).unwrap_or_default()));
}

#[test]
fn resume_after_interruption_adds_no_duplicates() {
    let dir = TempDir::new("resume");
    let file = small_campaign(&dir);
    let full = dir.path("full");
    ok(&platoon(&["campaign", &file, "--out", &full]));
    let out = dir.path("out");
    ok(&platoon(&[
        "campaign", &file, "--out", &out, "--runs", "10",
    ]));
    assert_eq!(rows(&format!("{out}/results.csv")).len(), 10);
    // An interruption in the middle of a write leaves a cut-off record.
    let csv = format!("{out}/results.csv");
    let mut text = std::fs::read_to_string(&csv).unwrap_or_default();
    text.push_str("11,5,1,6,observer,0.6");
    std::fs::write(&csv, text).unwrap_or_else(|e| panic!("{e}"));
    ok(&platoon(&[
        "campaign", &file, "--out", &out, "--resume", "--runs", "20",
    ]));
    let r = rows(&csv);
    assert_eq!(ids(&r), (0..20).collect::<Vec<u64>>());
    ok(&platoon(&["campaign", &file, "--out", &out, "--resume"]));
    ok(&platoon(&["campaign", &file, "--out", &out, "--resume"]));
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap_or_default(),
        std::fs::read_to_string(format!("{full}/results.csv")).unwrap_or_default(),
        "resumed results differ from a run in one go"
    );
    // A real kill: whatever rows were flushed stay, the resume completes the rest.
    let killed = dir.path("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(["campaign", &file, "--out", &killed, "--jobs", "1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"));
    let kcsv = format!("{killed}/results.csv");
    let t0 = std::time::Instant::now();
    while rows(&kcsv).len() < 3 && t0.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    let _ = child.kill();
    let _ = child.wait();
    ok(&platoon(&["campaign", &file, "--out", &killed, "--resume"]));
    let r = rows(&kcsv);
    let unique: HashSet<u64> = ids(&r).into_iter().collect();
    assert_eq!(r.len(), 36);
    assert_eq!(unique.len(), 36);
}

#[test]
fn shards_merge_to_the_unsharded_result() {
    let dir = TempDir::new("shard");
    let file = small_campaign(&dir);
    let whole = dir.path("whole");
    ok(&platoon(&["campaign", &file, "--out", &whole]));
    let (a, b, c) = (dir.path("s1"), dir.path("s2"), dir.path("s3"));
    for (k, d) in [("1/3", &a), ("2/3", &b), ("3/3", &c)] {
        ok(&platoon(&["campaign", &file, "--out", d, "--shard", k]));
    }
    assert_eq!(rows(&format!("{a}/results.csv")).len(), 12);
    let merged = dir.path("merged");
    ok(&platoon(&[
        "campaign", "merge", &c, &a, &b, "--out", &merged,
    ]));
    assert_eq!(
        std::fs::read_to_string(format!("{merged}/results.csv")).unwrap_or_default(),
        std::fs::read_to_string(format!("{whole}/results.csv")).unwrap_or_default()
    );
    let counts = |d: &str| -> serde_json::Value {
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(format!("{d}/summary.json")).unwrap_or_default(),
        )
        .unwrap_or_default();
        serde_json::json!([s["counts"], s["strategies"]])
    };
    assert_eq!(counts(&merged), counts(&whole));
    assert!(Path::new(&format!("{merged}/map.svg")).exists());
    // Both folders name the base scenario and its hash; the merge names its own command.
    let (w, m) = (
        json(&format!("{whole}/summary.json")),
        json(&format!("{merged}/summary.json")),
    );
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    assert_eq!(w["scenario_file"], base.display().to_string());
    assert_eq!(w["tool"]["name"], "platoon-emu");
    let hash = w["scenario_sha256"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    assert_eq!(hash.len(), 64, "{w}");
    if let Ok(o) = Command::new("sha256sum").arg(&base).output() {
        let printed = String::from_utf8_lossy(&o.stdout).to_string();
        assert!(printed.starts_with(&hash), "{printed} vs {hash}");
    }
    assert_eq!(
        (&m["scenario_file"], &m["scenario_sha256"]),
        (&w["scenario_file"], &w["scenario_sha256"])
    );
    let merge_cmd = m["command"].as_array().cloned().unwrap_or_default();
    assert!(merge_cmd.iter().any(|a| a == "merge"), "{merge_cmd:?}");
    // scenario.toml: the base with `[set]` merged, the same in the merged folder.
    let scenario =
        |d: &str| std::fs::read_to_string(format!("{d}/scenario.toml")).unwrap_or_default();
    assert!(
        scenario(&whole).contains("generator = \"random\""),
        "{}",
        scenario(&whole)
    );
    assert_eq!(scenario(&merged), scenario(&whole));
}

/// Runs the campaign `body` over `config/<base>` with the simulator and with the lockstep
/// emulator; returns the results.csv rows of each.
fn sim_and_emulated_rows(tag: &str, base: &str, body: &str) -> (Vec<String>, Vec<String>) {
    let dir = TempDir::new(tag);
    let base = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(base);
    let file = dir.path("campaign.toml");
    let text = format!("base = \"{}\"\n{body}", base.display());
    std::fs::write(&file, text).unwrap_or_else(|e| panic!("{e}"));
    let (sim, emu) = (dir.path("sim"), dir.path("emu"));
    ok(&platoon(&["campaign", &file, "--out", &sim]));
    ok(&platoon(&["campaign", &file, "--out", &emu, "--emulate"]));
    (
        rows(&format!("{sim}/results.csv")),
        rows(&format!("{emu}/results.csv")),
    )
}

#[test]
fn emulated_campaign_matches_the_simulator() {
    let (a, b) = sim_and_emulated_rows(
        "emulate",
        "thesis_case2.toml",
        r#"[set.scenario]
duration = 4.0
[set.attack]
windows = []
generator = "random"
bernoulli = 0.2
[[axis]]
key = "attack.fraction"
values = [0.4]
[[axis]]
key = "attack.frequency"
values = [0.8]
"#,
    );
    // The Bernoulli loss and the windows are applied by the one gate rule in both engines.
    assert_eq!(a.len(), 1);
    assert!(a[0].contains(",ok,"), "{}", a[0]);
    let num = |r: &str| -> Vec<f64> { r.split(',').filter_map(|x| x.parse().ok()).collect() };
    let (x, y) = (num(&a[0]), num(&b[0]));
    assert_eq!(x.len(), y.len());
    for (p, q) in x.iter().zip(&y) {
        assert!(
            (p - q).abs() <= 1e-9 * p.abs().max(1.0),
            "sim {} vs emulator {}",
            a[0],
            b[0]
        );
    }
}

/// An unstable gain diverges: both engines record the run as `diverged`, in the same words
/// and with the same outcome figures (the rows up to the divergence).
#[test]
fn emulated_and_simulated_divergence_are_recorded_alike() {
    let (a, b) = sim_and_emulated_rows(
        "diverge",
        "thesis_no_attack.toml",
        r#"[set.scenario]
duration = 8.0
[set.gains]
K = [50.0, 50.0, 50.0]
[[axis]]
key = "controller.strategy"
values = ["observer"]
"#,
    );
    assert_eq!(a.len(), 1);
    assert!(a[0].contains(",diverged,"), "{}", a[0]);
    assert!(a[0].contains("the closed loop diverged"), "{}", a[0]);
    assert_eq!(a, b, "simulator and emulator rows differ");
}

#[test]
fn bad_campaigns_exit_with_code_2() {
    let dir = TempDir::new("bad");
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let cases = [
        (
            "[[axis]]\nkey = \"attack.fractoin\"\nvalues = [0.1]\n",
            "axis[0].key",
        ),
        ("[[axis]]\nkey = \"attack.fraction\"\n", "axis[0]"),
        ("[campaign]\nsample = \"sobol\"\n", "campaign.sample"),
        ("[campaign]\nsample = \"random\"\n", "campaign.samples"),
        ("[campaign]\nrepeats = 0\n", "campaign.repeats"),
        ("[outcome]\nthreshold = -1.0\n", "outcome.threshold"),
        ("[bogus]\n", "bogus"),
    ];
    for (n, (body, expect)) in cases.iter().enumerate() {
        let file = dir.path(&format!("bad{n}.toml"));
        std::fs::write(&file, format!("base = \"{}\"\n{body}", base.display()))
            .unwrap_or_else(|e| panic!("{e}"));
        let o = platoon(&["campaign", &file, "--out", &dir.path(&format!("o{n}"))]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "case {n}: {err}");
        assert!(
            err.contains(expect) && err.contains(&format!("bad{n}.toml")),
            "case {n}: {err}"
        );
        assert!(!err.contains("panicked"), "case {n}: {err}");
    }
    let good = small_campaign(&dir);
    let out = dir.path("o");
    for args in [
        vec![
            "campaign",
            good.as_str(),
            "--out",
            out.as_str(),
            "--shard",
            "3/2",
        ],
        vec![
            "campaign",
            good.as_str(),
            "--out",
            out.as_str(),
            "--certificate",
            "/nonexistent.json",
        ],
    ] {
        let o = platoon(&args);
        assert_eq!(
            o.status.code(),
            Some(2),
            "{:?}: {}",
            args,
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

/// Plans too big to list (a huge integer range, samples, samples x repeats wrapping around)
/// are refused with exit 2 and the key within seconds, with or without `--runs`.
#[test]
fn huge_campaign_plans_are_refused_before_any_run() {
    let dir = TempDir::new("huge");
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let cases = [
        (
            "[[axis]]\nkey = \"noise.seed\"\nfrom = 0\nto = 1000000000\n",
            "axis[0].to`: gives 1000000001 values, more than 1000000",
        ),
        (
            "[campaign]\nsample = \"random\"\nsamples = 1000000000\n",
            "campaign.samples`: 1000000000 samples x 1 repeats is more than the limit",
        ),
        (
            "[campaign]\nsample = \"random\"\nsamples = 9223372036854775807\nrepeats = 4\n",
            "campaign.samples`: 9223372036854775807 samples x 4 repeats is more than the limit",
        ),
    ];
    for (n, (body, expect)) in cases.iter().enumerate() {
        let file = dir.path(&format!("huge{n}.toml"));
        std::fs::write(&file, format!("base = \"{}\"\n{body}", base.display()))
            .unwrap_or_else(|e| panic!("{e}"));
        for runs in [None, Some("3")] {
            let out = dir.path(&format!("o{n}"));
            let mut args = vec!["campaign", &file, "--out", &out];
            args.extend(runs.iter().flat_map(|r| ["--runs", r]));
            let started = std::time::Instant::now();
            let o = platoon(&args);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "case {n} {runs:?}: {err}");
            assert!(
                err.contains(expect) && err.contains(&format!("huge{n}.toml")),
                "case {n} {runs:?}: {err}"
            );
            assert!(started.elapsed().as_secs() < 10, "case {n} {runs:?}");
        }
    }
}

// ---------------------------------------------------------------------------------------
// Input hashes: resume and merge refuse edited campaign or base files.

/// 64-bit FNV-1a, written out again here so that the stored hashes are checked against an
/// independent copy of the documented function.
fn fnv1a64_hex(path: &str) -> String {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let h = bytes.iter().fold(0xcbf29ce484222325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100000001b3)
    });
    format!("fnv1a64:{h:016x}")
}

/// The small campaign in `sub/` of `dir`, with its own copy of the base scenario beside it
/// (`base = "base.toml"`, relative): returns (campaign file, base file).
fn small_campaign_local_base(dir: &TempDir, sub: &str) -> (String, String) {
    let folder = dir.0.join(sub);
    std::fs::create_dir_all(&folder).unwrap_or_else(|e| panic!("{e}"));
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/thesis_case2.toml");
    let base = folder.join("base.toml").display().to_string();
    std::fs::copy(&config, &base).unwrap_or_else(|e| panic!("{e}"));
    let text = std::fs::read_to_string(small_campaign(dir)).unwrap_or_default();
    let head = text.lines().next().unwrap_or("").to_string();
    let text = text.replacen(&head, "base = \"base.toml\"", 1);
    let file = folder.join("small.toml").display().to_string();
    std::fs::write(&file, text).unwrap_or_else(|e| panic!("{e}"));
    (file, base)
}

fn json(path: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_default())
        .unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Replaces `from` by `to` in `path` (which must contain it); returns the old text.
fn edit(path: &str, from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    assert!(text.contains(from), "{path} has no `{from}`");
    std::fs::write(path, text.replacen(from, to, 1)).unwrap_or_else(|e| panic!("{e}"));
    text
}

fn refused(o: &Output, expect: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for e in expect {
        assert!(err.contains(e), "no `{e}` in: {err}");
    }
}

#[test]
fn resume_refuses_an_edited_campaign_or_base_file() {
    let dir = TempDir::new("hash-resume");
    let (file, base) = small_campaign_local_base(&dir, "c");
    let out = dir.path("out");
    ok(&platoon(&["campaign", &file, "--out", &out, "--runs", "6"]));
    let (h_file, h_base) = (fnv1a64_hex(&file), fnv1a64_hex(&base));
    let meta = json(&format!("{out}/campaign.json"));
    assert_eq!(meta["inputs"]["campaign"]["hash"], h_file.as_str());
    assert_eq!(meta["inputs"]["base"]["hash"], h_base.as_str());
    assert!(meta["inputs"]["base"]["file"]
        .as_str()
        .is_some_and(|f| f.ends_with("base.toml")));
    let csv = format!("{out}/results.csv");
    let before = std::fs::read_to_string(&csv).unwrap_or_default();

    // Another threshold: the rows so far were judged under 0.1.
    let original = edit(&file, "[outcome]\n", "[outcome]\nthreshold = 0.5\n");
    let h_edited = fnv1a64_hex(&file);
    assert_ne!(h_edited, h_file);
    let o = platoon(&["campaign", &file, "--out", &out, "--resume"]);
    refused(&o, &["campaign file changed", &file, &h_file, &h_edited]);
    assert_eq!(std::fs::read_to_string(&csv).unwrap_or_default(), before);
    assert_eq!(json(&format!("{out}/campaign.json")), meta);

    // The same campaign file over an edited base scenario.
    std::fs::write(&file, original).unwrap_or_else(|e| panic!("{e}"));
    let base_text = edit(&base, "gap = ", "gap = 1");
    let h_base_edited = fnv1a64_hex(&base);
    let o = platoon(&["campaign", &file, "--out", &out, "--resume"]);
    refused(
        &o,
        &["base scenario changed", &base, &h_base, &h_base_edited],
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap_or_default(), before);

    // Both restored: the resume goes through to the full campaign.
    std::fs::write(&base, base_text).unwrap_or_else(|e| panic!("{e}"));
    ok(&platoon(&["campaign", &file, "--out", &out, "--resume"]));
    assert_eq!(ids(&rows(&csv)), (0..36).collect::<Vec<u64>>());

    // A folder of an older platoon (no hashes in campaign.json) is refused, not trusted.
    let mut old = json(&format!("{out}/campaign.json"));
    if let Some(m) = old.as_object_mut() {
        m.remove("inputs");
    }
    std::fs::write(format!("{out}/campaign.json"), old.to_string())
        .unwrap_or_else(|e| panic!("{e}"));
    let o = platoon(&["campaign", &file, "--out", &out, "--resume"]);
    refused(&o, &["no input hashes", "new --out"]);
    let o = platoon(&["campaign", "merge", &out, "--out", &dir.path("m")]);
    refused(&o, &["no input hashes", &out]);
}

#[test]
fn merge_refuses_shards_of_different_campaign_or_base_files() {
    let dir = TempDir::new("hash-merge");
    let (file, _) = small_campaign_local_base(&dir, "a");
    let (s1, s2) = (dir.path("s1"), dir.path("s2"));
    ok(&platoon(&[
        "campaign", &file, "--out", &s1, "--shard", "1/2",
    ]));
    let h1 = fnv1a64_hex(&file);
    // Shard 2 from the campaign file with another threshold.
    let original = edit(&file, "[outcome]\n", "[outcome]\nthreshold = 0.5\n");
    ok(&platoon(&[
        "campaign", &file, "--out", &s2, "--shard", "2/2",
    ]));
    let h2 = fnv1a64_hex(&file);
    let o = platoon(&["campaign", "merge", &s1, &s2, "--out", &dir.path("m12")]);
    refused(&o, &["the campaign file is", &h1, &h2, &s1, &s2]);
    assert!(!Path::new(&dir.path("m12")).join("results.csv").exists());

    // The same campaign text (another path) over an edited base: the base is named.
    std::fs::write(&file, &original).unwrap_or_else(|e| panic!("{e}"));
    let (file_b, base_b) = small_campaign_local_base(&dir, "b");
    let base_a = dir.path("a/base.toml");
    let h_base_a = fnv1a64_hex(&base_a);
    edit(&base_b, "gap = ", "gap = 1");
    let s3 = dir.path("s3");
    ok(&platoon(&[
        "campaign", &file_b, "--out", &s3, "--shard", "2/2",
    ]));
    let o = platoon(&["campaign", "merge", &s1, &s3, "--out", &dir.path("m13")]);
    refused(
        &o,
        &[
            "the base scenario is",
            &base_a,
            &h_base_a,
            &fnv1a64_hex(&base_b),
        ],
    );

    // Identical copies of both files at other paths (another machine, say) merge.
    let (file_c, _) = small_campaign_local_base(&dir, "c");
    let s4 = dir.path("s4");
    ok(&platoon(&[
        "campaign", &file_c, "--out", &s4, "--shard", "2/2",
    ]));
    let merged = dir.path("m14");
    ok(&platoon(&["campaign", "merge", &s1, &s4, "--out", &merged]));
    assert_eq!(
        ids(&rows(&format!("{merged}/results.csv"))),
        (0..36).collect::<Vec<u64>>()
    );
    assert_eq!(
        json(&format!("{merged}/campaign.json"))["inputs"]["campaign"]["hash"],
        h1.as_str()
    );
}

/// Every campaign file in `tests/bad_input/campaign/` (regressions, e.g. from fuzzing) is
/// refused with exit 2, naming the file, with the message of its `# expect:` line, within 10 s
/// and under a 1 GB address-space limit: one that allocated gigabytes before refusing would
/// abort here instead.
#[test]
fn malformed_campaigns_are_refused_in_bounded_memory() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad_input/campaign");
    let tmp = TempDir::new("bad-input");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    files.retain(|p| p.extension().is_some_and(|e| e == "toml"));
    files.sort();
    assert!(!files.is_empty(), "no campaign files in {}", dir.display());
    for path in &files {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        let first = text.lines().next().unwrap_or("");
        let expect = first.trim_start_matches("# expect:").trim();
        assert!(
            !expect.is_empty(),
            "{} has no `# expect:` line",
            path.display()
        );
        let started = std::time::Instant::now();
        let o = Command::new("sh")
            .arg("-c")
            .arg("ulimit -v 1000000 && exec \"$0\" campaign \"$1\" --out \"$2\"")
            .arg(env!("CARGO_BIN_EXE_platoon"))
            .arg(path)
            .arg(tmp.path("out"))
            .output()
            .unwrap_or_else(|e| panic!("cannot start sh: {e}"));
        let name = path.display().to_string();
        refused(&o, &[&name, expect]);
        assert!(started.elapsed().as_secs() < 10, "{name}: too slow");
    }
}
