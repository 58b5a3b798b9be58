//! Golden frames: the bytes of each kind of message the daemon and the client exchange,
//! built from fixed values and compared with the files in `tests/golden/`, so a change that
//! moves the protocol's types (into their own crate, a new module) cannot change a byte on
//! the wire unnoticed. The files were written by the build before the protocol became the
//! `pptof-protocol` crate.

use pptof::acquisition::BenchTime;
use pptof::depth::noise::NoiseSource;
use pptof::stage::DepthOutput;
use pptof_base::lens::Lens;
use pptof_protocol::camera_info::CameraInfo;
use pptof_protocol::setup::{Setup, StageEstimator};
use pptof_protocol::status::{
    CalibrationStatus, CounterSnapshot, Fault, FaultKind, LatencySummary, RunState, Status,
    StatusLatency,
};
use pptof_protocol::wire::{
    self, Command, Drops, ErrorBody, Event, FrameHeader, Kind, NoiseModel, Reply, Request,
};

fn noise() -> NoiseModel {
    NoiseModel {
        electrons_per_dn: 1.5,
        read_noise_e: 5.0,
        dark_offset_dn: 128.0,
        quantized: true,
    }
}

/// The messages, built from fixed values in every field a message can carry.
fn messages() -> Vec<(&'static str, Vec<u8>)> {
    let request = wire::encode(
        Kind::Request,
        &Request {
            id: 7,
            command: Command::Start {
                sweep: Some("paper-4".into()),
            },
        },
        &[],
    );
    let event = wire::encode(
        Kind::Event,
        &Event::Dropped {
            frames: 2,
            total: 9,
        },
        &[],
    );
    let camera_info = CameraInfo::pinhole(4, 3, (312.5, 300.0), (1.5, 1.0));
    let latency = |n: usize| LatencySummary {
        count: n,
        last_ms: Some(1.25 * n as f64),
        median_ms: Some(1.0),
        max_ms: (n > 1).then_some(3.5),
    };
    let status = Status {
        version: "0.1.0".into(),
        protocol: wire::VERSION,
        backend: "sim".into(),
        state: RunState::Running,
        sweep: Some("paper-4".into()),
        sweeps: vec!["paper-4".into(), "target-20mm".into()],
        delays_ps: vec![17_500, 20_500, 23_500, 26_500],
        exposure_us: 5000,
        threshold: "1.20 V, 20 ns".into(),
        uptime_s: 12.5,
        counters: CounterSnapshot {
            sweeps: 11,
            frames: 440,
            board_drops: 1,
            raw_frames_discarded_settle: 4,
            raw_frames_discarded_late: 3,
            bench_seconds: 2.25,
            stage_drops: 2,
            stage_errors: 0,
            depth_frames: 9,
            sweeps_not_estimated: 1,
            sweeps_uncalibrated: 0,
            replans: 1,
            client_drops: 5,
            faults: 1,
            bad_messages: 2,
            clients: 1,
            clients_total: 3,
        },
        latency: StatusLatency {
            sweep: latency(3),
            estimate: latency(1),
            delivery: LatencySummary::default(),
        },
        last_fault: Some(Fault {
            kind: FaultKind::Delayer,
            message: "no reply within 200 ms".into(),
            at_s: 3.5,
            recovered: true,
        }),
        depth_scheduling: "ordinary".into(),
        plan: Some(serde_json::json!({"delays": 4, "frames_per_delay": 16})),
        camera_info: Some(camera_info.clone()),
        calibration: CalibrationStatus {
            calibrated: true,
            reference: Some("/var/lib/pptof/reference.npy".into()),
            rows: 1608,
            depth_offset_m: 0.125,
            note: None,
            noise: "the sensor model".into(),
            noise_file: Some("/var/lib/pptof/sensor.toml".into()),
        },
        sweep_note: Some("3 of 12 pixels valid".into()),
    };
    let reply = wire::encode(
        Kind::Reply,
        &Reply {
            id: 3,
            ok: true,
            error: None,
            result: Some(serde_json::to_value(&status).unwrap()),
        },
        &[],
    );
    let refused = wire::encode(
        Kind::Reply,
        &Reply {
            id: 4,
            ok: false,
            error: Some(ErrorBody {
                kind: "busy".into(),
                message: "the daemon serves at most 8 clients".into(),
            }),
            result: None,
        },
        &[],
    );
    let setup = Setup {
        estimator: StageEstimator::Ml,
        zero_offset: false,
        reference: vec![[-1e-9, 0.25], [0.0, 1.0], [1e-9, 0.25]],
        scene_toml: Some("[camera]\nwidth = 4\n".into()),
        depth_offset_m: 0.125,
        threads: 2,
        noise: Some(noise()),
        false_alarm: 1e-6,
        modulation_false_alarm: 1e-5,
        mixed_false_alarm: Some(1e-4),
        steady_light_false_alarm: Some(1e-4),
        ambiguity_false_alarm: None,
        multipath_rate: Some(1e-3),
        surfaces_m: Some([0.2, 4.0]),
        mask_runs: Some(vec![5, 2, 5]),
        camera_info: Some(camera_info),
        lens: Some(Lens {
            focal_px: (312.5, 300.0),
            centre_px: (1.5, 1.0),
            radial: [0.01, -0.002, 0.0],
            tangential: (0.0005, 0.0),
        }),
    };
    let setup_message = wire::encode(Kind::Setup, &setup, &[]);
    let n = 12;
    let frame = DepthOutput {
        sequence: 41,
        timestamp_ns: 1_766_400_000_123_456_789,
        sweep: "paper-4".into(),
        delays_ps: vec![17_500, 20_500, 23_500, 26_500],
        board_sequences: [100, 163],
        width: 4,
        height: 3,
        depth_offset_m: 0.125,
        drops: Drops {
            board: 1,
            depth_stage: 2,
            client: 0,
        },
        completed: None,
        estimate_ms: 4.5,
        noise: Some(NoiseSource::Model),
        bench: BenchTime {
            first_start_us: 1_000,
            last_end_us: 1_321_000,
            used: 64,
            discarded_settle: 0,
            discarded_late: 3,
            exposure_us: 5000,
        },
        plan: Some(std::sync::Arc::new(serde_json::json!({"target_m": 0.02}))),
        achieved_m: Some(0.0175),
        multipath: Some([10, 1]),
        depth: (0..n)
            .map(|i| {
                if i == 5 {
                    f32::NAN
                } else {
                    0.25 + i as f32 * 1e-3
                }
            })
            .collect(),
        depth_left_out: false,
        path: (0..n)
            .map(|i| {
                if i == 5 {
                    f32::NAN
                } else {
                    0.5 + i as f32 * 1e-3
                }
            })
            .collect(),
        amplitude: (0..n).map(|i| 100.0 + i as f32).collect(),
        validity: (0..n).map(|i| if i == 5 { 2 } else { 0 }).collect(),
        crlb: (0..n)
            .map(|i| if i == 5 { f32::NAN } else { 0.004 })
            .collect(),
    };
    let mut depth = Vec::new();
    frame.encode(&[true; 5], 6, &mut depth);
    let mut depth_only = Vec::new();
    frame.encode(&[true, false, false, true, false], 0, &mut depth_only);
    vec![
        ("request", request),
        ("event", event),
        ("status_reply", reply),
        ("busy_reply", refused),
        ("setup", setup_message),
        ("depth_frame", depth),
        ("depth_frame_depth_validity", depth_only),
    ]
}

fn golden_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Each message's bytes equal the stored ones (written once by the build before the
/// protocol moved into its own crate; `PPTOF_WRITE_GOLDEN=1` writes them anew, which a
/// change to the protocol must do on purpose, with docs/socket-protocol.md).
#[test]
fn the_wire_bytes_are_the_stored_ones() {
    let write = std::env::var_os("PPTOF_WRITE_GOLDEN").is_some();
    for (name, bytes) in messages() {
        let path = golden_dir().join(format!("{name}.bin"));
        if write {
            std::fs::create_dir_all(golden_dir()).unwrap();
            std::fs::write(&path, &bytes).unwrap();
            continue;
        }
        let stored = std::fs::read(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (the golden frames are kept in git)",
                path.display()
            )
        });
        if stored != bytes {
            let at = stored
                .iter()
                .zip(&bytes)
                .position(|(a, b)| a != b)
                .unwrap_or(stored.len().min(bytes.len()));
            panic!(
                "{name}: {} bytes stored, {} built, first difference at byte {at}:\nstored {:?}\nbuilt  {:?}",
                stored.len(),
                bytes.len(),
                String::from_utf8_lossy(&stored[at.saturating_sub(40)..(at + 40).min(stored.len())]),
                String::from_utf8_lossy(&bytes[at.saturating_sub(40)..(at + 40).min(bytes.len())]),
            );
        }
    }
}

/// The stored messages read back through the protocol's own reader to the values built,
/// so the golden files are messages and not just bytes.
#[test]
fn the_stored_messages_parse_back() {
    for (name, bytes) in messages() {
        let m = wire::read_message(&mut bytes.as_slice(), wire::MAX_PAYLOAD)
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .unwrap();
        match name {
            "setup" => assert_eq!(m.kind, Kind::Setup),
            "status_reply" | "busy_reply" => assert_eq!(m.kind, Kind::Reply),
            "request" => assert_eq!(m.kind, Kind::Request),
            "event" => assert_eq!(m.kind, Kind::Event),
            _ => {
                assert_eq!(m.kind, Kind::Depth);
                let h: FrameHeader = m.header_as().unwrap();
                assert_eq!((h.width, h.height, h.sequence), (4, 3, 41));
                let validity = h.arrays.iter().find(|a| a.name == "validity").unwrap();
                assert_eq!(validity.slice(&m.payload).unwrap()[5], 2);
            }
        }
    }
}
