//! `platoon bench sim`: wall and CPU time of offline simulator runs (the thesis run and the
//! thesis platoon stretched to 10, 100 and 1000 followers; 65 s scenarios each). The same
//! scenarios feed the criterion bench `benches/sim.rs`.

use super::{check_selectors, selected, BenchEntry, BenchError, BenchReport, Environment};
use crate::config::{effective_text, parse_scenario, parse_scenario_file, ConfigError};
use crate::core::{Scenario, Topology, TopologyKind};
use crate::emulator::report::LatencyRecorder;
use crate::ipc::own_cpu_ns;
use crate::sim::simulate_trajectory;
use std::time::Instant;

const THESIS: &str = include_str!("../../config/thesis_case2.toml");
const THESIS_FILE: &str = "config/thesis_case2.toml";

/// Follower counts of the N-scaling rows.
pub const SCALING: [usize; 3] = [10, 100, 1000];

/// The thesis case-2 scenario (compiled in, so the bench runs from any directory).
pub fn thesis_scenario() -> Result<Scenario, ConfigError> {
    parse_scenario(THESIS, THESIS_FILE)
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
    let mut v = vec!["sim-thesis".to_string()];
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
    let mut env = Environment::begin();
    let mut entries = Vec::new();
    for name in &names {
        if !selected(&opts.only, name, name) {
            continue;
        }
        let scn = match name.strip_prefix("sim-n").and_then(|n| n.parse().ok()) {
            Some(n) => scaled(&base, n)
                .ok_or_else(|| BenchError::Usage(format!("cannot scale to {n} followers")))?,
            None => base.clone(),
        };
        simulate_trajectory(&scn)?; // warm-up
        let mut rec = LatencyRecorder::new();
        let cpu0 = own_cpu_ns();
        for _ in 0..opts.samples {
            let t = Instant::now();
            std::hint::black_box(simulate_trajectory(std::hint::black_box(&scn))?);
            rec.record_ns(t.elapsed().as_nanos() as u64);
        }
        let cpu = own_cpu_ns().saturating_sub(cpu0);
        let mut e = BenchEntry::from_recorder(name, name.clone(), &rec);
        e.config = Some(format!(
            "N = {}, {} steps",
            scn.followers(),
            scn.timing.steps
        ));
        e.cpu_us_per_op = Some(cpu as f64 / 1000.0 / opts.samples as f64);
        entries.push(e);
    }
    env.finish();
    let warnings = env.warnings();
    Ok(BenchReport {
        bench: "sim".into(),
        command: command.into(),
        environment: env,
        entries,
        ratios: Vec::new(),
        targets: Vec::new(),
        warnings,
        notes: vec!["times are wall time per simulated run (one op = one whole run)".into()],
        scenario: Some(scenario),
    })
}
