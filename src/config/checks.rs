//! Checking primitives: every failure names the file, the dotted key and what is wrong.

use super::ConfigError;

/// `x` for a message: plain when of everyday size, else in exponent form (`1e-50`, not 52
/// digits).
pub(super) fn shown(x: f64) -> String {
    if x == 0.0 || (1e-4..1e9).contains(&x.abs()) {
        x.to_string()
    } else {
        format!("{x:e}")
    }
}

/// Checks values of one file; `file` names it in every message.
pub(super) struct Checker<'a> {
    /// File path, for messages.
    pub(super) file: &'a str,
}

impl Checker<'_> {
    /// The error for `key`.
    pub(super) fn err(&self, key: &str, reason: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.into(),
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// `v` if it is a finite number.
    pub(super) fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be a finite number, got {v}")))
        }
    }

    /// `v` if it is finite and > 0.
    pub(super) fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if self.finite(key, v)? > 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be > 0, got {v}")))
        }
    }

    /// `v` if it is finite and >= 0.
    pub(super) fn non_negative(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if self.finite(key, v)? >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must be >= 0, got {v}")))
        }
    }

    /// `v` if it lies in (0, 1).
    pub(super) fn fraction_open(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if self.finite(key, v)? > 0.0 && v < 1.0 {
            Ok(v)
        } else {
            Err(self.err(key, format!("must lie in (0, 1), got {v}")))
        }
    }

    /// `v` if it has `len` finite entries.
    pub(super) fn vector(&self, key: &str, v: &[f64], len: usize) -> Result<Vec<f64>, ConfigError> {
        if v.len() != len {
            return Err(self.err(key, format!("needs {len} entries, got {}", v.len())));
        }
        for (n, x) in v.iter().enumerate() {
            self.finite(&format!("{key}[{n}]"), *x)?;
        }
        Ok(v.to_vec())
    }

    /// `num / den` as an integer ratio, or an error naming `key`.
    pub(super) fn ratio(
        &self,
        key: &str,
        num: f64,
        den: f64,
        what: &str,
    ) -> Result<u64, ConfigError> {
        let r = num / den;
        if !r.is_finite() {
            return Err(self.err(
                key,
                format!(
                    "{} / {what} ({}) is not a finite number of steps",
                    shown(num),
                    shown(den)
                ),
            ));
        }
        let n = r.round();
        if n < 1.0 || (r - n).abs() > 1e-6 * n.max(1.0) {
            return Err(self.err(
                key,
                format!("{num} is not a whole multiple of {what} ({den})"),
            ));
        }
        Ok(n as u64)
    }
}
