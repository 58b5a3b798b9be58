//! Where a key sits in a scene file, and the range checks that name it: every error says
//! the file, the line, the key and what is allowed.

use super::SceneError;
use crate::geometry::Vec3;
use std::path::Path;

/// Where a key sits in the source text, for error messages: `table` is the table name,
/// `index` the occurrence for arrays of tables, `key` the key (empty for the header).
pub fn locate(text: &str, table: &str, index: usize, key: &str) -> usize {
    let mut current: Option<(String, usize)> = None;
    let mut counts = std::collections::HashMap::<String, usize>::new();
    let mut header_line = 1;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if let Some(name) = line.strip_prefix("[[").and_then(|l| l.split("]]").next()) {
            let name = name.trim().to_string();
            let c = counts.entry(name.clone()).or_insert(0);
            current = Some((name, *c));
            *c += 1;
        } else if let Some(name) = line.strip_prefix('[').and_then(|l| l.split(']').next()) {
            current = Some((name.trim().to_string(), 0));
        } else if let Some((t, idx)) = &current {
            if t == table && *idx == index && !key.is_empty() {
                let k = line
                    .split('=')
                    .next()
                    .unwrap_or("")
                    .trim()
                    .trim_matches('"');
                if k == key && line.contains('=') {
                    return i + 1;
                }
            }
            continue;
        } else {
            continue;
        }
        if let Some((t, idx)) = &current {
            if t == table && *idx == index {
                header_line = i + 1;
            }
        }
    }
    header_line
}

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
