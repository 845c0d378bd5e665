//! Where an output folder came from: the tool that wrote it, the scenario file (path as given
//! and the SHA-256 of its bytes), the command line and the time. The same keys, in this order,
//! close `summary.json`, `gains.json`, `bench-meta.json` and every certificate file
//! (docs/formats.md).

use super::sha256::sha256_hex;
use super::OutputError;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

/// The program that wrote a folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Tool {
    /// Cargo package name.
    pub name: String,
    /// Cargo package version.
    pub version: String,
    /// Commit the binary was built from (`git rev-parse HEAD` at build time), null when it
    /// was not built from a git checkout.
    pub git: Option<String>,
}

impl Tool {
    /// This build.
    pub fn this() -> Self {
        let git = env!("PE_GIT_COMMIT");
        Self {
            name: env!("CARGO_PKG_NAME").into(),
            version: env!("CARGO_PKG_VERSION").into(),
            git: (!git.is_empty()).then(|| git.to_string()),
        }
    }
}

/// The provenance keys of an output's top-level JSON.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// The program.
    pub tool: Tool,
    /// The scenario file as given on the command line (null when there is none).
    pub scenario_file: Option<String>,
    /// SHA-256 of that file's bytes, 64 lowercase hex digits.
    pub scenario_sha256: Option<String>,
    /// The argument vector of the command (lossy UTF-8).
    pub command: Vec<String>,
    /// When the command started, UTC, RFC 3339 (`2026-01-31T12:00:00Z`).
    pub created: String,
}

impl Provenance {
    /// The provenance of this process's command with scenario `file` (read and hashed now),
    /// or with none.
    pub fn capture(file: Option<&Path>) -> Result<Self, OutputError> {
        let hashed = match file {
            Some(path) => {
                let bytes = std::fs::read(path).map_err(|source| OutputError::Io {
                    path: path.to_path_buf(),
                    source,
                })?;
                Some((path.display().to_string(), sha256_hex(&bytes)))
            }
            None => None,
        };
        let (scenario_file, scenario_sha256) = hashed.unzip();
        Ok(Self {
            tool: Tool::this(),
            scenario_file,
            scenario_sha256,
            command: std::env::args_os()
                .map(|a| a.to_string_lossy().into_owned())
                .collect(),
            created: rfc3339_utc(SystemTime::now()),
        })
    }

    /// The same keys as JSON fields (an object), to add to a JSON value.
    pub fn fields(&self) -> serde_json::Map<String, serde_json::Value> {
        match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => serde_json::Map::new(),
        }
    }
}

/// A JSON body followed by the provenance keys (a struct's fields keep their order).
#[derive(Debug, Serialize)]
pub struct Stamped<'a, T: Serialize> {
    /// The file's own content.
    #[serde(flatten)]
    pub body: &'a T,
    /// The provenance keys after it.
    #[serde(flatten)]
    pub provenance: &'a Provenance,
}

/// `t` as UTC, RFC 3339 with whole seconds (times before 1970 print as the epoch).
pub fn rfc3339_utc(t: SystemTime) -> String {
    utc_from_secs(t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs()))
}

/// RFC 3339 UTC time of `secs` since the epoch (civil-from-days, proleptic Gregorian).
pub fn utc_from_secs(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates() {
        assert_eq!(utc_from_secs(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_from_secs(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_from_secs(1_767_225_599), "2025-12-31T23:59:59Z");
        assert_eq!(utc_from_secs(4_107_542_400), "2100-03-01T00:00:00Z");
    }

    #[test]
    fn stamped_appends_the_keys_in_order() {
        #[derive(Serialize)]
        struct Body {
            z: u8,
            a: u8,
        }
        let p = Provenance {
            tool: Tool::this(),
            scenario_file: None,
            scenario_sha256: None,
            command: vec!["platoon".into()],
            created: utc_from_secs(0),
        };
        let text = serde_json::to_string(&Stamped {
            body: &Body { z: 1, a: 2 },
            provenance: &p,
        })
        .unwrap_or_default();
        let keys: Vec<usize> = [
            "\"z\"",
            "\"a\"",
            "\"tool\"",
            "\"scenario_file\"",
            "\"created\"",
        ]
        .iter()
        .map(|k| text.find(k).unwrap_or(usize::MAX))
        .collect();
        assert!(keys.windows(2).all(|w| w[0] < w[1]), "{text}");
        assert!(text.contains("\"name\":\"platoon-emu\""), "{text}");
    }

    #[test]
    fn capture_hashes_the_file_and_names_a_missing_one() {
        let dir = std::env::temp_dir().join(format!("pe-prov-{}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let file = dir.join("s.toml");
        let _ = std::fs::write(&file, "abc");
        let p = Provenance::capture(Some(&file)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            p.scenario_sha256.as_deref(),
            Some("ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
        );
        assert_eq!(p.scenario_file, Some(file.display().to_string()));
        assert!(!p.command.is_empty());
        let missing = Provenance::capture(Some(&dir.join("none.toml")));
        assert!(matches!(missing, Err(OutputError::Io { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
