//! docs/scenario-keys.md against the parser, both ways: every key the schema accepts is
//! documented (with type, default, unit and meaning), and every documented key is accepted.

use platoon_emu::config::{known_keys, parse_scenario_file};
use std::collections::BTreeSet;

/// The rows of the key table: the key and its four other cells.
fn documented() -> Vec<(String, Vec<String>)> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/scenario-keys.md");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.lines()
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let cells: Vec<String> = l
                .trim_matches('|')
                .split(" | ")
                .map(|c| c.trim().to_string())
                .collect();
            (cells[0].trim_matches('`').to_string(), cells[1..].to_vec())
        })
        .collect()
}

/// A scenario with the required keys and `key` set to a placeholder (0, a type the key may
/// refuse: only whether the key itself is known matters here).
fn with_key(key: &str) -> String {
    let required = "[scenario]\nduration = 1.0\n[platoon]\nfollowers = 1\ngap = 1.0\n";
    let (section, rest) = key.split_once('.').unwrap_or((key, ""));
    if let Some((array, field)) = rest.split_once("[].") {
        return format!("{required}[[{section}.{array}]]\n{field} = 0\n");
    }
    if section != "scenario" && section != "platoon" {
        return format!("{required}[{section}]\n{rest} = 0\n");
    }
    // In a required section: the key replaces a required one of that name, or joins them.
    let header = format!("[{section}]\n");
    let mut lines: Vec<String> = required
        .lines()
        .filter(|l| !l.starts_with(&format!("{rest} = ")))
        .map(String::from)
        .collect();
    let at = lines
        .iter()
        .position(|l| format!("{l}\n") == header)
        .unwrap_or(0);
    lines.insert(at + 1, format!("{rest} = 0"));
    lines.join("\n") + "\n"
}

/// Whether the parser refuses `key` as unknown.
fn unknown(key: &str) -> bool {
    let text = with_key(key);
    match parse_scenario_file(&text, "keys.toml") {
        Ok(_) => false,
        Err(e) => {
            let m = e.to_string();
            m.contains("unknown field") || m.contains("duplicate key")
        }
    }
}

#[test]
fn every_row_has_a_type_default_unit_and_meaning() {
    let rows = documented();
    assert!(rows.len() > 40, "{} rows", rows.len());
    for (key, cells) in &rows {
        assert_eq!(cells.len(), 4, "{key}: {cells:?}");
        assert!(cells.iter().all(|c| !c.is_empty()), "{key}: {cells:?}");
    }
    let keys: Vec<&String> = rows.iter().map(|(k, _)| k).collect();
    let unique: BTreeSet<&String> = keys.iter().copied().collect();
    assert_eq!(unique.len(), keys.len(), "a key is listed twice");
}

#[test]
fn every_accepted_key_is_documented_and_every_documented_key_accepted() {
    let doc: BTreeSet<String> = documented().into_iter().map(|(k, _)| k).collect();
    let schema: BTreeSet<String> = known_keys().into_iter().collect();
    let undocumented: Vec<&String> = schema.difference(&doc).collect();
    assert!(
        undocumented.is_empty(),
        "accepted by the parser but not in docs/scenario-keys.md: {undocumented:?}"
    );
    // A documented key is the schema's, or a field of the tables under one the schema can
    // only show whole (a table read through `#[serde(flatten)]` lists no fields of its own).
    let extra: Vec<&String> = doc
        .difference(&schema)
        .filter(|k| {
            !schema
                .iter()
                .any(|s| k.starts_with(&format!("{s}[].")) || k.starts_with(&format!("{s}.")))
        })
        .collect();
    assert!(
        extra.is_empty(),
        "in docs/scenario-keys.md but not in the schema: {extra:?}"
    );
    // Independently of `known_keys`: the parser itself takes each documented key.
    let refused: Vec<&String> = doc.iter().filter(|k| unknown(k)).collect();
    assert!(
        refused.is_empty(),
        "documented but refused as unknown: {refused:?}"
    );
}

#[test]
fn the_acceptance_probe_tells_a_misspelt_key() {
    assert!(!unknown("scenario.duration"));
    assert!(!unknown("leader.profile[].accel"));
    assert!(unknown("scenario.durration"));
    assert!(unknown("attack.fractoin"));
    assert!(unknown("leader.profile[].acel"));
    assert!(unknown("nosection.key"));
}
