//! `platoon run --lockstep` equals `platoon sim` bit for bit for every attack-rule kind
//! (docs/attacks.md): the gate process and the simulator drive the same core network model.

mod common;

use common::{assert_same_lines, json, ok, platoon, repo, RunGuard};

/// Thesis case 2 shortened to 3 s, with its `[attack]` replaced by `rules`.
fn scenario(dir: &std::path::Path, name: &str, rules: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo("config/thesis_case2.toml"))
        .unwrap_or_else(|e| panic!("{e}"))
        .replace("duration = 65.0", "duration = 3.0");
    let head = text.split("[attack]").next().unwrap_or_default();
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("{e}"));
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("{head}{rules}")).unwrap_or_else(|e| panic!("{e}"));
    path
}

/// Every kind, each in a window of the short run (latency and burst loss always on).
const KINDS: [(&str, &str); 7] = [
    ("dos", "kind = \"dos\"\nwindows = [[0.5, 1.2]]\ntargets = [[0, 1], [2, 3]]"),
    ("delay", "kind = \"delay\"\ndelay = 0.03\njitter = 0.05\nseed = 3\nwindows = [[0.5, 2.0]]"),
    ("queue", "kind = \"queue\"\nwindows = [[0.5, 1.5]]"),
    ("replay", "kind = \"replay\"\nlag = 0.4\nwindows = [[0.8, 2.2]]"),
    ("fdi", "kind = \"fdi\"\nbias = [1.0, 0.2, 0.0]\nu_bias = 0.3\nramp = [0.5, 0.0, 0.0]\nwindows = [[0.5, 2.0]]\ntargets = \"leader\""),
    ("burst_loss", "kind = \"burst_loss\"\np_good_bad = 0.1\np_bad_good = 0.3\nloss_good = 0.05\nseed = 11"),
    ("latency", "kind = \"latency\"\nbase = 0.012\njitter = 0.02\nseed = 5"),
];

#[test]
fn lockstep_equals_sim_for_every_rule_kind_and_all_at_once() {
    let g = RunGuard::new("rules");
    let all: String = KINDS
        .iter()
        .map(|(_, r)| format!("[[attack.rule]]\n{r}\n"))
        .collect();
    let mut cases: Vec<(String, String)> = KINDS
        .iter()
        .map(|(k, r)| (k.to_string(), format!("[[attack.rule]]\n{r}\n")))
        .collect();
    cases.push(("all".into(), all));
    let plain = g.out.join("sim-none");
    let none = scenario(&g.out, "none", "");
    ok(&platoon(&[
        "sim",
        &none.to_string_lossy(),
        "--out",
        &plain.to_string_lossy(),
    ]));
    let unattacked = std::fs::read_to_string(plain.join("trajectory.csv")).unwrap_or_default();
    for (name, rules) in &cases {
        let scn = scenario(&g.out, name, rules);
        let scn = scn.to_string_lossy();
        let (emu, sim) = (
            g.out.join(format!("emu-{name}")),
            g.out.join(format!("sim-{name}")),
        );
        let run_id = format!("{}{}", g.run_id, name.replace('_', ""));
        let _guard = platoon_emu::ipc::CleanupGuard::new(
            platoon_emu::ipc::RunPrefix::new(&run_id).unwrap_or_else(|e| panic!("{e}")),
        );
        ok(&platoon(&[
            "run",
            &scn,
            "--lockstep",
            "--run-id",
            &run_id,
            "--out",
            &emu.to_string_lossy(),
        ]));
        ok(&platoon(&["sim", &scn, "--out", &sim.to_string_lossy()]));
        for f in ["trajectory.csv", "attacks.csv"] {
            assert_same_lines(&emu.join(f), &sim.join(f));
        }
        // The realised counts are the same in both engines, and every rule acted.
        let (se, ss) = (
            json(&emu.join("summary.json")),
            json(&sim.join("summary.json")),
        );
        assert_eq!(se["attack_rules"], ss["attack_rules"], "{name}");
        let tallies = ss["attack_rules"].as_array().cloned().unwrap_or_default();
        assert_eq!(tallies.len(), if name == "all" { 7 } else { 1 }, "{name}");
        assert!(
            tallies.iter().all(|t| t["packets"].as_u64() > Some(0)),
            "{name}: {tallies:?}"
        );
        let csv = std::fs::read_to_string(sim.join("attacks.csv")).unwrap_or_default();
        assert!(csv.lines().skip(1).all(|l| l.starts_with("rule[")), "{csv}");
        assert!(csv.lines().count() > 1, "{name}: no rows");
        // Each rule acts on this run (so the equality above is not that of two plain runs).
        let traj = std::fs::read_to_string(sim.join("trajectory.csv")).unwrap_or_default();
        assert!(!traj.is_empty() && traj != unattacked, "{name}: no effect");
    }
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}

/// In real time the gate hands held packets over on time: every queued or delayed packet goes
/// out at the leader beacon before its due step (none late), and the gate releases exactly
/// as many as the core model does when the simulator drives it. The rules hold the leader's
/// beacons, which the plant sends at every step whatever the vehicles' timing.
#[test]
fn real_time_gate_releases_held_packets_on_their_due_step() {
    let g = RunGuard::new("release");
    let rules = "[[attack.rule]]\nkind = \"queue\"\nwindows = [[0.5, 1.5]]\ntargets = \"leader\"\n\
                 [[attack.rule]]\nkind = \"delay\"\ndelay = 0.03\njitter = 0.05\nseed = 3\n\
                 windows = [[1.6, 2.5]]\ntargets = \"leader\"\n";
    let scn = scenario(&g.out, "release", rules);
    let out = g.out.join("rt");
    ok(&platoon(&[
        "run",
        &scn.to_string_lossy(),
        "--run-id",
        &g.run_id,
        "--out",
        &out.to_string_lossy(),
    ]));
    let s = json(&out.join("summary.json"));
    assert_eq!(s["engine"], "emulator-realtime");
    let procs = s["emulator"]["processes"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let gate = procs
        .iter()
        .find(|p| p["process"] == "gate")
        .unwrap_or_else(|| panic!("no gate report: {procs:?}"));
    let model = platoon_emu::config::load_scenario(&scn).unwrap_or_else(|e| panic!("{e}"));
    let (expected, _) = platoon_emu::core::network::realised_gate(&model).releases();
    assert!(expected > 100, "the rules must hold packets: {expected}");
    assert_eq!(gate["counters"]["released_late"], 0, "{gate}");
    assert_eq!(gate["counters"]["released"], expected, "{gate}");
    assert!(g.leftovers().is_empty(), "{:?}", g.leftovers());
}
