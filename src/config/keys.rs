//! Every key the scenario parser accepts, read off the schema itself: each section denies
//! unknown fields, and serde's refusal of a probe key lists the section's fields. So the list
//! follows the schema (new sections and `[[...]]` tables included) without a hand-kept copy;
//! docs/scenario-keys.md is checked against it.

use super::schema::ScenarioFile;
use toml::{Table, Value};

/// The key no section has; its refusal names the fields of the section it is put in.
const PROBE: &str = "__probe__";

/// One step of a path: a table field, or a field holding an array of tables (`[[...]]`).
#[derive(Clone)]
enum Step {
    Table(String),
    ArrayOfTables(String),
}

/// A document holding the probe at the end of `path`.
fn probe_document(path: &[Step]) -> Value {
    let mut inner = Value::Table(Table::from_iter([(PROBE.to_string(), Value::Integer(0))]));
    for step in path.iter().rev() {
        let (name, v) = match step {
            Step::Table(n) => (n, inner),
            Step::ArrayOfTables(n) => (n, Value::Array(vec![inner])),
        };
        inner = Value::Table(Table::from_iter([(name.clone(), v)]));
    }
    inner
}

/// The fields of the table at `path`, or `None` when no table is there (a value, a list
/// of values, or a choice of shapes).
fn fields_at(path: &[Step]) -> Option<Vec<String>> {
    let message = match probe_document(path).try_into::<ScenarioFile>() {
        Ok(_) => return None,
        Err(e) => e.to_string(),
    };
    let refused = format!("unknown field `{PROBE}`, expected");
    let listed = &message[message.find(&refused)? + refused.len()..];
    let listed = listed.lines().next().unwrap_or("");
    Some(
        listed
            .split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect(),
    )
}

/// Appends the keys below `path` (named `prefix`) to `out`.
fn collect(path: &mut Vec<Step>, prefix: &str, out: &mut Vec<String>) {
    let Some(fields) = fields_at(path) else {
        return;
    };
    for f in fields {
        // A table that holds its own kind again (a rule's window keys are those of its
        // section, `rule` included) is listed once, at its first place.
        let recurs = path
            .iter()
            .any(|s| matches!(s, Step::ArrayOfTables(n) | Step::Table(n) if *n == f));
        if recurs && path.len() > 1 {
            continue;
        }
        let name = if prefix.is_empty() {
            f.clone()
        } else {
            format!("{prefix}.{f}")
        };
        path.push(Step::Table(f.clone()));
        let is_table = fields_at(path).is_some();
        path.pop();
        if is_table {
            path.push(Step::Table(f));
            collect(path, &name, out);
            path.pop();
            continue;
        }
        path.push(Step::ArrayOfTables(f));
        let is_array_of_tables = fields_at(path).is_some();
        if is_array_of_tables {
            collect(path, &format!("{name}[]"), out);
        } else {
            out.push(name);
        }
        path.pop();
    }
}

/// Every key a scenario file may set, as dotted paths (`scenario.duration`,
/// `leader.profile[].t` for a field of the tables of an array), sorted.
pub fn known_keys() -> Vec<String> {
    let mut out = Vec::new();
    collect(&mut Vec::new(), "", &mut out);
    out.sort();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_leaves_of_every_section_and_of_arrays_of_tables() {
        let keys = known_keys();
        for k in [
            "scenario.duration",
            "vehicle.C",
            "gains.K",
            "attack.T0",
            "leader.profile[].t",
            "emulator.peer_timeout",
        ] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
        // Sections are not keys; the probe never is.
        assert!(!keys.iter().any(|k| k == "scenario" || k.contains(PROBE)));
    }
}
