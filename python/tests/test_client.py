"""The package against a simulated pptofd: frames, intrinsics, commands, errors."""
import os
import signal
import struct
import subprocess
import time
import warnings

import numpy as np
import pytest

import pptof
from conftest import PPTOF, Peer


def test_a_grabbed_frame_is_depth_in_metres_with_nan_where_invalid(daemon):
    with pptof.connect(daemon.socket) as cam:
        frames = cam.grab(2)
    assert [f.sequence for f in frames] == sorted(f.sequence for f in frames)
    for f in frames:
        assert f.depth.dtype == np.float32 and f.depth.shape == (30, 80)
        assert f.validity.dtype == np.uint8 and f.crlb.dtype == np.float32
        valid = f.validity == 0
        assert valid.mean() > 0.5
        assert np.isnan(f.depth[~valid]).all() and np.isfinite(f.depth[valid]).all()
        # The Boehler star 25 cm from the camera (z-depth, metres).
        assert 0.2 < float(np.median(f.depth[valid])) < 0.35
        assert (f.crlb[valid] > 0).all() and (f.crlb[valid] < 0.05).all()
        assert f.sweep == "small-16" and len(f.delays_ps) == 16
        assert f.bench_seconds > 0 and f.latency_ms > 0 and f.timestamp_ns > 1.7e18
        assert f.drops["board"] == 0
        # The raw frames' exposure and when the last reached the daemon.
        assert f.exposure_us == 5000
        assert 0 < f.raw_completed_ns <= f.timestamp_ns
        start, end = f.exposure_board_us
        assert end > start and abs((end - start) * 1e-6 - f.bench_seconds) < 1e-9
        first, last = f.board_sequences
        assert last >= first + 15


def test_organized_points_keep_the_pixel_mapping(daemon):
    with pptof.connect(daemon.socket) as cam:
        f = cam.grab(1)[0]
    cloud = f.points(organized=True)
    assert cloud.shape == (30, 80, 3)
    valid = f.validity == pptof.Validity.VALID
    assert np.isnan(cloud[~valid]).all() and np.isfinite(cloud[valid]).all()
    # The same points as the unorganised cloud, in row-major order.
    assert np.array_equal(cloud[valid], f.points())
    assert (cloud[valid][:, 2] == f.depth[valid]).all()


def test_points_are_the_valid_pixels_in_the_camera_optical_frame(daemon):
    with pptof.connect(daemon.socket) as cam:
        f = cam.grab(1)[0]
        status = cam.status()
    k = f.intrinsics
    assert (k.width, k.height) == (80, 30)
    assert pptof.CameraInfo.from_json(status["camera_info"]) == k
    p = f.points()
    valid = f.validity == 0
    assert p.shape == (int(valid.sum()), 3)
    np.testing.assert_array_equal(p[:, 2], f.depth[valid].astype(np.float64))
    # Projected back through K, each point lands on its own pixel.
    v, u = np.nonzero(valid)
    np.testing.assert_allclose(p[:, 0] / p[:, 2] * k.fx + k.cx, u, atol=1e-9)
    np.testing.assert_allclose(p[:, 1] / p[:, 2] * k.fy + k.cy, v, atol=1e-9)
    # The optical axis: pixels left of the principal point have x < 0, above it y < 0.
    assert (p[u < k.cx - 1, 0] < 0).all() and (p[v < k.cy - 1, 1] < 0).all()


def read_ply(path):
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int(header.split("element vertex ")[1].split()[0])
    return header, np.frombuffer(data[end:], dtype="<f4").reshape(n, 4)


def test_grab_s_cloud_is_the_reprojection_of_its_depth_with_its_camera_info(daemon, tmp_path):
    out = tmp_path / "grab"
    subprocess.run([PPTOF, "grab", "--socket", daemon.socket, "-n", "1", "--out", str(out)],
                   check=True, capture_output=True)
    info = pptof.CameraInfo.from_yaml((out / "camera_info.yaml").read_text())
    with pptof.connect(daemon.socket) as cam:
        assert info == cam.intrinsics
    depth = np.load(out / "depth.npy")[0]
    validity = np.load(out / "validity.npy")[0]
    # Open3D's create_from_depth_image, by hand: x = (u - cx) z / fx, y = (v - cy) z / fy.
    v, u = np.nonzero(validity == 0)
    z = depth[v, u].astype(np.float64)
    expected = np.stack([(u - info.cx) * z / info.fx, (v - info.cy) * z / info.fy, z], axis=1)
    header, cloud = read_ply(out / "cloud.ply")
    assert "comment frame camera_optical" in header
    assert cloud.shape[0] == expected.shape[0] > 1000
    assert np.abs(cloud[:, :3] - expected).max() < 1e-6


def test_commands_load_start_stop_and_exposure(daemon):
    with pptof.connect(daemon.socket) as cam:
        names = cam.sweep_load(
            '[[sweep]]\nname = "six"\nscheme = "uniform"\ncount = 6\nstart_ns = 18.0\nwidth_ns = 8.0\n',
            file="six.toml",
        )
        assert names == ["six"]
        assert cam.sweep_start("six")["sweep"] == "six"
        # Frames of the sweep that was running may still be on their way.
        f = next(f for f in cam.frames(count=20) if f.sweep == "six")
        assert len(f.delays_ps) == 6
        cam.sweep_stop()
        t0 = time.monotonic()
        while cam.status()["state"] != "idle":
            assert time.monotonic() - t0 < 10, cam.status()
            time.sleep(0.05)
        # The exposure takes effect at the next sweep.
        cam.set_exposure(4000)
        assert cam.sweep_start("small-16")["sweep"] == "small-16"
        t0 = time.monotonic()
        while cam.status()["exposure_us"] != 4000:
            assert time.monotonic() - t0 < 10, cam.status()
            time.sleep(0.05)
        cam.set_exposure(5000)
        assert cam.sweep_start("small-16")["sweep"] == "small-16"
        with pytest.raises(pptof.DaemonError) as e:
            cam.sweep_start("no-such-sweep")
        assert e.value.kind == "unknown_sweep" and "small-16" in e.value.message
        with pytest.raises(pptof.DaemonError) as e:
            cam.sweep_load('[[sweep]]\nname = "bad"\nscheme = "uniform"\ncount = 0\n', file="bad.toml")
        assert e.value.kind == "invalid_sweep" and "bad.toml" in e.value.message
        # An exposure no camera takes is refused here, with the range, before it is sent.
        for bad in (0, -5, 50_001, 4000.5, True):
            with pytest.raises(ValueError) as e:
                cam.set_exposure(bad)
            assert "1 to 50000" in str(e.value)
        # The connection is still good after the refusals.
        assert cam.status()["state"] in ("running", "idle")
        with pytest.raises(ValueError):
            cam.subscribe(["depth", "colour"])


def test_a_daemon_killed_mid_stream_raises_daemon_gone_without_a_hang(own_daemon):
    cam = pptof.connect(own_daemon.socket, timeout=20)
    stream = cam.frames()
    next(stream)
    own_daemon.signal(signal.SIGKILL)
    t0 = time.monotonic()
    with pytest.raises(pptof.DaemonGone) as e:
        for _ in stream:
            pass
    assert time.monotonic() - t0 < 5
    assert "closed the connection" in str(e.value)
    cam.close()


def test_a_daemon_stopped_mid_stream_says_it_is_shutting_down(own_daemon):
    with pptof.connect(own_daemon.socket, timeout=20) as cam:
        stream = cam.frames()
        next(stream)
        own_daemon.signal(signal.SIGTERM)
        t0 = time.monotonic()
        with pytest.raises(pptof.DaemonGone) as e:
            for _ in stream:
                pass
        assert time.monotonic() - t0 < 5
        assert "shutting down" in str(e.value) or "closed the connection" in str(e.value)


def test_a_slow_reader_hears_of_the_frames_it_lost(daemon):
    with pptof.connect(daemon.socket) as cam:
        stream = cam.frames(outputs=("depth", "validity"))
        first = next(stream)
        time.sleep(3.0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            later = [next(stream) for _ in range(40)]
    drops = [w for w in caught if issubclass(w.category, pptof.DroppedFrames)]
    assert drops, "no DroppedFrames warning"
    assert cam.dropped > 0
    assert sum(f.dropped_before for f in later) == cam.dropped
    # The frames after the gap skip the dropped sequences, and say how many in all.
    assert later[-1].sequence - first.sequence > 40
    assert later[-1].drops["client"] == cam.dropped


def test_errors_name_the_cause(tmp_path, monkeypatch):
    with pytest.raises(pptof.DaemonGone) as e:
        pptof.connect(str(tmp_path / "no.sock"))
    assert "Is pptofd running?" in str(e.value)
    monkeypatch.setenv("PPTOF_SOCKET", str(tmp_path / "env.sock"))
    with pytest.raises(pptof.DaemonGone) as e:
        pptof.connect()
    assert "env.sock" in str(e.value)


def test_garbage_from_a_peer_is_a_protocol_error(tmp_path):
    path = str(tmp_path / "fake.sock")
    peer = Peer(path, [struct.pack("<4sBBHII", b"HTTP", 1, 2, 0, 2, 0) + b"{}"])
    with pptof.connect(path, timeout=5) as cam:
        with pytest.raises(pptof.ProtocolError) as e:
            cam.status()
    assert "magic" in str(e.value)
    peer.close()


def test_a_silent_peer_is_a_timeout_that_names_the_reply_it_waited_for(tmp_path):
    path = str(tmp_path / "silent.sock")
    peer = Peer(path, [b""])
    with pptof.connect(path, timeout=0.3) as cam:
        with pytest.raises(pptof.Timeout) as e:
            cam.status()
    assert str(e.value) == "no reply to `status` from pptofd within 0.3 s", str(e.value)
    peer.close()


def test_the_environment_names_the_socket(daemon, monkeypatch):
    monkeypatch.setenv("PPTOF_SOCKET", daemon.socket)
    with pptof.connect() as cam:
        assert cam.status()["backend"] == "sim"
        assert os.environ["PPTOF_SOCKET"] == cam.path


def test_the_example_in_the_docs_prints_the_median_depth(daemon):
    import json
    import pathlib
    import sys

    example = pathlib.Path(__file__).resolve().parents[2] / "docs" / "examples" / "read_depth.py"
    out = subprocess.run([sys.executable, str(example), daemon.socket],
                         check=True, capture_output=True, text=True).stdout
    v = json.loads(out)
    assert v["shape"] == [30, 80] and v["valid"] > 80 * 30 // 2 and v["points"] == v["valid"]
    assert 0.2 < v["median_depth_m"] < 0.35
