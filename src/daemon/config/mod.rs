//! `pptofd`'s configuration (TOML; `config/pptofd.toml` for a bench, `config/sim.toml` for
//! the simulated bench). Unknown keys are errors; every value is checked against its range
//! and a refusal names the file, the line, the key and what is allowed. Relative paths are
//! relative to the config file's folder.

use crate::depth::noise::SensorNoise;
pub use depth::{
    AmbiguityTest, DepthSection, EstimatorName, MixedTest, MultipathMode, OffsetMode,
    SteadyLightTest,
};
use pptof_base::toml_lines::locate;
pub use royale::RoyaleSection;
pub use sensor::{NoiseMode, SensorSection};
use serde::Deserialize;
pub use settle::SettleFrames;
use std::path::{Path, PathBuf};

/// The default config path of an installed daemon.
pub const DEFAULT_PATH: &str = "/etc/pptof/pptofd.toml";
/// The default socket path (systemd's RuntimeDirectory=pptof).
pub const DEFAULT_SOCKET: &str = "/run/pptof/pptof.sock";

/// Which camera transport the daemon drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The hw-sim bench, started in-process.
    Sim,
    /// The PMD board over libusb.
    Usb,
    /// The UVC firmware variant through V4L2.
    V4l2,
    /// pmd's SDK, `libroyale.so` (`[royale]`).
    Royale,
}

/// How the threshold generator is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ThresholdMode {
    /// An HP 8112A behind a Prologix GPIB-USB controller.
    Hp8112a,
    /// A front-panel-only HP 8082A: levels logged for the operator, nothing sent.
    Manual,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonSection {
    pub socket: PathBuf,
    /// Octal permission bits of the socket, e.g. "0660".
    pub socket_mode: String,
    /// Group given the socket ("" keeps the daemon's own group).
    pub socket_group: String,
    pub max_clients: usize,
    /// Memory the raw sweeps in flight may take, MB: a sweep that cannot fit is refused
    /// when loaded.
    pub memory_budget_mb: u64,
    /// A client that has not subscribed and sends no complete request for this long is
    /// let go (its slot freed), s.
    pub idle_timeout_s: f64,
    /// Depth frames buffered per client before it starts losing them.
    pub client_queue: usize,
    /// Log level: error, warn, info, debug, trace.
    pub log_level: String,
}

impl Default for DaemonSection {
    fn default() -> Self {
        DaemonSection {
            socket: PathBuf::from(DEFAULT_SOCKET),
            socket_mode: "0660".into(),
            socket_group: String::new(),
            max_clients: 64,
            idle_timeout_s: 30.0,
            memory_budget_mb: 1024,
            client_queue: 4,
            log_level: "info".into(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    pub backend: Backend,
    /// USB vendor and product id of the board (usb backend).
    pub vid: u16,
    pub pid: u16,
    /// V4L2 device node (v4l2 backend).
    pub device: String,
    pub frame_rate_hz: f64,
    /// Exposure used when a sweep does not set one, µs.
    pub exposure_us: u32,
    /// The camera's readout after each exposure, µs: a frame period is at least the
    /// exposure plus it (and at least one over `frame_rate_hz`).
    pub readout_us: u32,
    pub frame_timeout_ms: u64,
    /// Which frames after each acknowledged delay change are discarded: `"auto"` (by the
    /// board's clock, only those exposed before the acknowledgement) or a fixed count.
    pub settle_frames: SettleFrames,
    /// With `"auto"`: the bound on a frame's shortest transfer to the host, ms.
    pub settle_margin_ms: u64,
    /// How long to keep trying to reopen an unplugged board before reporting it lost, s.
    pub reopen_s: f64,
}

impl Default for CameraSection {
    fn default() -> Self {
        CameraSection {
            backend: Backend::Sim,
            vid: 0x1c28,
            pid: 0xc040,
            device: "/dev/video0".into(),
            frame_rate_hz: 5.0,
            exposure_us: 5000,
            readout_us: 0,
            frame_timeout_ms: 2000,
            settle_frames: SettleFrames::Auto,
            settle_margin_ms: 20,
            reopen_s: 10.0,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DelayerSection {
    pub port: PathBuf,
    pub baud: u32,
}

impl Default for DelayerSection {
    fn default() -> Self {
        DelayerSection {
            port: PathBuf::from("/dev/pptof-psd"),
            baud: 115_200,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThresholdSection {
    pub mode: ThresholdMode,
    pub port: PathBuf,
    pub baud: u32,
    pub address: u8,
    pub high_v: f64,
    pub low_v: f64,
    pub width_ns: f64,
    /// "positive" or "negative".
    pub slope: String,
    /// The comparator threshold V_th the operator set (eq. 14), V: logged in manual mode.
    pub threshold_v: f64,
}

impl Default for ThresholdSection {
    fn default() -> Self {
        ThresholdSection {
            mode: ThresholdMode::Hp8112a,
            port: PathBuf::from("/dev/pptof-gpib"),
            baud: 115_200,
            address: 10,
            high_v: 1.8,
            low_v: 0.0,
            width_ns: 20.0,
            slope: "positive".into(),
            threshold_v: 0.0,
        }
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneSection {
    /// Scene file: the simulated world (sim backend) and the bench geometry (eqs. 20-22).
    pub file: Option<PathBuf>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationSection {
    /// Reference curve C(x), float64 N x 2 NPY (lag s, value), from `pptof calibrate`.
    /// Required on a real bench; the sim backend uses the world's own curve when absent.
    pub reference: Option<PathBuf>,
    /// Depth offset d_o, m (default: the scene file's).
    pub depth_offset_m: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SweepsSection {
    pub file: Option<PathBuf>,
    /// The sweep started when the daemon is up ("" waits for `pptof sweep start`).
    pub start: String,
    /// Shortest time between the starts of two sweeps, ms (0: back to back).
    pub min_period_ms: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    pub seed: u64,
    /// Pace the simulated board to its frame rate in real time (a 16-delay sweep then
    /// takes 3.2 s at 5 fps, as on the bench); off, a frame is made as soon as it is read
    /// and the board's clock jumps to its end.
    pub realtime: bool,
}

impl Default for SimSection {
    fn default() -> Self {
        SimSection {
            seed: 1,
            realtime: false,
        }
    }
}

/// The whole config as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub daemon: DaemonSection,
    pub camera: CameraSection,
    pub delayer: DelayerSection,
    pub threshold: ThresholdSection,
    pub scene: SceneSection,
    pub calibration: CalibrationSection,
    pub sweeps: SweepsSection,
    pub depth: DepthSection,
    pub sensor: SensorSection,
    pub sim: SimSection,
    pub royale: RoyaleSection,
    /// The noise model in use (`[sensor] file`'s or the keys'), None for the residual;
    /// set by [`Config::parse`].
    #[serde(skip)]
    pub noise_model: Option<SensorNoise>,
    /// The file it came from (for messages), set by [`Config::parse`].
    #[serde(skip)]
    pub origin: PathBuf,
}

/// Why a config was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(Box<Located>),
    /// `[sensor] file` refused: its own file, line and range.
    #[error("{0}")]
    NoiseFile(String),
}

/// A refused value: where it is, what it is and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct Located {
    pub path: PathBuf,
    pub line: usize,
    pub table: String,
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl std::fmt::Display for Located {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}:{}: [{}] {} = {}: allowed: {}",
            self.path.display(),
            self.line,
            self.table,
            self.key,
            self.value,
            self.allowed
        )
    }
}

impl Config {
    /// Read and check a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_owned(),
            source,
        })?;
        Config::parse(&text, path)
    }

    /// Parse and check a config's text; `path` names it and anchors relative paths.
    pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let mut cfg: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        cfg.origin = path.to_owned();
        let base = path.parent().unwrap_or(Path::new("."));
        let anchor = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(p) = cfg.scene.file.as_mut() {
            anchor(p)
        }
        if let Some(p) = cfg.calibration.reference.as_mut() {
            anchor(p)
        }
        if let Some(p) = cfg.depth.mask.as_mut() {
            anchor(p)
        }
        if let Some(p) = cfg.sweeps.file.as_mut() {
            anchor(p)
        }
        if let Some(p) = cfg.sensor.file.as_mut() {
            anchor(p)
        }
        cfg.royale.anchor(anchor);
        Check { text, path }.run(&cfg)?;
        cfg.noise_model = match (cfg.sensor.noise, &cfg.sensor.file) {
            (NoiseMode::Residual, _) => None,
            // Not written yet: the keys' model until `pptof calibrate noise --live`.
            (NoiseMode::Model, Some(p)) if !p.exists() => Some(cfg.sensor.keys_model()),
            (NoiseMode::Model, Some(p)) => {
                Some(SensorNoise::load(p).map_err(ConfigError::NoiseFile)?)
            }
            (NoiseMode::Model, None) => Some(cfg.sensor.keys_model()),
        };
        Ok(cfg)
    }

    /// The socket's permission bits.
    pub fn socket_mode(&self) -> u32 {
        u32::from_str_radix(self.daemon.socket_mode.trim_start_matches("0o"), 8).expect("checked")
    }
}

/// Longest path a Unix socket can bind (sun_path holds 108 bytes with its closing NUL).
pub const SOCKET_PATH_MAX: usize = 107;

/// A check of a file a live calibration writes: `Ok`, or what is allowed.
type LaterCheck = fn(&Path) -> Result<(), &'static str>;

struct Check<'a> {
    text: &'a str,
    path: &'a Path,
}

impl Check<'_> {
    fn fail(&self, table: &str, key: &str, value: String, allowed: &str) -> ConfigError {
        ConfigError::Invalid(Box::new(Located {
            path: self.path.to_owned(),
            line: locate(self.text, table, 0, key),
            table: table.into(),
            key: key.into(),
            value,
            allowed: allowed.into(),
        }))
    }

    fn range<T: PartialOrd + std::fmt::Display + Copy>(
        &self,
        table: &str,
        key: &str,
        v: T,
        lo: T,
        hi: T,
    ) -> Result<(), ConfigError> {
        if v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.fail(table, key, v.to_string(), &format!("{lo} to {hi}")))
        }
    }

    /// A probability strictly between 0 and 1.
    fn rate(&self, table: &str, key: &str, p: f64) -> Result<(), ConfigError> {
        if p > 0.0 && p < 1.0 {
            Ok(())
        } else {
            Err(self.fail(table, key, p.to_string(), "above 0 and below 1"))
        }
    }

    /// Length: one flat list of checks, one per key, in the file's order; each is a line or
    /// two.
    fn run(&self, c: &Config) -> Result<(), ConfigError> {
        let d = &c.daemon;
        if d.socket.as_os_str().is_empty() {
            return Err(self.fail("daemon", "socket", "\"\"".into(), "a file path"));
        }
        if d.socket.as_os_str().len() > SOCKET_PATH_MAX {
            return Err(self.fail(
                "daemon",
                "socket",
                format!("a path of {} bytes", d.socket.as_os_str().len()),
                &format!("a path of at most {SOCKET_PATH_MAX} bytes (a Unix socket's limit)"),
            ));
        }
        match u32::from_str_radix(d.socket_mode.trim_start_matches("0o"), 8) {
            Ok(m) if m <= 0o777 && m & 0o002 == 0 => {}
            _ => {
                return Err(self.fail(
                    "daemon",
                    "socket_mode",
                    format!("{:?}", d.socket_mode),
                    "octal permission bits up to \"0770\", never world-writable",
                ))
            }
        }
        self.range("daemon", "max_clients", d.max_clients, 1, 1024)?;
        self.range("daemon", "idle_timeout_s", d.idle_timeout_s, 0.1, 86_400.0)?;
        self.range(
            "daemon",
            "memory_budget_mb",
            d.memory_budget_mb,
            16,
            1 << 20,
        )?;
        self.range("daemon", "client_queue", d.client_queue, 1, 256)?;
        if !["error", "warn", "info", "debug", "trace"].contains(&d.log_level.as_str()) {
            return Err(self.fail(
                "daemon",
                "log_level",
                format!("{:?}", d.log_level),
                "error, warn, info, debug, trace",
            ));
        }
        let k = &c.camera;
        if k.backend == Backend::V4l2 && !k.device.starts_with('/') {
            return Err(self.fail(
                "camera",
                "device",
                format!("{:?}", k.device),
                "an absolute device path, e.g. /dev/video0",
            ));
        }
        self.range("camera", "frame_rate_hz", k.frame_rate_hz, 0.1, 60.0)?;
        self.range("camera", "exposure_us", k.exposure_us, 1, 50_000)?;
        self.range("camera", "readout_us", k.readout_us, 0, 50_000)?;
        if (k.exposure_us + k.readout_us) as f64 * 1e-6 * k.frame_rate_hz > 1.0 {
            return Err(self.fail(
                "camera",
                "exposure_us",
                k.exposure_us.to_string(),
                "at most 1 / frame_rate_hz - readout_us",
            ));
        }
        self.range("camera", "frame_timeout_ms", k.frame_timeout_ms, 10, 60_000)?;
        if let SettleFrames::Count(n) = k.settle_frames {
            self.range("camera", "settle_frames", n, 0, 16)?;
        }
        self.range("camera", "settle_margin_ms", k.settle_margin_ms, 0, 1000)?;
        self.range("camera", "reopen_s", k.reopen_s, 0.0, 3600.0)?;
        const BAUDS: [u32; 6] = [9600, 19_200, 38_400, 57_600, 115_200, 230_400];
        if !BAUDS.contains(&c.delayer.baud) {
            return Err(self.fail(
                "delayer",
                "baud",
                c.delayer.baud.to_string(),
                "9600, 19200, 38400, 57600, 115200, 230400",
            ));
        }
        let t = &c.threshold;
        if !BAUDS.contains(&t.baud) {
            return Err(self.fail(
                "threshold",
                "baud",
                t.baud.to_string(),
                "9600, 19200, 38400, 57600, 115200, 230400",
            ));
        }
        self.range("threshold", "address", t.address, 0, 30)?;
        self.range("threshold", "high_v", t.high_v, -9.9, 9.9)?;
        self.range("threshold", "low_v", t.low_v, -9.9, 9.9)?;
        if t.low_v >= t.high_v {
            return Err(self.fail("threshold", "low_v", t.low_v.to_string(), "below high_v"));
        }
        self.range("threshold", "width_ns", t.width_ns, 5.0, 999e6)?;
        if !["positive", "negative"].contains(&t.slope.as_str()) {
            return Err(self.fail(
                "threshold",
                "slope",
                format!("{:?}", t.slope),
                "positive, negative",
            ));
        }
        self.range("threshold", "threshold_v", t.threshold_v, -1.5, 1.5)?;
        let file_exists = |table: &str, key: &str, p: &Option<PathBuf>| match p {
            Some(p) if !p.is_file() => Err(self.fail(
                table,
                key,
                format!("{:?}", p.display().to_string()),
                "an existing file",
            )),
            _ => Ok(()),
        };
        file_exists("scene", "file", &c.scene.file)?;
        // Files a live calibration writes: there, or to be written in a folder that is.
        let later = |table: &str, key: &str, p: &Option<PathBuf>, check: LaterCheck| match p {
            Some(p) => check(p).map_err(|allowed| {
                self.fail(
                    table,
                    key,
                    format!("{:?}", p.display().to_string()),
                    allowed,
                )
            }),
            None => Ok(()),
        };
        later(
            "calibration",
            "reference",
            &c.calibration.reference,
            calibration::check_reference,
        )?;
        file_exists("sweeps", "file", &c.sweeps.file)?;
        if k.backend == Backend::Royale {
            c.royale
                .check(|key, value, allowed| self.fail("royale", key, value, allowed))?;
        }
        if let Some(d_o) = c.calibration.depth_offset_m {
            self.range("calibration", "depth_offset_m", d_o, -100.0, 100.0)?;
        }
        if !c.sweeps.start.is_empty() && c.sweeps.file.is_none() {
            return Err(self.fail(
                "sweeps",
                "start",
                format!("{:?}", c.sweeps.start),
                "a sweep of [sweeps] file, which is not set",
            ));
        }
        self.range(
            "sweeps",
            "min_period_ms",
            c.sweeps.min_period_ms,
            0,
            3_600_000,
        )?;
        self.depth(&c.depth)?;
        later(
            "sensor",
            "file",
            &c.sensor.file,
            calibration::check_noise_file,
        )?;
        self.sensor(&c.sensor)?;
        if c.scene.file.is_none() && (k.backend == Backend::Sim || c.royale.simulate) {
            return Err(self.fail(
                "scene",
                "file",
                "(missing)".into(),
                "a scene file: the sim backend renders it",
            ));
        }
        if c.calibration.reference.is_none() && k.backend != Backend::Sim && !c.royale.simulate {
            return Err(self.fail(
                "calibration",
                "reference",
                "(missing)".into(),
                "a reference curve from `pptof calibrate` (only the sim backend has its own)",
            ));
        }
        Ok(())
    }
}

/// The config `--print-default-config` prints: every key, with its default and meaning.
pub const DEFAULT_CONFIG: &str = include_str!("../../../config/pptofd.toml");

mod calibration;
mod depth;
mod royale;
mod sensor;
mod settle;
#[cfg(test)]
mod tests;
