//! `platoon campaign replay` reproduces a row of a finished campaign from its folder alone
//! (simulator and lockstep emulator); `campaign --set` changes the base before the axes;
//! bad axis values are refused before the first run; `--out` is replaced as a whole.

mod common;

use common::{ok, platoon, repo, TempDir};
use std::path::Path;

/// A scratch folder removed when dropped.
/// A campaign over the thesis platoon with random DoS: 2 strategies x 2 fractions x
/// 2 frequencies x 2 repeats = 16 runs; `fractions` replaces the fraction values.
fn campaign(dir: &TempDir, name: &str, fractions: &str, duration: f64) -> String {
    let text = format!(
        r#"base = "{}"
[campaign]
repeats = 2
seed = 3
[outcome]
window = 2.0
[set.scenario]
duration = {duration:?}
[set.attack]
windows = []
generator = "random"
[[axis]]
key = "controller.strategy"
values = ["zero", "observer"]
[[axis]]
key = "attack.fraction"
values = {fractions}
[[axis]]
key = "attack.frequency"
values = [0.2, 0.5]
"#,
        repo("config/thesis_case2.toml").display()
    );
    let path = dir.path(name);
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    path
}

fn text(path: &str) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Row `id` of a results file (the header skipped).
fn row(csv: &str, id: u64) -> String {
    text(csv)
        .lines()
        .skip(1)
        .find(|l| l.split(',').next() == Some(&id.to_string()))
        .unwrap_or_else(|| panic!("{csv}: no row {id}"))
        .to_string()
}

fn stdout(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn replay_reproduces_simulated_rows_and_notices_a_changed_one() {
    let dir = TempDir::new("replay-sim");
    let file = campaign(&dir, "c.toml", "[0.2, 0.6]", 20.0);
    let out = dir.path("out");
    ok(&platoon(&["campaign", &file, "--out", &out]));
    // The folder defines its runs alone: the campaign file is gone before the replays.
    std::fs::remove_file(&file).unwrap_or_else(|e| panic!("{e}"));
    let csv = format!("{out}/results.csv");
    for id in [0u64, 7, 13] {
        let run = dir.path(&format!("run{id}"));
        let o = platoon(&["campaign", "replay", &out, &id.to_string(), "--out", &run]);
        ok(&o);
        let printed = stdout(&o);
        assert!(
            printed.contains("replay matches results.csv exactly"),
            "{printed}"
        );
        assert!(
            printed.contains(&format!("run {id} (point {}", id / 2)),
            "{printed}"
        );
        // A normal run folder: what `platoon sim` writes, the scenario of this row.
        for f in [
            "trajectory.csv",
            "summary.json",
            "scenario.toml",
            "attacks.csv",
        ] {
            assert!(Path::new(&run).join(f).is_file(), "{run}: no {f}");
        }
        let fields: Vec<String> = row(&csv, id).split(',').map(String::from).collect();
        let scenario = text(&format!("{run}/scenario.toml"));
        assert!(
            scenario.contains(&format!("strategy = \"{}\"", fields[4])),
            "{scenario}"
        );
        assert!(
            scenario.contains(&format!("seed = {}", fields[3])),
            "{scenario}"
        );
        // The run folder replays to the same trajectory through `platoon sim`.
        let again = dir.path(&format!("sim{id}"));
        ok(&platoon(&[
            "sim",
            &format!("{run}/scenario.toml"),
            "--out",
            &again,
        ]));
        common::assert_same_lines(
            &Path::new(&run).join("trajectory.csv"),
            &Path::new(&again).join("trajectory.csv"),
        );
    }
    // A stored figure edited by hand: the replay says which column and exits 1.
    let stored = row(&csv, 7);
    let mut fields: Vec<String> = stored.split(',').map(String::from).collect();
    let rms = 7 + 9; // run_id, point, repeat, seed, 3 axes, strategy..max_abs, rms
    fields[rms] = "0.123".into();
    std::fs::write(&csv, text(&csv).replace(&stored, &fields.join(",")))
        .unwrap_or_else(|e| panic!("{e}"));
    let o = platoon(&["campaign", "replay", &out, "7", "--out", &dir.path("r7")]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("DIFFERS: stored 0.123"),
        "{}",
        stdout(&o)
    );
    assert!(stderr(&o).contains("rms_spacing_error"), "{}", stderr(&o));
    // A run id the campaign does not have is the user's mistake.
    let o = platoon(&["campaign", "replay", &out, "16", "--out", &dir.path("r16")]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("run 16 is not in the campaign"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn replay_reproduces_an_emulated_row() {
    let dir = TempDir::new("replay-emu");
    let file = campaign(&dir, "c.toml", "[0.2, 0.6]", 4.0);
    let out = dir.path("out");
    ok(&platoon(&[
        "campaign",
        &file,
        "--out",
        &out,
        "--emulate",
        "--runs",
        "3",
    ]));
    let run = dir.path("run2");
    let o = platoon(&["campaign", "replay", &out, "2", "--out", &run]);
    ok(&o);
    let printed = stdout(&o);
    assert!(printed.contains("engine emulator-lockstep"), "{printed}");
    assert!(
        printed.contains("replay matches results.csv exactly"),
        "{printed}"
    );
    assert!(Path::new(&run).join("trajectory.csv").is_file());
    assert!(Path::new(&run).join("processes").is_dir());
}

#[test]
fn campaign_set_changes_the_base_and_is_part_of_its_inputs() {
    let dir = TempDir::new("replay-set");
    let file = campaign(&dir, "c.toml", "[0.2, 0.6]", 20.0);
    let (plain, set) = (dir.path("plain"), dir.path("set"));
    ok(&platoon(&[
        "campaign", &file, "--out", &plain, "--runs", "4",
    ]));
    ok(&platoon(&[
        "campaign",
        &file,
        "--out",
        &set,
        "--runs",
        "4",
        "--set",
        "scenario.duration=12.5",
    ]));
    // The base of the folder and the definition replays read carry the override.
    assert!(text(&format!("{plain}/scenario.toml")).contains("duration = 20.0"));
    assert!(text(&format!("{set}/scenario.toml")).contains("duration = 12.5"));
    assert!(text(&format!("{set}/campaign.toml")).contains("duration = 12.5"));
    // Every row changes (another horizon), the axis columns do not.
    let (a, b) = (
        text(&format!("{plain}/results.csv")),
        text(&format!("{set}/results.csv")),
    );
    for (x, y) in a.lines().skip(1).zip(b.lines().skip(1)) {
        assert_ne!(x, y);
        let axes = |r: &str| r.split(',').take(7).collect::<Vec<_>>().join(",");
        assert_eq!(axes(x), axes(y));
    }
    let o = platoon(&["campaign", "replay", &set, "3", "--out", &dir.path("r3")]);
    ok(&o);
    assert!(text(&format!("{}/scenario.toml", dir.path("r3"))).contains("duration = 12.5"));
    // Resuming with another --set would mix rows of two bases: refused.
    let o = platoon(&[
        "campaign",
        &file,
        "--out",
        &set,
        "--resume",
        "--set",
        "scenario.duration=13",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("--set overrides changed"),
        "{}",
        stderr(&o)
    );
    // A key the schema does not have is named, before any folder exists.
    let fresh = dir.path("fresh");
    let o = platoon(&[
        "campaign",
        &file,
        "--out",
        &fresh,
        "--set",
        "scenario.durration=3",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("scenario.durration"), "{}", stderr(&o));
    assert!(!Path::new(&fresh).exists());
}

#[test]
fn a_bad_axis_value_exits_2_before_the_first_run() {
    let dir = TempDir::new("replay-bad-value");
    let file = campaign(&dir, "c.toml", "[0.2, 1.5]", 20.0);
    let out = dir.path("out");
    let o = platoon(&["campaign", &file, "--out", &out]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("attack.fraction") && err.contains("c.toml") && err.contains("1.5"),
        "{err}"
    );
    assert!(!err.contains("runs planned"), "a run started: {err}");
    assert!(!Path::new(&out).exists(), "{out} was created");
    // The good points alone run.
    ok(&platoon(&["campaign", &file, "--out", &out, "--runs", "2"]));
}

#[test]
fn out_is_replaced_as_a_whole_and_foreign_folders_are_refused() {
    let dir = TempDir::new("replay-out-policy");
    let file = campaign(&dir, "c.toml", "[0.2, 0.6]", 20.0);
    let out = dir.path("out");
    ok(&platoon(&["campaign", &file, "--out", &out, "--runs", "6"]));
    std::fs::write(format!("{out}/stale.txt"), "old").unwrap_or_else(|e| panic!("{e}"));
    ok(&platoon(&["campaign", &file, "--out", &out, "--runs", "2"]));
    assert_eq!(text(&format!("{out}/results.csv")).lines().count(), 3);
    assert!(!Path::new(&format!("{out}/stale.txt")).exists());
    assert!(common::partials(Path::new(&out)).is_empty());
    // A folder of other files is never replaced, by any subcommand.
    let foreign = dir.path("foreign");
    std::fs::create_dir_all(&foreign).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(format!("{foreign}/notes.txt"), "mine").unwrap_or_else(|e| panic!("{e}"));
    let scenario = repo("config/thesis_case1.toml").display().to_string();
    for args in [
        vec!["campaign", file.as_str(), "--out", foreign.as_str()],
        vec!["sim", scenario.as_str(), "--out", foreign.as_str()],
        vec!["synth", scenario.as_str(), "--out", foreign.as_str()],
        vec!["analyze", scenario.as_str(), "--out", foreign.as_str()],
        vec!["campaign", "merge", out.as_str(), "--out", foreign.as_str()],
        vec![
            "campaign",
            "replay",
            out.as_str(),
            "1",
            "--out",
            foreign.as_str(),
        ],
    ] {
        let o = platoon(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("not a platoon output folder"),
            "{args:?}: {}",
            stderr(&o)
        );
        assert_eq!(text(&format!("{foreign}/notes.txt")), "mine");
    }
    // synth replaces its own folder as a whole.
    let synth = dir.path("synth");
    ok(&platoon(&["synth", &scenario, "--out", &synth]));
    std::fs::write(format!("{synth}/stale.txt"), "old").unwrap_or_else(|e| panic!("{e}"));
    ok(&platoon(&["synth", &scenario, "--out", &synth]));
    assert!(Path::new(&format!("{synth}/gains.json")).is_file());
    assert!(!Path::new(&format!("{synth}/stale.txt")).exists());
    // analyze too: a second strategy list leaves no certificate of the first.
    let cert = dir.path("cert");
    let args = |s: &'static str| {
        // Which files appear is what counts here, not the clock members (CI time).
        vec![
            "analyze",
            scenario.as_str(),
            "--set",
            "certificate.clock=false",
            "--strategy",
            s,
            "--out",
            cert.as_str(),
        ]
    };
    ok(&platoon(&args("zero,observer")));
    assert!(Path::new(&format!("{cert}/certificate_zero.json")).is_file());
    ok(&platoon(&args("observer")));
    assert!(Path::new(&format!("{cert}/certificate.json")).is_file());
    assert!(!Path::new(&format!("{cert}/certificate_zero.json")).exists());
}
