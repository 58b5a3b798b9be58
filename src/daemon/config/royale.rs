//! `[royale]`: the camera through pmd's SDK (`[camera] backend = "royale"`,
//! docs/royale.md).

use crate::device::royale::{library_path, Settings};
use serde::Deserialize;
use std::path::PathBuf;

/// A register write applied after the use case.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegisterWrite {
    pub name: String,
    pub value: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoyaleSection {
    /// `libroyale.so`; the SDK's usual places when absent.
    pub library: Option<PathBuf>,
    /// Royale's activation code (access level 2 gives raw data). Never logged.
    pub activation_code: String,
    /// A file holding the activation code instead (its first line), e.g. readable by the
    /// daemon's group only.
    pub activation_code_file: Option<PathBuf>,
    /// The camera's id; "" takes the first connected camera.
    pub camera_id: String,
    /// The use case whose raw frames carry the taps against the external reference.
    pub use_case: String,
    /// The use case's raw frames carrying tap A and tap B.
    pub a_frame: usize,
    pub b_frame: usize,
    /// Frame buffers between Royale's thread and the acquisition.
    pub buffers: usize,
    /// Register writes after the use case (access level 3).
    pub registers: Vec<RegisterWrite>,
    /// The library is the simulated libroyale (hw-sim/royale): attach it to the simulated
    /// world of `[scene] file` and to simulated serial instruments.
    pub simulate: bool,
}

impl Default for RoyaleSection {
    fn default() -> Self {
        RoyaleSection {
            library: None,
            activation_code: String::new(),
            activation_code_file: None,
            camera_id: String::new(),
            use_case: String::new(),
            a_frame: 0,
            b_frame: 1,
            buffers: 8,
            registers: Vec::new(),
            simulate: false,
        }
    }
}

impl RoyaleSection {
    /// Anchor the section's relative paths (at the config file's folder).
    pub(super) fn anchor(&mut self, anchor: impl Fn(&mut PathBuf)) {
        if let Some(p) = self.library.as_mut() {
            anchor(p)
        }
        if let Some(p) = self.activation_code_file.as_mut() {
            anchor(p)
        }
    }

    /// Check the keys; `fail(key, value, allowed)` makes the located error.
    pub(super) fn check<E>(&self, fail: impl Fn(&str, String, &str) -> E) -> Result<(), E> {
        if let Some(p) = &self.library {
            if !p.is_file() {
                return Err(fail(
                    "library",
                    format!("{:?}", p.display().to_string()),
                    "an existing libroyale.so (pmd's Royale SDK)",
                ));
            }
        }
        if let Some(p) = &self.activation_code_file {
            if !p.is_file() {
                return Err(fail(
                    "activation_code_file",
                    format!("{:?}", p.display().to_string()),
                    "an existing file holding the activation code",
                ));
            }
        }
        if self.use_case.is_empty() {
            return Err(fail(
                "use_case",
                "(missing)".into(),
                "one of the camera's use cases, the one that takes the external reference",
            ));
        }
        if self.a_frame > 63 || self.b_frame > 63 || self.a_frame == self.b_frame {
            return Err(fail(
                "a_frame",
                format!("{} (b_frame {})", self.a_frame, self.b_frame),
                "two different raw-frame indices, 0 to 63",
            ));
        }
        if !(2..=64).contains(&self.buffers) {
            return Err(fail("buffers", self.buffers.to_string(), "2 to 64"));
        }
        if let Some(r) = self
            .registers
            .iter()
            .find(|r| r.name.is_empty() || r.name.contains('\0'))
        {
            return Err(fail(
                "registers",
                format!("{:?}", r.name),
                "register names without NUL bytes",
            ));
        }
        Ok(())
    }

    /// The library to load: the configured one, else the first of the SDK's usual places
    /// that exists, else the bare name for the loader's search path.
    pub fn library_path(&self) -> PathBuf {
        library_path(self.library.as_deref())
    }

    /// The backend's settings, the activation code read from its file if one is named.
    pub fn settings(&self) -> Result<Settings, String> {
        let code = match &self.activation_code_file {
            Some(p) => std::fs::read_to_string(p)
                .map_err(|e| format!("{}: {e}", p.display()))?
                .lines()
                .next()
                .unwrap_or("")
                .trim()
                .to_string(),
            None => self.activation_code.clone(),
        };
        Ok(Settings {
            library: self.library_path(),
            activation_code: (!code.is_empty()).then_some(code),
            camera_id: (!self.camera_id.is_empty()).then(|| self.camera_id.clone()),
            use_case: self.use_case.clone(),
            a_frame: self.a_frame,
            b_frame: self.b_frame,
            registers: self
                .registers
                .iter()
                .map(|r| (r.name.clone(), r.value))
                .collect(),
            buffers: self.buffers,
        })
    }
}
