//! `results.csv`: one row per run (run id, swept values, seed, outcomes), written row by row so
//! an interrupted campaign loses nothing; read back for resume, merge and the summary.

use super::outcome::Outcome;
use super::spec::{Campaign, RunSpec};
use super::CampaignError;
use std::io::Write;
use std::path::Path;
use toml::Value;

/// Columns before the swept keys.
pub const LEADING: [&str; 4] = ["run_id", "point", "repeat", "seed"];
/// The column the reports fill from the certificates' `safety` (empty as a run writes it):
/// `true`/`false` for a run inside a certified class, empty where no bound applies.
pub const CERTIFIED_SAFE: &str = "certified_safe";

/// Columns the reports fill, not the runs (replay does not compare them).
pub const REPORT_COLUMNS: [&str; 1] = [CERTIFIED_SAFE];

/// Columns after the swept keys.
pub const TRAILING: [&str; 26] = [
    "strategy",
    "topology",
    "followers",
    "status",
    "converged",
    "error_converged",
    "collision",
    "collision_time",
    "max_abs_spacing_error",
    "rms_spacing_error",
    "min_gap",
    "final_max_error",
    "recovery_time",
    "string_amplification",
    "string_amplification_total",
    "quiet_end",
    "attack_fraction",
    "attack_onsets",
    "attack_frequency",
    "attack_T0",
    "attack_tau_a",
    "attack_eta",
    "attack_tau_D",
    "max_abs_spacing_errors",
    CERTIFIED_SAFE,
    "error",
];

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum RunResult {
    /// The run went through (`diverged` = stopped on a non-finite state).
    Done {
        /// Strategy name.
        strategy: String,
        /// Topology name.
        topology: String,
        /// Number of followers.
        followers: usize,
        /// Figures (boxed: they outweigh the error variants many times over).
        outcome: Box<Outcome>,
        /// Divergence message, if any.
        diverged: Option<String>,
    },
    /// The point's scenario does not validate: an error row.
    Invalid {
        /// Strategy as written, if readable.
        strategy: String,
        /// The validation message.
        error: String,
    },
    /// The engine failed (emulator start-up, I/O).
    Failed {
        /// Strategy name.
        strategy: String,
        /// What went wrong.
        error: String,
    },
}

/// The header for a campaign's axes.
pub fn header(campaign: &Campaign) -> Vec<String> {
    LEADING
        .iter()
        .map(|s| s.to_string())
        .chain(campaign.axes.iter().map(|a| a.key.clone()))
        .chain(TRAILING.iter().map(|s| s.to_string()))
        .collect()
}

/// A CSV field, quoted when it holds a comma, quote or line break (line breaks become spaces:
/// one record per line keeps the file appendable and easy to repair).
pub fn quote(s: &str) -> String {
    let s = s.replace(['\n', '\r'], " ");
    if s.contains([',', '"']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s
    }
}

/// Splits one CSV record (no line breaks inside fields).
pub fn split_record(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', true) => quoted = false,
            ('"', false) if cur.is_empty() => quoted = true,
            (',', false) => out.push(std::mem::take(&mut cur)),
            (c, _) => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// A swept value as written in the CSV.
pub fn value_text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Float(x) => format!("{x}"),
        Value::Integer(i) => format!("{i}"),
        Value::Boolean(b) => format!("{b}"),
        other => other.to_string(),
    }
}

fn opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v}")).unwrap_or_default()
}

/// One CSV line (with its newline) for a finished run.
pub fn format_row(spec: &RunSpec, result: &RunResult) -> String {
    let mut f: Vec<String> = vec![
        spec.id.to_string(),
        spec.point.to_string(),
        spec.repeat.to_string(),
        spec.seed.to_string(),
    ];
    f.extend(spec.values.iter().map(value_text));
    match result {
        RunResult::Done {
            strategy,
            topology,
            followers,
            outcome: o,
            diverged,
        } => {
            let a = &o.attack;
            f.extend([
                strategy.clone(),
                topology.clone(),
                followers.to_string(),
                if diverged.is_some() { "diverged" } else { "ok" }.into(),
                o.converged.to_string(),
                o.error_converged.to_string(),
                o.collision.to_string(),
                opt(o.collision_time),
                format!("{}", o.max_abs_spacing_error),
                format!("{}", o.rms_spacing_error),
                format!("{}", o.min_gap),
                format!("{}", o.final_max_error),
                opt(o.recovery_time),
                opt(o.string_amplification),
                opt(o.string_amplification_total),
                o.quiet_end.to_string(),
                format!("{}", a.fraction),
                a.onsets.to_string(),
                format!("{}", a.frequency),
                format!("{}", a.t0),
                opt(a.tau_a),
                format!("{}", a.eta),
                opt(a.tau_d),
                o.max_abs_spacing_errors
                    .iter()
                    .map(|e| format!("{e}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                String::new(),
                diverged.clone().unwrap_or_default(),
            ]);
        }
        RunResult::Invalid { strategy, error } | RunResult::Failed { strategy, error } => {
            let status = if matches!(result, RunResult::Invalid { .. }) {
                "invalid"
            } else {
                "failed"
            };
            f.push(strategy.clone());
            f.extend(["".into(), "".into(), status.into(), "false".into()]);
            f.extend(std::iter::repeat_n(String::new(), TRAILING.len() - 6));
            f.push(error.clone());
        }
    }
    let mut line = f.iter().map(|s| quote(s)).collect::<Vec<_>>().join(",");
    line.push('\n');
    line
}

/// Rows of a results file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Results {
    /// Column names.
    pub header: Vec<String>,
    /// Records, each as long as the header.
    pub rows: Vec<Vec<String>>,
}

impl Results {
    /// Index of a column.
    pub fn col(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// Run id of row `r` (rows with an unreadable id were dropped on reading).
    pub fn id(&self, r: &[String]) -> u64 {
        r.first().and_then(|s| s.parse().ok()).unwrap_or(u64::MAX)
    }

    /// Sorts by run id and drops repeated ids (the first copy stays).
    pub fn sort_dedup(&mut self) {
        let mut seen = std::collections::HashSet::new();
        let rows = std::mem::take(&mut self.rows);
        let mut keep: Vec<Vec<String>> = rows
            .into_iter()
            .filter(|r| seen.insert(r.first().cloned().unwrap_or_default()))
            .collect();
        keep.sort_by_key(|r| r.first().and_then(|s| s.parse::<u64>().ok()));
        self.rows = keep;
    }

    /// The whole file text.
    pub fn to_csv(&self) -> String {
        let mut s = self
            .header
            .iter()
            .map(|h| quote(h))
            .collect::<Vec<_>>()
            .join(",");
        s.push('\n');
        for r in &self.rows {
            s.push_str(&r.iter().map(|x| quote(x)).collect::<Vec<_>>().join(","));
            s.push('\n');
        }
        s
    }
}

/// Reads a results file. Returns the rows and the byte length of its complete records: a
/// record cut short by an interruption (no final newline, or the wrong number of fields) is
/// left out, so resume can truncate it and run it again.
pub fn read_results(path: &Path) -> Result<(Results, u64), CampaignError> {
    let text = std::fs::read_to_string(path).map_err(|source| CampaignError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut res = Results::default();
    let mut good = 0u64;
    let mut pos = 0usize;
    for line in text.split_inclusive('\n') {
        let complete = line.ends_with('\n');
        let body = line.trim_end_matches(['\n', '\r']);
        if !complete {
            break;
        }
        if res.header.is_empty() {
            res.header = split_record(body);
        } else {
            let rec = split_record(body);
            if rec.len() != res.header.len() || rec[0].parse::<u64>().is_err() {
                break;
            }
            res.rows.push(rec);
        }
        pos += line.len();
        good = pos as u64;
    }
    if res.header.is_empty() {
        return Err(CampaignError::Results {
            path: path.to_path_buf(),
            reason: "no header line".into(),
        });
    }
    Ok((res, good))
}

/// Appends finished rows to an open results file, flushing each.
pub struct RowWriter {
    file: std::fs::File,
    path: std::path::PathBuf,
}

impl RowWriter {
    /// Opens `path` for appending, truncated to `keep` bytes (drops a cut-off record) or
    /// created with `header` when `keep` is `None`.
    pub fn open(path: &Path, header: &[String], keep: Option<u64>) -> Result<Self, CampaignError> {
        let io = |source| CampaignError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = match keep {
            Some(len) => {
                let f = std::fs::OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(io)?;
                f.set_len(len).map_err(io)?;
                drop(f);
                std::fs::OpenOptions::new()
                    .append(true)
                    .open(path)
                    .map_err(io)?
            }
            None => {
                let mut f = std::fs::File::create(path).map_err(io)?;
                let line = header
                    .iter()
                    .map(|h| quote(h))
                    .collect::<Vec<_>>()
                    .join(",");
                writeln!(f, "{line}").map_err(io)?;
                f
            }
        };
        file.flush().map_err(io)?;
        Ok(Self {
            file,
            path: path.to_path_buf(),
        })
    }

    /// Writes one record in a single write call and flushes it.
    pub fn write(&mut self, line: &str) -> Result<(), CampaignError> {
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .map_err(|source| CampaignError::Io {
                path: self.path.clone(),
                source,
            })
    }
}

/// Replaces `path` with `res` atomically (temporary file + rename).
pub fn write_results(path: &Path, res: &Results) -> Result<(), CampaignError> {
    let tmp = path.with_extension("csv.tmp");
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| CampaignError::Io { path: p, source }
    };
    std::fs::write(&tmp, res.to_csv()).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip() {
        let fields = ["1", "a,b", "say \"hi\"", "", "x\ny"];
        let line = fields
            .iter()
            .map(|f| quote(f))
            .collect::<Vec<_>>()
            .join(",");
        let back = split_record(&line);
        assert_eq!(back, vec!["1", "a,b", "say \"hi\"", "", "x y"]);
    }
}
