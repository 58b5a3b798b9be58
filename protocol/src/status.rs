//! The daemon's status (the `status` command's result): its state, counters, recent
//! latencies, last fault and calibration, as they go onto the wire.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The daemon's monotonic counters since it started, as read at one moment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CounterSnapshot {
    pub sweeps: u64,
    pub frames: u64,
    pub board_drops: u64,
    /// Raw frames discarded by `settle_frames = N`.
    #[serde(default)]
    pub raw_frames_discarded_settle: u64,
    /// Raw frames discarded because their exposure began before the acknowledgement.
    #[serde(default)]
    pub raw_frames_discarded_late: u64,
    /// Bench seconds of the completed sweeps (board clock).
    #[serde(default)]
    pub bench_seconds: f64,
    pub stage_drops: u64,
    pub stage_errors: u64,
    pub depth_frames: u64,
    /// Sweeps not estimated: no client subscribed to a depth output.
    #[serde(default)]
    pub sweeps_not_estimated: u64,
    /// Sweeps not estimated because the daemon had no reference curve yet.
    #[serde(default)]
    pub sweeps_uncalibrated: u64,
    /// Target sweeps planned again because their frames fell short of the plan.
    #[serde(default)]
    pub replans: u64,
    pub client_drops: u64,
    pub faults: u64,
    pub bad_messages: u64,
    pub clients: usize,
    pub clients_total: u64,
}

/// Last, median and largest of the recent values of a latency.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    pub count: usize,
    pub last_ms: Option<f64>,
    pub median_ms: Option<f64>,
    pub max_ms: Option<f64>,
}

/// What the acquisition is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    Starting,
    Idle,
    Running,
    /// The bench failed; the acquisition is recovering.
    Fault,
    /// A thread of the daemon panicked or ended (the status's `last_fault` says which and why):
    /// after a panic the acquisition waits for a `sweep start` and the depth stage goes on
    /// with its next sweep; a thread that ended is gone, and the watchdog is no longer fed,
    /// so systemd restarts the service.
    Faulted,
    Stopping,
}

/// What failed, on the wire as its snake_case name (`"delayer"`, `"frame_size"`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// The delayer did not answer or refused a delay.
    Delayer,
    /// The camera board (or Royale) failed or was lost.
    Board,
    /// A frame of the wrong size came from the board.
    FrameSize,
    /// A sweep was interrupted (never a fault on its own; kept for the acquisition's
    /// own error kinds).
    Interrupted,
    /// A sweep could not start (its delays outside the window, none planned).
    Sweep,
    /// The depth stage failed on a frame.
    Stage,
    /// A thread of the daemon panicked (caught; it goes on).
    Panic,
    /// A thread of the daemon ended; nothing restarts it.
    Thread,
    /// A kind this build does not know (from a newer daemon).
    #[serde(other)]
    Other,
}

impl FaultKind {
    /// The name on the wire and in the log.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultKind::Delayer => "delayer",
            FaultKind::Board => "board",
            FaultKind::FrameSize => "frame_size",
            FaultKind::Interrupted => "interrupted",
            FaultKind::Sweep => "sweep",
            FaultKind::Stage => "stage",
            FaultKind::Panic => "panic",
            FaultKind::Thread => "thread",
            FaultKind::Other => "other",
        }
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A fault of the bench, as reported.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fault {
    pub kind: FaultKind,
    pub message: String,
    /// Seconds since the daemon started.
    pub at_s: f64,
    /// Whether the acquisition recovered (a sweep completed since).
    pub recovered: bool,
}

/// Recent latencies in a status report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusLatency {
    pub sweep: LatencySummary,
    pub estimate: LatencySummary,
    pub delivery: LatencySummary,
}

/// The daemon's status (the `status` command's result).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub version: String,
    pub protocol: u8,
    pub backend: String,
    pub state: RunState,
    pub sweep: Option<String>,
    pub sweeps: Vec<String>,
    pub delays_ps: Vec<u32>,
    pub exposure_us: u32,
    pub threshold: String,
    pub uptime_s: f64,
    pub counters: CounterSnapshot,
    pub latency: StatusLatency,
    pub last_fault: Option<Fault>,
    /// How the depth threads are scheduled (`[depth] realtime_priority`): "SCHED_FIFO
    /// priority 10", "ordinary", or "ordinary: real-time priority 10 refused (...)". Empty
    /// from a daemon that predates it.
    #[serde(default)]
    pub depth_scheduling: String,
    /// The running target sweep's plan (`sweep start` of a `scheme = "target"` sweep).
    #[serde(default)]
    pub plan: Option<serde_json::Value>,
    /// The camera's intrinsics in ROS camera_info form (absent without a scene file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_info: Option<crate::camera_info::CameraInfo>,
    /// Whether depth can be estimated: the reference in use, or why there is none.
    #[serde(default)]
    pub calibration: CalibrationStatus,
    /// Set when the running sweep's first depth frame left almost no pixel valid: how
    /// many were, why, and what to change (the daemon's judge of a first frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep_note: Option<String>,
}

/// What the status says of the calibration.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStatus {
    pub calibrated: bool,
    /// The reference file of the config (absent: the simulated world's own curve).
    #[serde(default)]
    pub reference: Option<PathBuf>,
    /// Rows of the curve in use (0 while uncalibrated).
    #[serde(default)]
    pub rows: usize,
    /// d_o in use, m.
    #[serde(default)]
    pub depth_offset_m: f64,
    /// While uncalibrated: why, and what to do.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The noise model behind detection and the CRLB, in words (its values and where they
    /// came from), as the daemon's `noise_summary` says it.
    #[serde(default)]
    pub noise: String,
    /// `[sensor] file`: where a measured noise model is kept (absent: nowhere).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_file: Option<PathBuf>,
}

impl CalibrationStatus {
    /// The curve in use in words: its rows, where it came from and d_o ("1608 rows from
    /// /var/lib/pptof/reference.npy, d_o 6.0002 m"), as `pptof status` and `doctor` say it.
    pub fn summary(&self) -> String {
        format!(
            "{} rows{}, d_o {:.4} m",
            self.rows,
            self.reference.as_ref().map_or(
                " (the simulated world's own curve)".into(),
                |p| format!(" from {}", p.display())
            ),
            self.depth_offset_m
        )
    }
}

#[cfg(test)]
mod tests {
    use super::FaultKind;

    /// A fault's kind is its snake_case name on the wire, both ways, and a kind this
    /// build does not know reads as `Other` instead of failing the whole status.
    #[test]
    fn fault_kinds_keep_their_wire_names() {
        for k in [
            FaultKind::Delayer,
            FaultKind::Board,
            FaultKind::FrameSize,
            FaultKind::Interrupted,
            FaultKind::Sweep,
            FaultKind::Stage,
            FaultKind::Panic,
            FaultKind::Thread,
        ] {
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.as_str()));
            assert_eq!(serde_json::from_str::<FaultKind>(&json).unwrap(), k);
        }
        let unknown: FaultKind = serde_json::from_str("\"laser\"").unwrap();
        assert_eq!(unknown, FaultKind::Other);
    }
}
