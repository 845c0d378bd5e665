//! Campaigns against the certified peak bound (`safety` of certificate.json,
//! docs/campaigns.md#certified-safety): `config/campaign_safety.toml` on a two-follower thesis
//! platoon with the certificate of `platoon analyze --accel-bound 2` has no run above its bound;
//! the same runs against a bound scaled down are caught; `certified_safe` marks the runs inside
//! the class; a class point keeps only its DoS patterns; runs from the certified scenario's
//! own start get the forced plus free bound.

mod common;

use common::TempDir;
use platoon_emu::campaign::load_campaign;
use platoon_emu::core::attack::DosSchedule;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn platoon(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_platoon"))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot start platoon: {e}"))
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "platoon failed: {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn repo(path: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(path)
        .display()
        .to_string()
}

fn json(path: &str) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// `platoon analyze` of the thesis platoon cut to two followers, observer, `|a0| <= 2`,
/// starting at `positions`, with `extra` settings; returns the certificate's path.
fn certificate(dir: &TempDir, name: &str, positions: &str, extra: &[&str]) -> String {
    let out = dir.path(name);
    let pos = format!("platoon.initial_positions={positions}");
    let mut args = vec![
        "analyze".to_string(),
        repo("config/thesis_case2.toml"),
        "--strategy".into(),
        "observer".into(),
        "--accel-bound".into(),
        "2".into(),
        "--set".into(),
        "platoon.followers=2".into(),
        "--set".into(),
        pos,
        "--out".into(),
        out.clone(),
    ];
    for e in extra {
        args.push("--set".into());
        args.push(e.to_string());
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    ok(&platoon(&refs));
    format!("{out}/certificate.json")
}

/// `config/campaign_safety.toml` on two followers into `dir/name`, with `extra` overrides.
fn campaign(dir: &TempDir, name: &str, cert: &str, extra: &[&str]) -> (String, String) {
    let out = dir.path(name);
    let file = repo("config/campaign_safety.toml");
    let mut args = vec![
        "campaign",
        file.as_str(),
        "--out",
        out.as_str(),
        "--set",
        "platoon.followers=2",
        "--certificate",
        cert,
    ];
    for e in extra {
        args.extend(["--set", e]);
    }
    let stdout = ok(&platoon(&args));
    (out, stdout)
}

/// A copy of certificate `cert` at `to` with its `safety` changed by `edit`.
fn edited(cert: &str, to: &str, edit: impl FnOnce(&mut Value)) -> String {
    let mut v = json(cert);
    edit(&mut v["safety"]);
    std::fs::write(to, v.to_string()).unwrap_or_else(|e| panic!("{to}: {e}"));
    to.to_string()
}

/// The reports of campaign folder `from` again with certificate `cert` (`merge` of one folder).
fn rereport(from: &str, to: &str, cert: &str) -> Value {
    ok(&platoon(&[
        "campaign",
        "merge",
        from,
        "--out",
        to,
        "--certificate",
        cert,
    ]));
    json(&format!("{to}/summary.json"))
}

/// Column `name` of every row of `dir/results.csv`, with the run ids.
fn column(dir: &str, name: &str) -> Vec<(u64, String)> {
    let text = std::fs::read_to_string(format!("{dir}/results.csv")).unwrap_or_default();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let c = header
        .iter()
        .position(|h| *h == name)
        .unwrap_or_else(|| panic!("no column {name}: {header:?}"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap_or(u64::MAX), f[c].to_string())
        })
        .collect()
}

/// Runs of `safety.outside_by_reason` whose reason contains `text`.
fn reason(safety: &Value, text: &str) -> u64 {
    safety["outside_by_reason"]
        .as_object()
        .map(|m| {
            m.iter()
                .filter(|(k, _)| k.contains(text))
                .filter_map(|(_, n)| n.as_u64())
                .sum()
        })
        .unwrap_or(0)
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default()
}

/// The observer's certificate holds over every run inside its class, and a bound scaled down
/// to 1 % is caught; `certified_safe` is `false` inside (the bound, 13 and 18 m, exceeds the
/// 10 m gap) and empty outside; runs above the accel bound are counted outside.
#[test]
fn safety_campaign_is_sound_and_a_small_bound_is_caught() {
    let dir = TempDir::new("campaign-safety");
    let cert = certificate(&dir, "an", "[-10.0, -20.0]", &[]);
    let (out, stdout) = campaign(&dir, "c", &cert, &[]);
    assert!(
        stdout.contains("safety soundness count (certified runs above their peak bound): 0"),
        "{stdout}"
    );
    let s = json(&format!("{out}/summary.json"));
    assert_eq!(s["safety_soundness_count"], 0, "{s}");
    let obs = &s["strategies"]["observer"];
    let safety = &obs["safety"];
    let inside = safety["inside"].as_u64().unwrap_or(0);
    assert!(inside >= 900, "{safety}");
    assert_eq!(safety["inside_formation"], inside);
    assert_eq!(safety["violations"], 0);
    assert_eq!(safety["inside_collisions"], 0);
    // A third of the runs end at 2.5 m/s², above the bound.
    let accel = reason(safety, "accelerates up to 2.5");
    assert!(accel >= 400, "{safety}");
    assert_eq!(safety["outside"], accel);
    assert_eq!(inside + accel, obs["runs"].as_u64().unwrap_or(0));
    // Sound: every ratio at least 1; the bound is far from tight.
    let cons = &obs["safety_conservatism"];
    let per = floats(&cons["per_follower"]);
    assert_eq!(per.len(), 2, "{cons}");
    assert!(per.iter().all(|&r| r >= 1.0), "{cons}");
    assert!(cons["overall"].as_f64().is_some_and(|r| r >= 1.0), "{cons}");
    let bound = floats(&safety["forced_max_spacing_error"]);
    let seen = floats(&safety["realised_max_spacing_error"]);
    for i in 0..2 {
        assert!(seen[i] > 0.0 && seen[i] <= bound[i], "{safety}");
        assert!(
            (bound[i] / seen[i] - per[i]).abs() < 1e-9 * per[i],
            "{safety}"
        );
    }
    // Formation runs leave the V check nothing but round-off to follow.
    assert_eq!(obs["soundness"]["v_violations"], 0);
    assert!(obs["soundness"]["v_unchecked_reason"]
        .as_str()
        .is_some_and(|r| r.contains("starts in formation")));
    // certified_safe: false inside (the bound does not keep the gap), empty outside.
    let marks = column(&out, "certified_safe");
    let falses = marks.iter().filter(|(_, m)| m == "false").count();
    let empty = marks.iter().filter(|(_, m)| m.is_empty()).count();
    assert_eq!((falses as u64, empty as u64), (inside, accel));
    let map = std::fs::read_to_string(format!("{out}/map.svg")).unwrap_or_default();
    assert!(
        map.contains("no certified-safe region: the peak bound"),
        "map"
    );

    // The same runs against a bound of 1 %: caught.
    let small = edited(&cert, &dir.path("small.json"), |s| {
        for k in ["forced_max_spacing_error", "max_spacing_error"] {
            let scaled: Vec<f64> = floats(&s[k]).iter().map(|b| b * 0.01).collect();
            s[k] = serde_json::json!(scaled);
        }
    });
    let bad = rereport(&out, &dir.path("small"), &small);
    let count = bad["safety_soundness_count"].as_u64().unwrap_or(0);
    assert!(count > 0 && count <= inside, "{bad}");
    let cons = &bad["strategies"]["observer"]["safety_conservatism"];
    assert!(
        floats(&cons["per_follower"]).iter().any(|&r| r < 1.0),
        "{cons}"
    );
}

/// With a gap of 30 m the same bound keeps every gap positive: `certified_safe` is `true` for
/// every run inside, and map.svg shades the certified-safe region.
#[test]
fn certified_safe_when_the_bound_keeps_every_gap() {
    let dir = TempDir::new("campaign-safe");
    let cert = certificate(&dir, "an", "[-30.0, -60.0]", &["platoon.gap=30.0"]);
    let (out, _) = campaign(&dir, "c", &cert, &["platoon.gap=30.0"]);
    let s = json(&format!("{out}/summary.json"));
    let safety = &s["strategies"]["observer"]["safety"];
    let inside = safety["inside"].as_u64().unwrap_or(0);
    assert!(inside > 0, "{safety}");
    assert_eq!(safety["certified_safe"], inside, "{safety}");
    assert_eq!(s["safety_soundness_count"], 0);
    let marks = column(&out, "certified_safe");
    assert_eq!(
        marks.iter().filter(|(_, m)| m == "true").count() as u64,
        inside
    );
    assert!(!marks.iter().any(|(_, m)| m == "false"));
    let map = std::fs::read_to_string(format!("{out}/map.svg")).unwrap_or_default();
    assert!(
        map.contains("<polygon") && map.contains("certified safe: any DoS pattern"),
        "map"
    );
}

/// A class point `{F, f, eta, T0}` keeps exactly the runs whose DoS windows meet its offsets
/// (and whose leader stays inside the accel bound); the others are outside for their DoS.
#[test]
fn class_point_keeps_only_its_patterns() {
    let dir = TempDir::new("campaign-safety-class");
    let cert = certificate(&dir, "an", "[-10.0, -20.0]", &[]);
    let (out, _) = campaign(&dir, "c", &cert, &[]);
    let (fc, frac, eta, t0) = (0.4, 0.5, 2.0, 2.0);
    let point = edited(&cert, &dir.path("point.json"), |s| {
        s["class"] = serde_json::json!({"F": fc, "f": frac, "eta": eta, "T0": t0});
    });
    let to = dir.path("point");
    let s = rereport(&out, &to, &point);
    let safety = &s["strategies"]["observer"]["safety"];
    let dos = reason(safety, "DoS windows lie outside");
    let inside = safety["inside"].as_u64().unwrap_or(0);
    assert!(dos > 0 && inside > 0, "{safety}");
    assert_eq!(s["safety_soundness_count"], 0);
    // Every row's mark against the class, rebuilt from the folder.
    let c =
        load_campaign(Path::new(&format!("{to}/campaign.toml"))).unwrap_or_else(|e| panic!("{e}"));
    let in_class = |a: &DosSchedule, horizon: f64| {
        a.onset_offset(horizon, fc) <= eta && a.duration_offset(horizon, frac) <= t0
    };
    let mut checked = 0;
    for (id, mark) in column(&to, "certified_safe") {
        let (_, scn) = c.scenario(&c.run(id)).unwrap_or_else(|e| panic!("{e}"));
        let p = &scn.leader_profile;
        let accel_ok =
            p.initial_accel.abs() <= 2.0 && p.breakpoints.iter().all(|b| b.accel.abs() <= 2.0);
        let expect = accel_ok && in_class(&scn.attack, scn.timing.duration);
        assert_eq!(!mark.is_empty(), expect, "run {id}: {mark:?}");
        checked += 1;
    }
    assert_eq!(checked, 1500);
}

/// Runs from the certified scenario's own start (thesis case 2's first two positions) are
/// inside with the forced plus free bound (`max_spacing_error`, above the forced one there),
/// and no run breaks it; a run from another start is not inside from the certified start.
#[test]
fn runs_from_the_certified_start_get_forced_plus_free() {
    let dir = TempDir::new("campaign-safety-start");
    let cert = certificate(&dir, "an", "[-7.0, -15.0]", &[]);
    let c = json(&cert);
    let forced = floats(&c["safety"]["forced_max_spacing_error"]);
    let total = floats(&c["safety"]["max_spacing_error"]);
    assert!(total[1] > forced[1], "{}", c["safety"]);
    let (out, _) = campaign(
        &dir,
        "c",
        &cert,
        &["platoon.initial_positions=[-7.0, -15.0]"],
    );
    let s = json(&format!("{out}/summary.json"));
    let safety = &s["strategies"]["observer"]["safety"];
    let inside = safety["inside_certified_start"].as_u64().unwrap_or(0);
    assert!(inside > 0, "{safety}");
    assert_eq!(safety["inside"], inside);
    assert_eq!(s["safety_soundness_count"], 0);
    // The free part matters here: followers 1 and 2 start 3 m and 2 m too close.
    let seen = floats(&safety["realised_max_spacing_error"]);
    assert!(seen[0] >= 3.0 - 1e-9 && seen[1] >= 2.0 - 1e-9, "{safety}");
    assert!(seen[0] <= total[0] && seen[1] <= total[1], "{safety}");
    let (other, _) = campaign(
        &dir,
        "o",
        &cert,
        &["platoon.initial_positions=[-8.0, -15.0]"],
    );
    let o = json(&format!("{other}/summary.json"));
    assert_eq!(o["strategies"]["observer"]["safety"]["inside"], 0, "{o}");
}
