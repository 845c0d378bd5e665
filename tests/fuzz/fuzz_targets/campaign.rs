//! Fuzz target: the campaign-file parser and the run planner, i.e. everything `platoon
//! campaign` does before the first run. Any text must be refused with an error or planned,
//! never panic; an accepted campaign's plan stays within its caps and every planned run has
//! a well-formed spec. Runs are built and validated, never simulated.
#![no_main]

use libfuzzer_sys::fuzz_target;
use platoon_emu::campaign::runner::{selected_ids, Selection};
use platoon_emu::campaign::spec::MAX_CAMPAIGN_RUNS;
use platoon_emu::campaign::{parse_campaign, results};
use std::path::Path;

/// Relative base paths resolve here, so the seed campaigns of config/ find their scenarios.
const BASE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config");

/// Plans without `--runs` are listed only up to this many runs (8 MB of ids), so that each
/// input stays fast; the caps themselves are checked on every input.
const MAX_LISTED: u64 = 1_000_000;

/// A `base` path other than a plain file name in config/ (absolute, `..`, a device such as
/// /dev/zero) would make the fuzzer read the machine's files, which is not what is tested.
fn base_leaves_config(text: &str) -> bool {
    let Ok(table) = text.parse::<toml::Table>() else {
        return false;
    };
    match table.get("base") {
        Some(toml::Value::String(p)) => p.contains(['/', '\\']) || p.starts_with('.'),
        _ => false,
    }
}

fuzz_target!(|data: &[u8]| {
    // Campaign files are read as UTF-8; other bytes never reach the parser.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if base_leaves_config(text) {
        return;
    }
    let Ok(c) = parse_campaign(text, "fuzz.toml", Path::new(BASE_DIR), None) else {
        return;
    };
    let total = c.total_runs();
    assert!((1..=MAX_CAMPAIGN_RUNS).contains(&total), "{total} runs");
    // As `--runs 100 --shard 2/3`.
    let selection = Selection {
        runs: Some(100),
        shard: Some((2, 3)),
        resume: false,
    };
    let ids = selected_ids(&c, &selection);
    assert!(ids.len() <= 34);
    assert!(ids.iter().all(|&id| id % 3 == 1 && id < total));
    if total <= MAX_LISTED {
        let all = selected_ids(&c, &Selection::default());
        assert_eq!(all.len() as u64, total);
    }
    let header = results::header(&c);
    for id in ids.iter().copied().take(4).chain([0, total - 1]) {
        let spec = c.run(id);
        assert_eq!(spec.id, id);
        assert!(spec.point < c.points() && spec.repeat < c.repeats);
        assert_eq!(spec.values.len(), c.axes.len());
        // What a worker does first: build and validate the run's scenario (an invalid one is
        // an error row, not a failure); its row must fit the header.
        let row = match c.scenario(&spec) {
            Ok((_, scn)) => results::RunResult::Invalid {
                strategy: scn.strategy.name().into(),
                error: String::new(),
            },
            Err(e) => results::RunResult::Invalid {
                strategy: "observer".into(),
                error: e.to_string(),
            },
        };
        let line = results::format_row(&spec, &row);
        assert_eq!(results::split_record(line.trim_end()).len(), header.len());
    }
});
