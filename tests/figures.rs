//! Every figure the tool writes is a well-formed SVG document with its labelled axes: `sim`
//! (spacing, velocity, compare), `run` (latency, latency timeline), `campaign` (map) and
//! `analyze` (tolerance), each from a short run.

mod common;

use common::{ok, platoon, repo, RunGuard, TempDir};
use std::path::Path;

/// A parsed element: its name, attributes and the text directly inside it.
#[derive(Debug, Default)]
struct Element {
    name: String,
    attributes: Vec<(String, String)>,
    text: String,
}

/// Replaces the five predefined XML entities and numeric references; an unknown or
/// unterminated one is an error.
fn unescape(s: &str) -> Result<String, String> {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        let end = rest[i..]
            .find(';')
            .ok_or_else(|| format!("unterminated entity in {s:?}"))?;
        let entity = &rest[i + 1..i + end];
        let c = match entity {
            "amp" => '&',
            "lt" => '<',
            "gt" => '>',
            "quot" => '"',
            "apos" => '\'',
            e if e.starts_with("#x") => u32::from_str_radix(&e[2..], 16)
                .ok()
                .and_then(char::from_u32)
                .ok_or_else(|| format!("bad reference &{e};"))?,
            e if e.starts_with('#') => e[1..]
                .parse::<u32>()
                .ok()
                .and_then(char::from_u32)
                .ok_or_else(|| format!("bad reference &{e};"))?,
            e => return Err(format!("unknown entity &{e};")),
        };
        out.push(c);
        rest = &rest[i + end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The attributes of a start tag's inside (after the name): `name="value"` pairs, each name
/// once.
fn attributes(mut s: &str) -> Result<Vec<(String, String)>, String> {
    let mut out: Vec<(String, String)> = Vec::new();
    loop {
        s = s.trim_start();
        if s.is_empty() {
            return Ok(out);
        }
        let eq = s
            .find('=')
            .ok_or_else(|| format!("attribute without value: {s:?}"))?;
        let name = s[..eq].trim();
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_alphanumeric() || "-_:".contains(c))
        {
            return Err(format!("bad attribute name {name:?}"));
        }
        let after = s[eq + 1..].trim_start();
        let quote = after
            .chars()
            .next()
            .filter(|c| *c == '"' || *c == '\'')
            .ok_or_else(|| format!("unquoted attribute {name}"))?;
        let close = after[1..]
            .find(quote)
            .ok_or_else(|| format!("unterminated attribute {name}"))?;
        let raw = &after[1..1 + close];
        if raw.contains('<') {
            return Err(format!("'<' in attribute {name}"));
        }
        if out.iter().any(|(n, _)| n == name) {
            return Err(format!("attribute {name} twice"));
        }
        out.push((name.to_string(), unescape(raw)?));
        s = &after[close + 2..];
    }
}

/// Checks that `doc` is one well-formed XML element tree with an `svg` root and returns
/// every element in document order.
fn parse_svg(doc: &str) -> Result<Vec<Element>, String> {
    let mut elements: Vec<Element> = Vec::new();
    let mut open: Vec<usize> = Vec::new();
    let mut roots = 0;
    let mut rest = doc.trim();
    if let Some(r) = rest.strip_prefix("<?xml") {
        rest = &r[r.find("?>").ok_or("unterminated XML declaration")? + 2..];
    }
    while !rest.is_empty() {
        let lt = rest.find('<').unwrap_or(rest.len());
        let text = unescape(&rest[..lt])?;
        match open.last() {
            Some(&e) => elements[e].text.push_str(&text),
            None if text.trim().is_empty() => {}
            None => return Err(format!("text outside the root: {text:?}")),
        }
        rest = &rest[lt..];
        if rest.is_empty() {
            break;
        }
        let gt = rest.find('>').ok_or("unterminated tag")?;
        let tag = &rest[1..gt];
        rest = &rest[gt + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let e = open
                .pop()
                .ok_or_else(|| format!("</{name}> closes nothing"))?;
            if elements[e].name != name.trim() {
                return Err(format!("</{name}> closes <{}>", elements[e].name));
            }
            continue;
        }
        let (inner, empty) = match tag.strip_suffix('/') {
            Some(t) => (t, true),
            None => (tag, false),
        };
        let name_end = inner
            .find(|c: char| c.is_whitespace())
            .unwrap_or(inner.len());
        let name = &inner[..name_end];
        if name.is_empty()
            || !name
                .chars()
                .all(|c| c.is_alphanumeric() || "-_:".contains(c))
        {
            return Err(format!("bad element name {name:?}"));
        }
        if open.is_empty() {
            roots += 1;
            if roots > 1 || name != "svg" {
                return Err(format!("root must be one <svg>, found <{name}>"));
            }
        }
        elements.push(Element {
            name: name.to_string(),
            attributes: attributes(&inner[name_end..])?,
            text: String::new(),
        });
        if !empty {
            open.push(elements.len() - 1);
        }
    }
    if let Some(&e) = open.last() {
        return Err(format!("<{}> never closed", elements[e].name));
    }
    if roots != 1 {
        return Err("no <svg> root".into());
    }
    Ok(elements)
}

/// Reads a figure, checks it, and returns the texts of its `<text>` elements.
fn figure_texts(path: &Path) -> Vec<String> {
    let doc = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let elements = parse_svg(&doc).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let svg = &elements[0];
    for dim in ["width", "height", "viewBox"] {
        assert!(
            svg.attributes.iter().any(|(n, _)| n == dim),
            "{}: <svg> without {dim}",
            path.display()
        );
    }
    elements
        .into_iter()
        .filter(|e| e.name == "text")
        .map(|e| e.text)
        .collect()
}

/// Asserts that `path` parses and shows each of `labels` (axis labels, ticks, legend
/// entries) at least `times` times.
fn assert_labels(path: &Path, labels: &[&str], times: usize) {
    let texts = figure_texts(path);
    for label in labels {
        let n = texts.iter().filter(|t| t.as_str() == *label).count();
        assert!(
            n >= times,
            "{}: {label:?} {n} times, wanted {times}; texts: {texts:?}",
            path.display()
        );
    }
}

/// A folder for one test's outputs, removed when dropped.
fn case2() -> String {
    repo("config/thesis_case2.toml").display().to_string()
}

const TIME: &str = "time t (s)";
const SPACING: &str = "spacing error e_i (m)";
const VELOCITY: &str = "velocity v_i (m/s)";

#[test]
fn checker_refuses_malformed_documents() {
    for bad in [
        "<svg><text>a</svg>",
        r#"<svg a="1" a="2"/>"#,
        "<svg><text>a & b</text></svg>",
        "<svg/><svg/>",
        "<g></g>",
        "<svg><text x=1>a</text></svg>",
        "<svg>",
    ] {
        assert!(parse_svg(bad).is_err(), "accepted {bad:?}");
    }
    let good = parse_svg(r#"<svg w="1"><text x="2">a &amp; b</text><g/></svg>"#);
    assert_eq!(good.map(|e| e[1].text.clone()), Ok("a & b".to_string()));
}

#[test]
fn sim_figures_have_their_axes() {
    let dir = TempDir::new("figures-sim");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    ok(&platoon(&[
        "sim",
        &case2(),
        "--duration",
        "12",
        "--out",
        &out_s,
    ]));
    assert_labels(
        &out.join("spacing.svg"),
        &[TIME, SPACING, "e1", "e6", "DoS"],
        1,
    );
    assert_labels(
        &out.join("velocity.svg"),
        &[TIME, VELOCITY, "leader", "v6"],
        1,
    );
}

#[test]
fn a_stopped_run_marks_its_collision_and_run_refuses_stop() {
    let dir = TempDir::new("figures-collision");
    let out = dir.join("run");
    let out_s = out.display().to_string();
    ok(&platoon(&[
        "sim",
        &case2(),
        "--strategy",
        "zero",
        "--set",
        "scenario.on_collision=stop",
        "--out",
        &out_s,
    ]));
    assert_labels(
        &out.join("spacing.svg"),
        &[TIME, SPACING, "collision 0-1 at 38.92 s (run stopped)"],
        1,
    );
    let summary = common::json(&out.join("summary.json"));
    assert_eq!(summary["on_collision"], "stop");
    assert_eq!(summary["steps"], 3893);
    // The emulator runs to the configured end: it refuses `stop` before starting anything.
    let o = platoon(&[
        "run",
        &case2(),
        "--set",
        "scenario.on_collision=stop",
        "--out",
        &dir.join("emulated").display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{o:?}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("scenario.on_collision"));
    assert!(!dir.join("emulated").exists());
}

#[test]
fn compare_is_a_grid_of_strategies_by_quantity() {
    let dir = TempDir::new("figures-compare");
    let out = dir.join("cmp");
    let out_s = out.display().to_string();
    let o = platoon(&[
        "sim",
        &case2(),
        "--duration",
        "12",
        "--compare",
        "all",
        "--out",
        &out_s,
    ]);
    ok(&o);
    let cmp = out.join("compare.svg");
    // Four strategies, two rows: every panel labels its axes.
    assert_labels(&cmp, &[TIME], 8);
    assert_labels(&cmp, &[SPACING, VELOCITY], 4);
    let texts = figure_texts(&cmp);
    for s in ["zero", "hold", "predict", "observer"] {
        let title = format!("Spacing errors: {s}");
        assert!(texts.contains(&title), "no panel {title:?}");
    }
    let doc = std::fs::read_to_string(&cmp).unwrap_or_default();
    assert!(
        doc.contains(r#"height="800""#),
        "not two rows of panels: {}",
        doc.lines().next().unwrap_or("")
    );
}

#[test]
fn run_latency_figures_have_their_axes() {
    let guard = RunGuard::new("figures_latency");
    let out = guard.out.display().to_string();
    let o = platoon(&[
        "run",
        &case2(),
        "--duration",
        "2",
        "--set",
        "attack.windows=[[0.5,1.0]]",
        "--run-id",
        &guard.run_id,
        "--out",
        &out,
    ]);
    ok(&o);
    let latency = guard.out.join("latency.svg");
    assert_labels(
        &latency,
        &[
            "percentile",
            "latency (µs, log scale)",
            "50%",
            "90%",
            "99%",
            "99.9%",
            "99.99%",
        ],
        2,
    );
    assert_labels(
        &latency,
        &["control_loop", "vehicle_wakeup", "v2v_pickup"],
        1,
    );
    let texts = figure_texts(&latency);
    assert!(
        texts
            .iter()
            .filter(|t| t.starts_with("control deadline"))
            .count()
            == 2,
        "the deadline is not drawn on both panels: {texts:?}"
    );
    let timeline = guard.out.join("latency_timeline.svg");
    assert_labels(
        &timeline,
        &[TIME, "control_loop latency (µs, log scale)", "p99", "max"],
        1,
    );
    let csv = std::fs::read_to_string(guard.out.join("latency_timeline.csv")).unwrap_or_default();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines.first(),
        Some(&"second,samples,p99_us,max_us,deadline_misses")
    );
    // Two seconds of 100 steps (the last step, t = 2 s, joins the last second): every
    // follower's command of every step is either timed or a deadline miss.
    assert_eq!(lines.len(), 3, "{csv}");
    let column = |c: usize| -> u64 {
        lines[1..]
            .iter()
            .filter_map(|l| l.split(',').nth(c)?.parse::<u64>().ok())
            .sum()
    };
    assert_eq!(column(1) + column(4), 201 * 6, "{csv}");
    assert!(guard.leftovers().is_empty());
}

#[test]
fn campaign_map_has_its_axes_and_outcomes() {
    let dir = TempDir::new("figures-campaign");
    let file = dir.join("map.toml");
    let text = format!(
        r#"base = "{}"
[campaign]
name = "map"
seed = 3
[outcome]
window = 2.0
[set.scenario]
duration = 12.0
[set.attack]
windows = []
generator = "random"
[[axis]]
key = "controller.strategy"
values = ["zero", "hold", "observer"]
[[axis]]
key = "attack.fraction"
values = [0.2, 0.8]
[[axis]]
key = "attack.frequency"
values = [0.2, 0.5]
"#,
        case2()
    );
    std::fs::write(&file, text).unwrap_or_else(|e| panic!("{e}"));
    let out = dir.join("out").display().to_string();
    ok(&platoon(&[
        "campaign",
        &file.display().to_string(),
        "--out",
        &out,
    ]));
    let map = dir.join("out").join("map.svg");
    assert_labels(
        &map,
        &[
            "realised onset frequency F (1/s)",
            "realised attack fraction f",
            "converged",
            "not converged",
            "collision",
            "diverged",
        ],
        3,
    );
    let doc = std::fs::read_to_string(&map).unwrap_or_default();
    // Three strategies: a 2 x 2 grid, not a strip.
    assert!(
        doc.contains(r#"width="1280" height="800""#),
        "{}",
        doc.lines().next().unwrap_or("")
    );
}

#[test]
fn analyze_tolerance_has_a_log_frequency_axis() {
    let dir = TempDir::new("figures-analyze");
    let out = dir.join("ana").display().to_string();
    ok(&platoon(&[
        "analyze",
        &case2(),
        "--strategy",
        "observer",
        "--out",
        &out,
    ]));
    let fig = dir.join("ana").join("tolerance.svg");
    assert_labels(
        &fig,
        &[
            "onset frequency F (1/s, log scale)",
            "attack fraction f (admissible below the line)",
            "0.01",
            "0.1",
            "1",
        ],
        1,
    );
    let texts = figure_texts(&fig);
    assert!(
        texts.iter().any(|t| t.starts_with("observer (mu")),
        "{texts:?}"
    );
}

/// `sim --certificate`: the safety bound of `analyze --accel-bound` (two followers of the thesis
/// platoon in formation, observer) is drawn on spacing.svg and checked on the run; a bound
/// shrunk 1000 times is caught on the same run, and runs the bound does not speak of (another
/// strategy, a harder leader, another start) are refused with exit 2.
#[test]
fn sim_draws_and_checks_the_certified_band() {
    let dir = TempDir::new("figures-band");
    let text = std::fs::read_to_string(repo("config/thesis_case2.toml"))
        .unwrap_or_else(|e| panic!("{e}"))
        .lines()
        .filter(|l| !l.starts_with("initial_positions"))
        .map(|l| {
            if l.starts_with("followers =") {
                "followers = 2"
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let scn = dir.join("two.toml");
    std::fs::write(&scn, text).unwrap_or_else(|e| panic!("{e}"));
    let scn_s = scn.display().to_string();
    let cert_dir = dir.join("cert");
    ok(&platoon(&[
        "analyze",
        &scn_s,
        "--strategy",
        "observer",
        "--accel-bound",
        "2",
        "--out",
        &cert_dir.display().to_string(),
    ]));
    let cert = cert_dir.join("certificate.json");
    let sim = |cert: &Path, extra: &[&str], out: &str| {
        let out = dir.join(out);
        let cert_s = cert.display().to_string();
        let out_s = out.display().to_string();
        let mut args = vec![
            "sim",
            scn_s.as_str(),
            "--certificate",
            &cert_s,
            "--out",
            &out_s,
        ];
        args.extend_from_slice(extra);
        (platoon(&args), out)
    };
    // Hard braking during the long attack, inside |a0| <= 2.
    let braking = [
        "--set",
        "leader.profile=[{t=16.0,accel=-2.0},{t=30.0,accel=2.0},{t=34.0,accel=0.0}]",
    ];
    let (o, out) = sim(&cert, &braking, "run");
    ok(&o);
    let band = &common::json(&out.join("summary.json"))["certified_band"];
    assert_eq!(band["inside"], true, "{band}");
    assert_eq!(band["start"], "formation");
    assert_eq!(band["largest_ratio"].as_array().map(Vec::len), Some(2));
    assert_labels(
        &out.join("spacing.svg"),
        &["dashed: certified |e_i| bands"],
        1,
    );
    let svg = std::fs::read_to_string(out.join("spacing.svg")).unwrap_or_default();
    assert_eq!(
        svg.matches(r#"stroke-dasharray="5,3""#).count(),
        4,
        "two bands, two edges each"
    );
    // The same run against a bound 1000 times too small leaves it.
    let mut shrunk = common::json(&cert);
    for v in shrunk["safety"]["forced_max_spacing_error"]
        .as_array_mut()
        .into_iter()
        .flatten()
    {
        *v = serde_json::json!(v.as_f64().unwrap_or(0.0) * 1e-3);
    }
    let bad = dir.join("shrunk.json");
    std::fs::write(&bad, shrunk.to_string()).unwrap_or_else(|e| panic!("{e}"));
    let (o, out) = sim(&bad, &braking, "shrunk");
    ok(&o);
    assert_eq!(
        common::json(&out.join("summary.json"))["certified_band"]["inside"],
        false
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("LEFT THE BAND"));
    // Another cruising speed and gap: the same error dynamics, covered.
    let (o, out) = sim(
        &cert,
        &[
            "--set",
            "leader.initial_speed=20.0",
            "--set",
            "platoon.initial_speed=20.0",
            "--set",
            "platoon.gap=30.0",
        ],
        "faster",
    );
    ok(&o);
    assert_eq!(
        common::json(&out.join("summary.json"))["certified_band"]["inside"],
        true
    );
    for (extra, why) in [
        (vec!["--strategy", "zero"], "`strategy` is observer"),
        (
            vec!["--set", "leader.profile=[{t=5.005,accel=1.0}]"],
            "between control instants",
        ),
        (
            vec!["--set", "leader.profile=[{t=5.0,accel=3.0}]"],
            "above the bound's accel_bound",
        ),
        (
            vec!["--set", "platoon.initial_positions=[-9.0,-20.0]"],
            "starts neither in formation",
        ),
        (vec!["--set", "vehicle.tau=0.6"], "error dynamics differ"),
    ] {
        let (o, out) = sim(&cert, &extra, "refused");
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {o:?}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(why),
            "{extra:?}: {o:?}"
        );
        assert!(!out.exists());
    }
}
