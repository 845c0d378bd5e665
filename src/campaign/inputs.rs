//! Content hashes of a campaign's input files (the campaign file and a base scenario file),
//! stored in an output folder's campaign.json so that `--resume` and `merge` refuse rows made
//! from edited inputs: rows judged under other thresholds or another base must not mix.

use super::CampaignError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Prefix of every stored hash: names the function, so a later change of function reads as a
/// mismatch rather than a silent pass.
pub const HASH_PREFIX: &str = "fnv1a64:";

/// 64-bit FNV-1a of `bytes` (offset basis 0xcbf29ce484222325, prime 0x100000001b3): a stable,
/// dependency-free checksum against accidental edits, not a defence against forgery.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The stored form of a file's hash: `fnv1a64:` and 16 lowercase hex digits.
pub fn content_hash(bytes: &[u8]) -> String {
    format!("{HASH_PREFIX}{:016x}", fnv1a64(bytes))
}

/// One input file and the hash of its bytes.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct FileHash {
    /// The file as the campaign named it.
    pub file: String,
    /// [`content_hash`] of its bytes as read.
    pub hash: String,
}

impl FileHash {
    /// The hash of `bytes`, read from `file`.
    pub fn of(file: &str, bytes: &[u8]) -> Self {
        Self {
            file: file.into(),
            hash: content_hash(bytes),
        }
    }
}

/// The files whose content determines a campaign's rows.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct InputHashes {
    /// The campaign file (axes, `[set]`, `[outcome]`, seeds, an inline base).
    pub campaign: FileHash,
    /// The base scenario file, or `None` when the base is inline (the campaign file's hash
    /// covers it then).
    pub base: Option<FileHash>,
    /// The command line's `--set` overrides of the base, or `None` without any (and in
    /// folders written before `campaign --set` existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub set: Option<FileHash>,
}

impl InputHashes {
    /// Each input with a role word for messages: ("campaign file", ..), ("base scenario", ..).
    fn roles(&self) -> [(&'static str, Option<&FileHash>); 3] {
        [
            ("campaign file", Some(&self.campaign)),
            ("base scenario", self.base.as_ref()),
            ("--set overrides", self.set.as_ref()),
        ]
    }
}

/// The first input that differs between `a` and `b`: its role and both sides (None = no
/// such file on that side).
fn first_difference<'a>(
    a: &'a InputHashes,
    b: &'a InputHashes,
) -> Option<(&'static str, Option<&'a FileHash>, Option<&'a FileHash>)> {
    a.roles()
        .into_iter()
        .zip(b.roles())
        .find(|((_, x), (_, y))| x.map(|f| &f.hash) != y.map(|f| &f.hash))
        .map(|((role, x), (_, y))| (role, x, y))
}

/// A side of a comparison in a message: `FILE (HASH)`, or that the base was inline or no
/// `--set` was given.
fn side(role: &str, f: Option<&FileHash>) -> String {
    let none = if role == "base scenario" {
        "an inline base (no file)"
    } else {
        "none"
    };
    f.map_or_else(|| none.to_string(), |f| format!("{} ({})", f.file, f.hash))
}

/// `--resume`: the inputs read now must be those `out` was made from. A folder written
/// before hashes were kept (`stored` is `None`) is refused too, since nothing shows its rows
/// came from these files.
pub fn check_resume(
    out: &Path,
    stored: Option<&InputHashes>,
    now: &InputHashes,
) -> Result<(), CampaignError> {
    let Some(stored) = stored else {
        return Err(CampaignError::Folder(format!(
            "{}: campaign.json holds no input hashes (written by an older platoon), so it \
             cannot be checked that its rows come from {} as it is now; run the campaign \
             into a new --out",
            out.display(),
            now.campaign.file
        )));
    };
    match first_difference(stored, now) {
        None => Ok(()),
        Some((role, was, is)) => Err(CampaignError::Folder(format!(
            "{}: the {role} changed since this folder was made: stored {}, now {}; rows \
             judged under different settings would mix: restore the file or run the edited \
             campaign into a new --out",
            out.display(),
            side(role, was),
            side(role, is)
        ))),
    }
}

/// `merge`: folder `d` must hold input hashes; a folder written before they were kept is
/// refused, as for `--resume`.
pub fn require_hashes<'a>(
    d: &Path,
    inputs: Option<&'a InputHashes>,
) -> Result<&'a InputHashes, CampaignError> {
    inputs.ok_or_else(|| {
        CampaignError::Folder(format!(
            "{}: campaign.json holds no input hashes (written by an older platoon), so it \
             cannot be checked that its rows come from the same campaign and base files as \
             the other folders; run that shard again",
            d.display()
        ))
    })
}

/// `merge`: folder `db` (inputs `b`) must come from the same inputs as folder `da` (`a`).
pub fn check_merge(
    da: &Path,
    a: &InputHashes,
    db: &Path,
    b: &InputHashes,
) -> Result<(), CampaignError> {
    match first_difference(a, b) {
        None => Ok(()),
        Some((role, x, y)) => Err(CampaignError::Folder(format!(
            "{} and {} were made from different inputs: the {role} is {} in {} but {} in \
             {}; not the same campaign",
            da.display(),
            db.display(),
            side(role, x),
            da.display(),
            side(role, y),
            db.display()
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Published FNV-1a 64 test vectors: the empty string, "a", "foobar".
    #[test]
    fn fnv1a64_matches_the_reference_values() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
        assert_eq!(content_hash(b"a"), "fnv1a64:af63dc4c8601ec8c");
    }

    fn inputs(c: &[u8], base: Option<&[u8]>) -> InputHashes {
        InputHashes {
            campaign: FileHash::of("c.toml", c),
            base: base.map(|b| FileHash::of("base.toml", b)),
            set: None,
        }
    }

    #[test]
    fn checks_name_the_file_that_differs_and_both_hashes() {
        let out = Path::new("out");
        let a = inputs(b"threshold = 0.1", Some(b"x"));
        assert!(check_resume(out, Some(&a), &a.clone()).is_ok());
        let edited = inputs(b"threshold = 0.2", Some(b"x"));
        let e = check_resume(out, Some(&a), &edited)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("campaign file changed"), "{e}");
        assert!(
            e.contains(&a.campaign.hash) && e.contains(&edited.campaign.hash),
            "{e}"
        );
        let rebased = inputs(b"threshold = 0.1", Some(b"y"));
        let e = check_merge(out, &a, Path::new("other"), &rebased)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("base scenario is base.toml"), "{e}");
        let inline = inputs(b"threshold = 0.1", None);
        let e = check_resume(out, Some(&a), &inline)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("an inline base"), "{e}");
        assert!(check_resume(out, None, &a).is_err());
        assert!(require_hashes(out, None).is_err());
    }
}
