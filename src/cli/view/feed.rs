//! The viewer's feed from the daemon: one thread holding a subscription to every depth
//! output, keeping the latest frame, the daemon's status (each second) and the live
//! figures, and reconnecting every second while the daemon is away. The page reads
//! snapshots of it; the thread never waits on the page.

use pptof_client::{Client, ClientError};
use pptof_protocol::camera_info::CameraInfo;
use pptof_protocol::wire::FrameHeader;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most points the 3-D view is sent (the valid pixels, evenly thinned).
pub const MAX_POINTS: usize = 40_000;

/// The latest depth frame, as the page draws it.
#[derive(Debug, Default)]
pub struct Latest {
    pub header: Option<FrameHeader>,
    pub depth: Vec<f32>,
    pub amplitude: Vec<f32>,
    pub crlb: Vec<f32>,
    pub validity: Vec<u8>,
    /// x, y, z of the valid pixels in the camera optical frame, metres (at most
    /// [`MAX_POINTS`]).
    pub points: Vec<f32>,
    /// Valid pixels, and the range of their depths the colour map spans (once per frame,
    /// not per request of the page).
    pub valid: usize,
    pub depth_range_m: Option<[f32; 2]>,
}

/// What the page is shown.
#[derive(Debug, Default)]
pub struct Feed {
    /// Connected and subscribed.
    pub connected: bool,
    /// Why not, as the client said it.
    pub error: Option<String>,
    /// Depth frames received since the viewer started.
    pub frames: u64,
    /// Arrival times of the last frames (for the frame rate).
    arrivals: VecDeque<Instant>,
    pub last_arrival: Option<Instant>,
    /// When the daemon last answered (a status reply or a frame).
    pub last_answer: Option<Instant>,
    pub status: Option<serde_json::Value>,
    pub latest: Arc<Latest>,
}

/// A daemon that has not answered for this long is shown as not answering, though its
/// socket is still connected (stopped with SIGSTOP, or hung); it is asked every second.
pub const SILENT_AFTER: Duration = Duration::from_millis(2500);

impl Feed {
    /// Connected and answering; else why not, in words.
    pub fn answering(&self, now: Instant) -> Result<(), String> {
        if !self.connected {
            return Err(self.error.clone().unwrap_or_else(|| "no connection".into()));
        }
        match self.last_answer.map(|t| now.saturating_duration_since(t)) {
            Some(age) if age > SILENT_AFTER => Err(format!(
                "connected, but no answer for {:.0} s (is pptofd stopped or hung?)",
                age.as_secs_f64()
            )),
            _ => Ok(()),
        }
    }

    /// Depth frames per second over the last 10 s (0 with fewer than two).
    pub fn fps(&self) -> f64 {
        match (self.arrivals.front(), self.arrivals.back()) {
            (Some(a), Some(b)) if self.arrivals.len() > 1 && b > a => {
                (self.arrivals.len() - 1) as f64 / (*b - *a).as_secs_f64()
            }
            _ => 0.0,
        }
    }

    fn arrived(&mut self, at: Instant) {
        self.frames += 1;
        self.last_arrival = Some(at);
        self.last_answer = Some(at);
        self.arrivals.push_back(at);
        while self
            .arrivals
            .front()
            .is_some_and(|&t| at.duration_since(t) > Duration::from_secs(10))
        {
            self.arrivals.pop_front();
        }
    }
}

/// Start the feed thread on the daemon at `socket`.
pub fn start(socket: PathBuf) -> Arc<Mutex<Feed>> {
    let feed = Arc::new(Mutex::new(Feed::default()));
    let shared = feed.clone();
    std::thread::Builder::new()
        .name("view-feed".into())
        .spawn(move || loop {
            let e = follow(&socket, &shared);
            {
                let mut f = shared.lock().unwrap_or_else(|p| p.into_inner());
                f.connected = false;
                f.error = Some(e.to_string());
            }
            std::thread::sleep(Duration::from_secs(1));
        })
        .expect("a thread for the viewer's feed");
    feed
}

/// Follow the daemon until the connection fails; returns why.
fn follow(socket: &std::path::Path, feed: &Mutex<Feed>) -> ClientError {
    let lock = || feed.lock().unwrap_or_else(|p| p.into_inner());
    let mut c = match Client::connect(socket) {
        Ok(c) => c,
        Err(e) => return e,
    };
    if let Err(e) = c.subscribe(&["depth", "amplitude", "validity", "crlb"]) {
        return e;
    }
    let mut info: Option<CameraInfo> = None;
    let mut status_at = Instant::now() - Duration::from_secs(10);
    loop {
        if status_at.elapsed() >= Duration::from_secs(1) {
            status_at = Instant::now();
            match c.status() {
                Ok(s) => {
                    info.clone_from(&s.camera_info);
                    let mut f = lock();
                    f.connected = true;
                    f.error = None;
                    f.last_answer = Some(Instant::now());
                    f.status = serde_json::to_value(&s).ok();
                }
                Err(e) => return e,
            }
        }
        match c.next_frame(Duration::from_millis(500)) {
            Ok(frame) => {
                let latest = match unpack(&frame, info.as_ref()) {
                    Ok(l) => l,
                    Err(e) => return e,
                };
                c.recycle(frame.payload);
                let mut f = lock();
                f.arrived(Instant::now());
                f.latest = Arc::new(latest);
            }
            Err(ClientError::Timeout(_)) => continue,
            Err(e) => return e,
        }
    }
}

/// A frame's arrays, and its valid pixels as points.
fn unpack(frame: &pptof_client::Frame, info: Option<&CameraInfo>) -> Result<Latest, ClientError> {
    let n = frame.header.width * frame.header.height;
    let get = |name: &str| -> Result<Vec<f32>, ClientError> {
        Ok(frame.f32s(name)?.unwrap_or_else(|| vec![f32::NAN; n]))
    };
    let depth = get("depth")?;
    let validity = frame.validity()?.unwrap_or_else(|| vec![1; n]);
    let mut points = Vec::new();
    if let Some(k) = info.filter(|k| k.image_width * k.image_height == n) {
        let valid: Vec<usize> = (0..n)
            .filter(|&i| validity[i] == 0 && depth[i].is_finite())
            .collect();
        let step = valid.len().div_ceil(MAX_POINTS).max(1);
        for &i in valid.iter().step_by(step) {
            let w = frame.header.width;
            let p = k.point(i % w, i / w, depth[i] as f64);
            points.extend(p.iter().map(|&v| v as f32));
        }
    }
    Ok(Latest {
        header: Some(frame.header.clone()),
        amplitude: get("amplitude")?,
        crlb: get("crlb")?,
        valid: validity.iter().filter(|&&c| c == 0).count(),
        depth_range_m: range(&depth, &validity),
        depth,
        validity,
        points,
    })
}

/// The 2nd and 98th percentiles of the valid depths (m), what the colour map spans.
fn range(depth: &[f32], validity: &[u8]) -> Option<[f32; 2]> {
    let mut v: Vec<f32> = depth
        .iter()
        .zip(validity)
        .filter(|(z, &c)| c == 0 && z.is_finite())
        .map(|(&z, _)| z)
        .collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    Some([at(0.02), at(0.98)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_frame_rate_is_over_the_last_ten_seconds() {
        let mut f = Feed::default();
        assert_eq!(f.fps(), 0.0);
        let t0 = Instant::now();
        for k in 0..5 {
            f.arrived(t0 + Duration::from_millis(250 * k));
        }
        assert!((f.fps() - 4.0).abs() < 1e-9, "{}", f.fps());
        // Twenty seconds later the old arrivals no longer count.
        f.arrived(t0 + Duration::from_secs(20));
        f.arrived(t0 + Duration::from_millis(20_500));
        assert!((f.fps() - 2.0).abs() < 1e-9, "{}", f.fps());
        assert_eq!(f.frames, 7);
    }

    #[test]
    fn a_daemon_that_stops_answering_is_shown_so_while_still_connected() {
        let mut f = Feed::default();
        let t0 = Instant::now();
        assert!(f.answering(t0).is_err());
        f.connected = true;
        f.arrived(t0);
        assert!(f.answering(t0 + Duration::from_secs(2)).is_ok());
        let e = f.answering(t0 + Duration::from_secs(3)).unwrap_err();
        assert!(e.contains("no answer for 3 s"), "{e}");
    }

    #[test]
    fn the_colour_range_is_over_valid_depths_only() {
        let depth = [0.25, 0.26, f32::NAN, 9.0, 0.27];
        let validity = [0, 0, 0, 2, 0];
        assert_eq!(range(&depth, &validity), Some([0.25, 0.27]));
        assert_eq!(range(&[f32::NAN], &[0]), None);
    }
}
