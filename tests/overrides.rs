//! `--set KEY=VALUE`, `--seed`, `--duration` on the subcommands that read a scenario: a set
//! key gives exactly the run of a file edited by hand, and a bad one exits 2 naming it before
//! anything is written.

mod common;

use common::{assert_same_lines, json, ok, platoon, repo};

#[test]
fn set_equals_the_file_edited_by_hand() {
    let dir = std::env::temp_dir().join(format!("platoon-set-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let base = repo("config/thesis_case1.toml");
    let text = std::fs::read_to_string(&base).unwrap_or_else(|e| panic!("{e}"));
    let edited = text
        .replace("duration = 65.0", "duration = 12.0")
        .replace("strategy = \"observer\"", "strategy = \"predict\"");
    assert_ne!(edited, text, "the edits apply to the file");
    let by_hand = dir.join("by_hand.toml");
    std::fs::write(&by_hand, edited).unwrap_or_else(|e| panic!("{e}"));
    let (a, b) = (dir.join("set"), dir.join("hand"));
    ok(&platoon(&[
        "sim",
        &base.to_string_lossy(),
        "--set",
        "controller.strategy=predict",
        "--duration",
        "12",
        "--out",
        &a.to_string_lossy(),
    ]));
    ok(&platoon(&[
        "sim",
        &by_hand.to_string_lossy(),
        "--out",
        &b.to_string_lossy(),
    ]));
    assert_same_lines(&a.join("trajectory.csv"), &b.join("trajectory.csv"));
    let s = json(&a.join("summary.json"));
    assert_eq!(s["strategy"], "predict");
    assert_eq!(s["steps"], 1201);
    // A different seed changes a seeded run (the random generator of the attack).
    let random = dir.join("random.toml");
    std::fs::write(
        &random,
        text.replace("duration = 65.0", "duration = 30.0")
            .replace(
                "[attack]",
                "[attack]\ngenerator = \"random\"\nfrequency = 0.2\nfraction = 0.3",
            )
            .lines()
            .filter(|l| !l.starts_with("windows"))
            .collect::<Vec<_>>()
            .join("\n"),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let fraction = |seed: &str, out: &str| {
        let dir = dir.join(out);
        ok(&platoon(&[
            "sim",
            &random.to_string_lossy(),
            "--seed",
            seed,
            "--out",
            &dir.to_string_lossy(),
        ]));
        json(&dir.join("summary.json"))["attack"]["fraction"].clone()
    };
    assert_eq!(
        fraction("1", "r1"),
        fraction("1", "r1b"),
        "same seed, same run"
    );
    assert_ne!(
        fraction("1", "r1"),
        fraction("2", "r2"),
        "the seed reaches the generator"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_set_exits_2_naming_the_key_before_writing() {
    let dir = std::env::temp_dir().join(format!("platoon-badset-{}", std::process::id()));
    let base = repo("config/thesis_case1.toml");
    let cases = [
        ("leader.nope=1", "key `leader.nope`"),
        (
            "scenario.duration=-1",
            "key `scenario.duration`: must be > 0",
        ),
        (
            "scenario.duration",
            "--set scenario.duration: expected KEY=VALUE",
        ),
        ("attack.windows=[[1.0,", "`[[1.0,` is not a TOML value"),
    ];
    for sub in ["sim", "analyze", "synth", "run"] {
        for (set, expect) in cases {
            let out = dir.join(sub);
            let o = platoon(&[
                sub,
                &base.to_string_lossy(),
                "--set",
                set,
                "--out",
                &out.to_string_lossy(),
            ]);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{sub} --set {set}: {err}");
            assert!(
                err.contains(expect),
                "{sub} --set {set}: expected `{expect}` in {err}"
            );
            assert!(!out.exists(), "{sub} --set {set} wrote {}", out.display());
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `sim --compare`: `all` is every strategy; an unknown or repeated name, or `--strategy`
/// beside it, exits 2 before any folder is made.
#[test]
fn compare_is_checked_before_anything_runs() {
    let dir = std::env::temp_dir().join(format!("platoon-compare-{}", std::process::id()));
    let base = repo("config/thesis_case1.toml");
    let out = dir.join("all");
    ok(&platoon(&[
        "sim",
        &base.to_string_lossy(),
        "--compare",
        "all",
        "--duration",
        "5",
        "--out",
        &out.to_string_lossy(),
    ]));
    for s in ["zero", "hold", "predict", "observer"] {
        assert_eq!(json(&out.join(s).join("summary.json"))["strategy"], s);
    }
    assert!(out.join("compare.svg").exists());
    let cases: [(&[&str], &str); 3] = [
        (&["--compare", "zero,nope"], "unknown strategy `nope`"),
        (
            &["--compare", "zero,hold,zero"],
            "--compare names zero twice",
        ),
        (
            &["--compare", "zero", "--strategy", "hold"],
            "--strategy and --compare exclude each other",
        ),
    ];
    for (flags, expect) in cases {
        let bad = dir.join("bad");
        let mut args = vec!["sim", base.to_str().unwrap_or_default(), "--out"];
        let bad_text = bad.to_string_lossy().to_string();
        args.push(&bad_text);
        args.extend_from_slice(flags);
        let o = platoon(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flags:?}: {err}");
        assert!(
            err.contains(expect),
            "{flags:?}: expected `{expect}` in {err}"
        );
        assert!(!bad.exists(), "{flags:?} made {}", bad.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
