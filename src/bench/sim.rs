//! `platoon bench sim`: wall and CPU time of offline simulator runs (the thesis run, the thesis
//! run with one attack rule of every kind, and the thesis platoon stretched to 10, 100 and 1000
//! followers; 65 s scenarios each). The same scenarios feed the criterion bench
//! `benches/sim.rs`. The cases' runs are interleaved (one run of each case in turn), so a slow
//! phase of the machine slows every case alike and their ratio stays meaningful.

use super::{check_selectors, selected, BenchEntry, BenchError, BenchReport, Environment, Ratio};
use crate::config::{effective_text, parse_scenario, parse_scenario_file, ConfigError};
use crate::core::{Scenario, Topology, TopologyKind};
use crate::emulator::report::LatencyRecorder;
use crate::ipc::own_cpu_ns;
use crate::sim::simulate_trajectory;
use std::time::Instant;

const THESIS: &str = include_str!("../../config/thesis_case2.toml");
const THESIS_FILE: &str = "config/thesis_case2.toml";

/// One rule of every kind besides the thesis's `[attack]` windows (docs/attacks.md).
const EVERY_RULE_KIND: &str = "
[[attack.rule]]\nkind = \"delay\"\ndelay = 0.03\njitter = 0.02\nwindows = [[10.0, 16.0]]
[[attack.rule]]\nkind = \"queue\"\nwindows = [[50.0, 52.0]]
[[attack.rule]]\nkind = \"replay\"\nlag = 1.0\nwindows = [[45.0, 50.0]]
[[attack.rule]]\nkind = \"fdi\"\nbias = [1.0, 0.0, 0.0]\nwindows = [[52.0, 60.0]]
[[attack.rule]]\nkind = \"burst_loss\"\np_good_bad = 0.01\np_bad_good = 0.3
[[attack.rule]]\nkind = \"latency\"\nbase = 0.005\njitter = 0.004
[[attack.rule]]\nkind = \"dos\"\nwindows = [[60.0, 61.0]]
";

/// The every-kind run may take at most this many thesis runs (issue target, medians).
const EVERY_RULE_KIND_TARGET: f64 = 1.5;

/// Follower counts of the N-scaling rows.
pub const SCALING: [usize; 3] = [10, 100, 1000];

/// The thesis case-2 scenario (compiled in, so the bench runs from any directory).
pub fn thesis_scenario() -> Result<Scenario, ConfigError> {
    parse_scenario(THESIS, THESIS_FILE)
}

/// Thesis case 2 with one attack rule of every kind added (`sim-every-rule-kind`).
pub fn every_rule_kind_scenario() -> Result<Scenario, ConfigError> {
    parse_scenario(&format!("{THESIS}{EVERY_RULE_KIND}"), THESIS_FILE)
}

/// The thesis platoon stretched to `n` followers (plf, same gap, taus and gains).
pub fn scaled(base: &Scenario, n: usize) -> Option<Scenario> {
    let mut s = base.clone();
    s.taus = vec![*base.taus.first()?; n];
    s.initial_positions = (1..=n).map(|i| -(i as f64) * base.gap - 1.0).collect();
    s.initial_speeds = vec![*base.initial_speeds.first()?; n];
    s.topology_kind = TopologyKind::Plf;
    s.topology = Topology::preset(TopologyKind::Plf, n)?;
    Some(s)
}

/// What `platoon bench sim` was asked to do.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Measured runs per case (after one warm-up run).
    pub samples: usize,
    /// `--only` selectors (`sim-thesis`, `sim-n10`, ...); empty = all.
    pub only: Vec<String>,
}

/// Row names in report order.
pub fn case_names() -> Vec<String> {
    let mut v = vec!["sim-thesis".to_string(), "sim-every-rule-kind".to_string()];
    v.extend(SCALING.iter().map(|n| format!("sim-n{n}")));
    v
}

/// Times every selected case and returns the report.
pub fn bench(opts: &SimOptions, command: &str) -> Result<BenchReport, BenchError> {
    let names = case_names();
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    check_selectors(&opts.only, &refs)?;
    if opts.samples == 0 {
        return Err(BenchError::Usage("--samples must be at least 1".into()));
    }
    let base = thesis_scenario()?;
    // The thesis run the scaled cases start from.
    let scenario = effective_text(&parse_scenario_file(THESIS, THESIS_FILE)?, THESIS_FILE)?;
    let mut cases = Vec::new();
    for name in &names {
        if !selected(&opts.only, name, name) {
            continue;
        }
        let scn = match name.strip_prefix("sim-n").and_then(|n| n.parse().ok()) {
            Some(n) => scaled(&base, n)
                .ok_or_else(|| BenchError::Usage(format!("cannot scale to {n} followers")))?,
            None if name == "sim-every-rule-kind" => every_rule_kind_scenario()?,
            None => base.clone(),
        };
        cases.push((name.clone(), scn));
    }
    let mut env = Environment::begin();
    for (_, scn) in &cases {
        simulate_trajectory(scn)?; // warm-up
    }
    let mut recorders: Vec<LatencyRecorder> =
        cases.iter().map(|_| LatencyRecorder::new()).collect();
    let mut cpu = vec![0u64; cases.len()];
    for _ in 0..opts.samples {
        for (i, (_, scn)) in cases.iter().enumerate() {
            let cpu0 = own_cpu_ns();
            let t = Instant::now();
            std::hint::black_box(simulate_trajectory(std::hint::black_box(scn))?);
            recorders[i].record_ns(t.elapsed().as_nanos() as u64);
            cpu[i] += own_cpu_ns().saturating_sub(cpu0);
        }
    }
    let mut entries = Vec::new();
    for (((name, scn), rec), cpu) in cases.iter().zip(&recorders).zip(&cpu) {
        let mut e = BenchEntry::from_recorder(name, name.clone(), rec);
        e.config = Some(format!(
            "N = {}, {} steps, {} attack rules",
            scn.followers(),
            scn.timing.steps,
            scn.rules.len()
        ));
        e.cpu_us_per_op = Some(*cpu as f64 / 1000.0 / opts.samples as f64);
        entries.push(e);
    }
    let p50 = |id: &str| entries.iter().find(|e| e.id == id).map(|e| e.p50_us);
    let mut ratios = Vec::new();
    if let (Some(every), Some(thesis)) = (p50("sim-every-rule-kind"), p50("sim-thesis")) {
        ratios.push(Ratio {
            what: "every rule kind / thesis run (p50, runs interleaved)".into(),
            numerator: "sim-every-rule-kind".into(),
            denominator: "sim-thesis".into(),
            value: every / thesis.max(f64::MIN_POSITIVE),
            target: Some(EVERY_RULE_KIND_TARGET),
        });
    }
    env.finish();
    let warnings = env.warnings();
    Ok(BenchReport {
        bench: "sim".into(),
        command: command.into(),
        environment: env,
        entries,
        ratios,
        targets: Vec::new(),
        warnings,
        notes: vec![
            "times are wall time per simulated run (one op = one whole run)".into(),
            "the cases' runs are interleaved, one run of each in turn".into(),
        ],
        scenario: Some(scenario),
    })
}
