//! Where a key sits in a scene file, and the range checks that name it: every error says
//! the file, the line, the key and what is allowed.

use super::SceneError;
use pptof_base::geometry::Vec3;
use pptof_base::toml_lines::locate;
use std::path::Path;

/// Collects range checks against the source text.
pub(super) struct Checker<'a> {
    pub(super) path: &'a Path,
    pub(super) text: &'a str,
}

impl Checker<'_> {
    pub(super) fn fail(
        &self,
        table: &str,
        index: usize,
        key: &str,
        value: String,
        allowed: &str,
    ) -> SceneError {
        SceneError::Invalid {
            path: self.path.to_owned(),
            line: locate(self.text, table, index, key),
            key: if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            },
            value,
            allowed: allowed.to_string(),
        }
    }

    /// `v` must be finite and within [lo, hi] (with `open_lo`, strictly above lo).
    pub(super) fn range(
        &self,
        (table, index, key): (&str, usize, &str),
        v: f64,
        lo: f64,
        hi: f64,
        open_lo: bool,
    ) -> Result<(), SceneError> {
        let ok = v.is_finite() && if open_lo { v > lo } else { v >= lo } && v <= hi;
        if ok {
            return Ok(());
        }
        let lb = if open_lo { "(" } else { "[" };
        Err(self.fail(
            table,
            index,
            key,
            format!("{v}"),
            &format!("allowed: a finite number in {lb}{lo:e}, {hi:e}]"),
        ))
    }

    /// `v` must be an integer within [lo, hi].
    pub(super) fn int_range<T: PartialOrd + std::fmt::Display>(
        &self,
        (table, index, key): (&str, usize, &str),
        v: T,
        lo: T,
        hi: T,
    ) -> Result<(), SceneError> {
        if v >= lo && v <= hi {
            return Ok(());
        }
        Err(self.fail(
            table,
            index,
            key,
            v.to_string(),
            &format!("allowed: an integer in [{lo}, {hi}]"),
        ))
    }

    pub(super) fn finite_vec(
        &self,
        table: &str,
        index: usize,
        key: &str,
        v: Vec3,
    ) -> Result<(), SceneError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.fail(
                table,
                index,
                key,
                format!("{v:?}"),
                "allowed: three finite numbers",
            ))
        }
    }

    pub(super) fn direction(
        &self,
        table: &str,
        index: usize,
        key: &str,
        v: Vec3,
    ) -> Result<(), SceneError> {
        if v.unit().is_some() {
            Ok(())
        } else {
            Err(self.fail(
                table,
                index,
                key,
                format!("[{}, {}, {}]", v.x, v.y, v.z),
                "allowed: a non-zero, finite direction",
            ))
        }
    }
}
