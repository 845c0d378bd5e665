//! Self-describing, replayable run folders: `scenario.toml`, the provenance keys of
//! `summary.json` (and of the other commands' top-level JSON), the leader rows and the
//! `attacked` column of `trajectory.csv`, and `attacks.csv`.

mod common;

use common::{json, ok, platoon, repo};
use std::path::{Path, PathBuf};

/// A fresh folder under the temp dir, removed when dropped.
struct Dir(PathBuf);

impl Dir {
    fn new(name: &str) -> Self {
        let d = std::env::temp_dir().join(format!("pe-prov-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{e}"));
        Self(d)
    }

    fn path(&self, name: &str) -> String {
        self.0.join(name).to_string_lossy().into_owned()
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// SHA-256 of a file as an independent program computes it (`sha256sum`), or None when the
/// machine has none.
fn sha256sum(path: &Path) -> Option<String> {
    let out = std::process::Command::new("sha256sum")
        .arg(path)
        .output()
        .ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    out.status
        .success()
        .then(|| text.split_whitespace().next().map(str::to_string))?
}

/// The provenance keys of a top-level JSON object: tool, the scenario file as given and an
/// independent hash of it, the argument vector, an RFC 3339 UTC time.
fn assert_provenance(v: &serde_json::Value, scenario: Option<&str>, command_has: &str) {
    assert_eq!(v["tool"]["name"], "platoon-emu", "{v}");
    assert_eq!(v["tool"]["version"], env!("CARGO_PKG_VERSION"));
    let git = &v["tool"]["git"];
    assert!(
        git.is_null() || git.as_str().is_some_and(|g| g.len() == 40),
        "{git}"
    );
    match scenario {
        Some(file) => {
            assert_eq!(v["scenario_file"], file);
            let hash = v["scenario_sha256"].as_str().unwrap_or_default();
            assert_eq!(hash.len(), 64, "{hash}");
            // Without sha256sum, the FIPS vectors of the unit tests stand for it.
            if let Some(expected) = sha256sum(Path::new(file)) {
                assert_eq!(hash, expected, "{file}");
            }
        }
        None => {
            assert!(
                v["scenario_file"].is_null() && v["scenario_sha256"].is_null(),
                "{v}"
            );
        }
    }
    let command: Vec<&str> = v["command"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_str()).collect())
        .unwrap_or_default();
    assert!(command.contains(&command_has), "{command:?}");
    assert!(command[0].ends_with("platoon"), "{command:?}");
    let created = v["created"].as_str().unwrap_or_default();
    let b = created.as_bytes();
    assert!(
        b.len() == 20 && b[4] == b'-' && b[10] == b'T' && b[19] == b'Z' && created >= "2025",
        "{created}"
    );
}

#[test]
fn sim_folders_hold_their_scenario_and_provenance_and_replay_byte_for_byte() {
    let d = Dir::new("sim");
    let file = repo("config/thesis_case1.toml");
    let file = file.to_string_lossy();
    let (one, cmp) = (d.path("one"), d.path("cmp"));
    ok(&platoon(&[
        "sim",
        &file,
        "--strategy",
        "zero",
        "--out",
        &one,
    ]));
    ok(&platoon(&[
        "sim",
        &file,
        "--compare",
        "hold,observer",
        "--out",
        &cmp,
    ]));
    for (dir, strategy) in [
        (PathBuf::from(&one), "zero"),
        (Path::new(&cmp).join("hold"), "hold"),
        (Path::new(&cmp).join("observer"), "observer"),
    ] {
        let summary = json(&dir.join("summary.json"));
        assert_provenance(&summary, Some(&file), "sim");
        // summary.json keeps its order: the figures first, the provenance keys last.
        let text = read(&dir.join("summary.json"));
        let at = |k: &str| text.find(&format!("\"{k}\"")).unwrap_or(usize::MAX);
        assert!(at("scenario") < at("duration") && at("duration") < at("tool"));
        assert!(at("tool") < at("scenario_file") && at("command") < at("created"));
        // The effective scenario: the override and every default written out.
        let toml = read(&dir.join("scenario.toml"));
        assert!(
            toml.contains(&format!("strategy = \"{strategy}\"")),
            "{toml}"
        );
        assert!(
            toml.contains("peer_timeout = 5.0") && toml.contains("seed = 0"),
            "{toml}"
        );
        // Replayed without any flag, it gives the same rows and the same scenario.toml.
        let again = format!("{}-replay", dir.display());
        let scenario = dir.join("scenario.toml");
        ok(&platoon(&[
            "sim",
            &scenario.to_string_lossy(),
            "--out",
            &again,
        ]));
        for f in ["trajectory.csv", "scenario.toml", "attacks.csv"] {
            assert_eq!(
                std::fs::read(dir.join(f)).ok(),
                std::fs::read(Path::new(&again).join(f)).ok(),
                "{f} of the replay of {}",
                dir.display()
            );
        }
        let replayed = json(&Path::new(&again).join("summary.json"));
        assert_provenance(&replayed, Some(&scenario.to_string_lossy()), "sim");
    }
    // The strategies differ, so the replays compare something.
    assert_ne!(
        std::fs::read(Path::new(&one).join("trajectory.csv")).ok(),
        std::fs::read(Path::new(&cmp).join("observer/trajectory.csv")).ok()
    );
}

/// Rows of trajectory.csv as (t, vehicle, fields).
fn rows(dir: &Path) -> Vec<(f64, usize, Vec<String>)> {
    let text = read(&dir.join("trajectory.csv"));
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("t,vehicle,p,v,a,u,spacing_error,mode,attacked,dos,delay,queue,replay,fdi,burst_loss,latency")
    );
    lines
        .map(|l| {
            let f: Vec<String> = l.split(',').map(str::to_string).collect();
            assert_eq!(f.len(), 16, "{l}");
            let t = f[0].parse().unwrap_or(f64::NAN);
            let v = f[1].parse().unwrap_or(usize::MAX);
            (t, v, f)
        })
        .collect()
}

/// Whether the control step at `t` lies in one of `windows` (half-open, on the 0.01 s grid).
fn inside(t: f64, windows: &[(f64, f64)]) -> bool {
    let k = (t * 100.0).round() as i64;
    windows
        .iter()
        .any(|&(s, e)| k >= (s * 100.0).round() as i64 && k < (e * 100.0).round() as i64)
}

#[test]
fn attacked_is_one_exactly_inside_the_thesis_windows_and_the_leader_row_leads() {
    let d = Dir::new("attacked");
    let out = d.path("case1");
    ok(&platoon(&[
        "sim",
        &repo("config/thesis_case1.toml").to_string_lossy(),
        "--out",
        &out,
    ]));
    let windows = [(0.0, 10.0), (16.0, 35.0)];
    let all = rows(Path::new(&out));
    assert_eq!(all.len(), 6501 * 7, "leader + 6 followers per step");
    let (mut marked, mut clear) = (0, 0);
    for (i, (t, v, f)) in all.iter().enumerate() {
        assert_eq!(*v, i % 7, "vehicle 0 first, then 1..6, at row {i}");
        if *v == 0 {
            // The leader: its command is its acceleration; no error, mode or attack.
            assert_eq!(f[5], f[4], "{f:?}");
            assert!(f[6..].iter().all(|x| x == "0"), "{f:?}");
            continue;
        }
        let expected = if inside(*t, &windows) { "1" } else { "0" };
        assert_eq!(f[8], expected, "t = {t}, vehicle {v}");
        // Only `[attack]` windows: the dos kind column is `attacked`, the other kinds are 0.
        assert_eq!(f[9], expected, "dos column, t = {t}, vehicle {v}");
        assert!(f[10..].iter().all(|x| x == "0"), "{f:?}");
        if expected == "1" {
            marked += 1;
        } else {
            clear += 1;
        }
    }
    // [0, 10) and [16, 35): 2900 steps of 6501, for each of the 6 followers.
    assert_eq!((marked, clear), (2900 * 6, 3601 * 6));
    assert_eq!(
        read(&Path::new(&out).join("attacks.csv")),
        "rule,kind,start,end,targets\n0,window,0,10,all\n0,window,16,35,all\n"
    );

    // Only the link 2 -> 3 under attack: follower 3 alone is marked, inside the windows.
    let text =
        read(&repo("config/thesis_case1.toml")).replace("targets = \"all\"", "targets = [[2, 3]]");
    let file = d.0.join("one_link.toml");
    std::fs::write(&file, text).unwrap_or_else(|e| panic!("{e}"));
    let out = d.path("one_link");
    ok(&platoon(&["sim", &file.to_string_lossy(), "--out", &out]));
    for (t, v, f) in rows(Path::new(&out)) {
        let expected = if v == 3 && inside(t, &windows) {
            "1"
        } else {
            "0"
        };
        assert_eq!(f[8], expected, "t = {t}, vehicle {v}");
        // Only `[attack]` windows: the dos kind column is `attacked`, the other kinds are 0.
        assert_eq!(f[9], expected, "dos column, t = {t}, vehicle {v}");
        assert!(f[10..].iter().all(|x| x == "0"), "{f:?}");
    }
    assert!(read(&Path::new(&out).join("attacks.csv")).ends_with("0,window,16,35,2>3\n"));
}

#[test]
fn attacks_csv_lists_generated_windows_as_the_gate_applies_them() {
    let d = Dir::new("gen");
    let file = d.0.join("periodic.toml");
    std::fs::write(
        &file,
        "[scenario]\nduration = 10.0\n[platoon]\nfollowers = 2\ngap = 5.0\n\
         [attack]\ngenerator = \"periodic\"\nperiod = 4.0\nduration = 1.5\nphase = 0.5\ntargets = \"leader\"\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out = d.path("periodic");
    ok(&platoon(&["sim", &file.to_string_lossy(), "--out", &out]));
    assert_eq!(
        read(&Path::new(&out).join("attacks.csv")),
        "rule,kind,start,end,targets\n0,periodic,0.5,2,leader\n0,periodic,4.5,6,leader\n\
         0,periodic,8.5,10,leader\n"
    );
    // Under `leader` both followers (plf: each hears the leader) are marked in the windows.
    let windows = [(0.5, 2.0), (4.5, 6.0), (8.5, 10.0)];
    for (t, v, f) in rows(Path::new(&out)) {
        let expected = if v > 0 && inside(t, &windows) {
            "1"
        } else {
            "0"
        };
        assert_eq!(f[8], expected, "t = {t}, vehicle {v}");
        // Only `[attack]` windows: the dos kind column is `attacked`, the other kinds are 0.
        assert_eq!(f[9], expected, "dos column, t = {t}, vehicle {v}");
        assert!(f[10..].iter().all(|x| x == "0"), "{f:?}");
    }
    let random = d.0.join("random.toml");
    std::fs::write(
        &random,
        "[scenario]\nduration = 30.0\n[platoon]\nfollowers = 2\ngap = 5.0\n\
         [attack]\ngenerator = \"random\"\nfrequency = 0.5\nfraction = 0.3\nseed = 42\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out = d.path("random");
    ok(&platoon(&["sim", &random.to_string_lossy(), "--out", &out]));
    let text = read(&Path::new(&out).join("attacks.csv"));
    let listed: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!((f[0], f[1], f[4]), ("0", "random", "all"), "{l}");
            (
                f[2].parse().unwrap_or(f64::NAN),
                f[3].parse().unwrap_or(f64::NAN),
            )
        })
        .collect();
    assert!(listed.len() > 3, "{text}");
    // The column agrees with the listed windows row by row, and the summary's onsets too.
    for (t, v, f) in rows(Path::new(&out)) {
        let expected = if v > 0 && inside(t, &listed) {
            "1"
        } else {
            "0"
        };
        assert_eq!(f[8], expected, "t = {t}, vehicle {v}");
        // Only `[attack]` windows: the dos kind column is `attacked`, the other kinds are 0.
        assert_eq!(f[9], expected, "dos column, t = {t}, vehicle {v}");
        assert!(f[10..].iter().all(|x| x == "0"), "{f:?}");
    }
    let summary = json(&Path::new(&out).join("summary.json"));
    assert_eq!(summary["attack"]["onsets"], listed.len());
}

#[test]
fn synth_and_bench_folders_describe_themselves() {
    let d = Dir::new("synth");
    let file = repo("config/thesis_case2.toml");
    let file = file.to_string_lossy();
    let out = d.path("synth");
    ok(&platoon(&["synth", &file, "--out", &out]));
    let gains = json(&Path::new(&out).join("gains.json"));
    assert_provenance(&gains, Some(&file), "synth");
    let text = read(&Path::new(&out).join("gains.json"));
    assert!(text.find("\"k\"") < text.find("\"tool\""), "gains first");
    let toml = read(&Path::new(&out).join("scenario.toml"));
    assert!(toml.contains("name = \"thesis-case2\""), "{toml}");

    let bench = d.path("bench");
    ok(&platoon(&[
        "bench",
        "sim",
        "--samples",
        "1",
        "--only",
        "sim-thesis",
        "--out",
        &bench,
    ]));
    let meta = json(&Path::new(&bench).join("bench-meta.json"));
    assert_provenance(&meta, None, "bench");
    assert!(meta["command"].is_array() && meta["environment"].is_object());
    assert!(read(&Path::new(&bench).join("scenario.toml")).contains("thesis-case2"));
}

/// Each rule's kind has its column: 1 exactly for the followers whose incoming links the rule
/// covers, inside its window (always-on latency: every step), and the figure shades each
/// kind in its own colour with a legend entry.
#[test]
fn kind_columns_mark_each_rule_inside_its_window_on_its_links() {
    let d = Dir::new("kinds");
    let file = d.0.join("kinds.toml");
    std::fs::write(
        &file,
        "[scenario]\nduration = 6.0\n[platoon]\nfollowers = 3\ngap = 5.0\n\
         [[attack.rule]]\nkind = \"delay\"\ndelay = 0.05\nwindows = [[1.0, 2.0]]\ntargets = [[0, 1]]\n\
         [[attack.rule]]\nkind = \"fdi\"\nbias = [0.5, 0.0, 0.0]\nwindows = [[3.0, 4.5]]\ntargets = [[1, 2]]\n\
         [[attack.rule]]\nkind = \"latency\"\nbase = 0.002\n",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let out = d.path("kinds");
    ok(&platoon(&["sim", &file.to_string_lossy(), "--out", &out]));
    let (mut delayed, mut altered) = (0, 0);
    for (t, v, f) in rows(Path::new(&out)) {
        if v == 0 {
            continue;
        }
        let delay = v == 1 && inside(t, &[(1.0, 2.0)]);
        let fdi = v == 2 && inside(t, &[(3.0, 4.5)]);
        let bit = |b: bool| if b { "1" } else { "0" };
        let expected = ["0", "0", bit(delay), "0", "0", bit(fdi), "0", "1"];
        assert_eq!(&f[8..], expected, "t = {t}, vehicle {v}");
        delayed += usize::from(delay);
        altered += usize::from(fdi);
    }
    assert_eq!((delayed, altered), (100, 150));
    let svg = read(&Path::new(&out).join("spacing.svg"));
    for (label, colour) in [("delay", "#ff7f0e"), ("fdi", "#e377c2")] {
        assert!(svg.contains(&format!(">{label}</text>")), "legend {label}");
        assert!(
            svg.contains(&format!("fill=\"{colour}\"")),
            "colour {colour}"
        );
    }
    assert!(
        svg.contains("latency on every step"),
        "always-on latency is a note"
    );
}
