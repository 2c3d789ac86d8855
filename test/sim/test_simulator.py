"""Tests of the simulator (cm_bnb_ros.sim), the event encoders (cm_bnb_ros.io.encoders),
the bag writer and ``cm-bnb simulate``.

Simulations here use small sensors (the DAVIS240C calibration scaled down) and tens of
milliseconds, so each takes well under a second once the kernels are compiled.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO_ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cm_bnb_ros.errors import ConfigError, InputError
from cm_bnb_ros.io.bags import iter_messages, open_bag, read_events
from cm_bnb_ros.io.decoders import Evt3State, decode_event_packet
from cm_bnb_ros.io.dvs import decode_dvs_event_array_bytes
from cm_bnb_ros.io.encoders import (
    Evt3EncoderState,
    encode_dvs_event_array,
    encode_evt3,
)
from cm_bnb_ros.io.events import Events
from cm_bnb_ros.sim.motion import MotionProfile, make_profile, orientations_at
from cm_bnb_ros.sim.simulator import (
    KIND_HOT,
    KIND_NOISE,
    KIND_SIGNAL,
    SimConfig,
    davis240c_like,
    simulate,
)
from cm_bnb_ros.sim.writer import write_bag
from cm_bnb_ros.tools.cli import main

HYP = settings(max_examples=60, deadline=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
EVT3_TOPIC = "/event_camera/events"
DVS_TOPIC = "/dvs/events"
SMALL = davis240c_like(64, 48)


def quiet(**kw) -> SimConfig:
    """A small, fast configuration (64x48, 40 ms, coarse texture)."""
    base = dict(duration=0.04, camera=SMALL, texture_width=1024, seed=7)
    base.update(kw)
    return SimConfig(**base)


@pytest.fixture(scope="module")
def small_result():
    return simulate(quiet(profile="slow", peak_rate_deg=120.0))


# ===================================================================== evt3 encoder
@st.composite
def event_stream(draw):
    """Sorted events with small and huge time gaps (several 24-bit wraps), and cuts."""
    n = draw(st.integers(0, 300))
    gaps = draw(st.lists(st.one_of(st.integers(0, 3), st.integers(0, 5000),
                                   st.integers(0, 2**24), st.integers(2**24, 3 * 2**24)),
                         min_size=n, max_size=n))
    t_us = np.cumsum(np.array(gaps, np.int64)) + draw(st.integers(0, 2**25))
    x = draw(st.lists(st.integers(0, 2047), min_size=n, max_size=n))
    y = draw(st.lists(st.sampled_from([0, 1, 5, 2047]) | st.integers(0, 2047), min_size=n,
                      max_size=n))
    p = draw(st.lists(st.integers(0, 1), min_size=n, max_size=n))
    cuts = sorted(draw(st.lists(st.integers(0, n), max_size=8)))
    ev = Events.from_arrays(np.array(x, np.int64), np.array(y, np.int64), t_us * 1000,
                            np.array(p, np.int64))
    return ev, cuts


@HYP
@given(event_stream(), st.booleans())
def test_evt3_encode_decode_roundtrip_across_packets(stream, sync: bool) -> None:
    ev, cuts = stream
    enc, dec = Evt3EncoderState(), Evt3State()
    edges = [0, *cuts, len(ev)]
    parts = []
    for a, b in zip(edges[:-1], edges[1:]):
        data = encode_evt3(ev[a:b], state=enc, sync=sync)
        assert len(data) % 2 == 0
        parts.append(decode_event_packet("evt3", data, 2048, 2048, 0, state=dec))
    assert Events.concatenate(parts).equals(ev)


@HYP
@given(event_stream())
def test_evt3_single_packet_and_time_base(stream) -> None:
    ev, _ = stream
    assert decode_event_packet("evt3", encode_evt3(ev), 0, 0, 0).equals(ev)
    if len(ev):
        tb = int(ev.t[0]) - 3000 if ev.t[0] >= 3000 else 0
        data = encode_evt3(ev, time_base_ns=tb)
        assert decode_event_packet("evt3", data, 0, 0, tb).equals(ev)


def test_evt3_words_follow_the_upstream_rule() -> None:
    # TIME_HIGH/TIME_LOW when they change, ADDR_Y when y changes, then ADDR_X
    ev = Events.from_arrays([1, 2, 3, 4], [5, 5, 6, 6], [4096_000, 4096_000, 4097_000, 8192_000],
                            [1, 0, 1, 1])
    words = np.frombuffer(encode_evt3(ev), "<u2")
    assert [hex(w) for w in words] == [
        "0x8001", "0x6000", "0x5", "0x2801", "0x2002",
        "0x6001", "0x6", "0x2803",
        "0x8002", "0x6000", "0x2804"]
    # a carried state writes only the changes; sync re-states time and row
    state = Evt3EncoderState()
    encode_evt3(ev[0:2], state=state, sync=False)
    tail = np.frombuffer(encode_evt3(ev[2:], state=state, sync=False), "<u2")
    assert [hex(w) for w in tail] == ["0x6001", "0x6", "0x2803", "0x8002", "0x6000", "0x2804"]
    assert state.last_t_us == 8192 and state.time_high == 2 and state.y == 6


def test_evt3_long_gap_gets_filler_time_high_words() -> None:
    t = np.array([1_000, 40_000_000_000], np.int64)  # a 40 s gap: two 24-bit wraps
    ev = Events.from_arrays([0, 1], [0, 0], t, [0, 1])
    words = np.frombuffer(encode_evt3(ev), "<u2")
    highs = [int(w) & 0xFFF for w in words if int(w) >> 12 == 0x8]
    assert len(highs) > 2 and all(0 < (b - a) % 4096 <= 2048 for a, b in zip(highs, highs[1:]))
    assert decode_event_packet("evt3", words.tobytes(), 0, 0, 0).equals(ev)


def test_evt3_encoder_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="decrease"):
        encode_evt3(Events.from_arrays([0, 0], [0, 0], [2000, 1000], [0, 0]))
    with pytest.raises(InputError, match="whole microsecond"):
        encode_evt3(Events.from_arrays([0], [0], [1500], [0]))
    with pytest.raises(InputError, match="2047"):
        encode_evt3(Events.from_arrays([2048], [0], [1000], [0]))
    with pytest.raises(InputError, match="precedes time_base"):
        encode_evt3(Events.from_arrays([0], [0], [1000], [0]), time_base_ns=2000)
    state = Evt3EncoderState()
    encode_evt3(Events.from_arrays([0], [0], [5000], [0]), state=state)
    with pytest.raises(InputError, match="before the previous packet"):
        encode_evt3(Events.from_arrays([0], [0], [4000], [0]), state=state)
    assert state.last_t_us == 5  # unchanged by the failed call
    with pytest.raises(InputError, match="expects Events"):
        encode_evt3([1, 2, 3])  # type: ignore[arg-type]
    assert encode_evt3(Events.empty()) == b""


# ====================================================================== dvs encoder
@pytest.mark.parametrize("n", [0, 1, 2, 7])
@pytest.mark.parametrize("frame_id", ["", "cam", "camera_optical_frame"])
def test_dvs_bytes_equal_rosbags_serialisation(n: int, frame_id: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    store = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(store)
    ty = store.types
    rng = np.random.default_rng(n)
    ev = Events.from_arrays(rng.integers(0, 640, n), rng.integers(0, 480, n),
                            np.sort(rng.integers(0, 5 * 10**9, n)), rng.integers(0, 2, n))
    T = ty["builtin_interfaces/msg/Time"]
    msg = ty["dvs_msgs/msg/EventArray"](
        header=ty["std_msgs/msg/Header"](stamp=T(sec=3, nanosec=7), frame_id=frame_id),
        height=480, width=640,
        events=[ty["dvs_msgs/msg/Event"](x=int(ev.x[i]), y=int(ev.y[i]),
                                         ts=T(sec=int(ev.t[i] // 10**9),
                                              nanosec=int(ev.t[i] % 10**9)),
                                         polarity=bool(ev.p[i])) for i in range(n)])
    ref = bytes(store.serialize_cdr(msg, "dvs_msgs/msg/EventArray"))
    mine = encode_dvs_event_array(ev, width=640, height=480, stamp_ns=3 * 10**9 + 7,
                                  frame_id=frame_id)
    assert mine == ref
    assert decode_dvs_event_array_bytes(mine, ros1=False).events.equals(ev)


# ====================================================================== motion
def test_orientation_integration_matches_closed_form() -> None:
    from cm_bnb_ros.core.model.warp import rotation_matrix

    w = np.array([0.3, -1.2, 2.0])
    t = np.array([0.0, 0.1, 0.5, 1.0])
    rot = orientations_at(MotionProfile.constant(w), t)
    for ti, r in zip(t, rot):
        np.testing.assert_allclose(r, rotation_matrix(w * ti), atol=1e-11)


@pytest.mark.parametrize("name", ["slow", "fast", "pan", "tilt", "roll", "steps"])
def test_profiles_reach_their_peak(name: str) -> None:
    prof = make_profile(name, peak_rate=2.0, duration=0.7, seed=3)
    w = prof.omega(np.linspace(0, 0.7, 7001))
    assert abs(np.linalg.norm(w, axis=1).max() - 2.0) < 1e-3
    again = make_profile(name, peak_rate=2.0, duration=0.7, seed=3)
    np.testing.assert_array_equal(again.omega([0.1, 0.3]), prof.omega([0.1, 0.3]))


# ====================================================================== simulator
def test_result_shapes_rates_and_kinds(small_result) -> None:
    r = small_result
    ev = r.events
    assert len(ev) > 1000 and ev.is_sorted()
    ev.validate(SMALL.width, SMALL.height)
    assert np.all(ev.t % 1000 == 0)
    assert ev.t[0] >= r.start_ns and ev.t[-1] < r.start_ns + 40_000_000
    assert r.kind.shape == (len(ev),) and set(np.unique(r.kind)) <= {KIND_SIGNAL, KIND_NOISE,
                                                                     KIND_HOT}
    assert r.stats["n_signal"] + r.stats["n_noise"] + r.stats["n_hot"] == len(ev)
    # 1 kHz IMU and 200 Hz ground truth from the start, inclusive of the end
    assert r.imu_t.shape == (41,) and np.all(np.diff(r.imu_t) == 1_000_000)
    assert r.gt_t.shape == (9,) and np.all(np.diff(r.gt_t) == 5_000_000)
    assert r.imu_t[0] == r.gt_t[0] == r.start_ns
    np.testing.assert_allclose(r.gt_omega, r.omega_at(r.gt_t))
    err = r.imu_gyro - r.omega_at(r.imu_t) - r.gyro_bias
    assert np.abs(err).max() < 6 * r.config.gyro_noise
    np.testing.assert_allclose(np.linalg.norm(r.imu_accel, axis=1), 9.80665, atol=0.2)
    np.testing.assert_allclose(r.gt_orientation[0], np.eye(3))


def test_contrast_threshold_bookkeeping() -> None:
    """Without refractory period or noise, each pixel's events add up to its log-intensity
    change: |L(T) - L(0) - C (n_on - n_off)| < C."""
    from cm_bnb_ros.sim.scene import make_texture

    tex = make_texture("dense", width=1024)
    c = 0.25
    r = simulate(quiet(texture=tex, threshold_pos=c, threshold_neg=c, threshold_noise=0.0,
                       refractory_us=0.0, noise_rate=0.0, hot_pixels=0, profile="fast",
                       peak_rate_deg=200.0))
    assert np.all(r.kind == KIND_SIGNAL)
    bear = SMALL.bearing_table.reshape(-1, 3)
    rot_end = orientations_at(r.profile, [r.duration_s])[0]
    l0 = tex.sample(bear)
    l1 = tex.sample(bear @ rot_end.T)
    ev = r.events
    net = np.zeros(SMALL.n_pixels)
    np.add.at(net, ev.y.astype(np.int64) * SMALL.width + ev.x, np.where(ev.p == 1, 1.0, -1.0))
    resid = l1 - l0 - c * net
    assert np.abs(resid).max() < c + 1e-6
    assert np.count_nonzero(net) > 0.3 * SMALL.n_pixels


def test_events_lie_on_their_levels() -> None:
    """At each event's time the pixel sees (by the ground-truth orientation) the log
    intensity of its threshold crossing, L(0) + C (n_on - n_off so far), up to the
    linear interpolation in time and the 1 us rounding."""
    from cm_bnb_ros.sim.scene import make_texture

    tex = make_texture("dense", width=1024)
    c = 0.2
    r = simulate(quiet(texture=tex, threshold_pos=c, threshold_neg=c, threshold_noise=0.0,
                       refractory_us=0.0, noise_rate=0.0, hot_pixels=0, profile="slow",
                       peak_rate_deg=150.0, duration=0.02))
    ev = r.events
    bear = SMALL.bearing_table.reshape(-1, 3)
    pix = ev.y.astype(np.int64) * SMALL.width + ev.x
    level = np.empty(len(ev))
    run = tex.sample(bear)
    for i in range(len(ev)):  # the reference level each event reaches
        run[pix[i]] += c if ev.p[i] == 1 else -c
        level[i] = run[pix[i]]
    t_s = (ev.t - r.start_ns) * 1e-9 + 0.5e-6
    uniq, inv = np.unique(t_s, return_inverse=True)
    rot = orientations_at(r.profile, uniq)[inv]
    seen = tex.sample(np.einsum("nij,nj->ni", rot, bear[pix]))
    resid = np.abs(seen - level) / c
    assert len(ev) > 500
    assert np.median(resid) < 0.02 and np.percentile(resid, 99) < 0.25 and resid.max() < 0.6


def test_refractory_period_noise_and_hot_pixels() -> None:
    r = simulate(quiet(refractory_us=500.0, noise_rate=50.0, hot_pixels=2,
                       hot_pixel_rate=2000.0, profile="fast", peak_rate_deg=300.0))
    ev, kind = r.events, r.kind
    sig = kind == KIND_SIGNAL
    pix = ev.y.astype(np.int64) * SMALL.width + ev.x
    order = np.lexsort((ev.t[sig], pix[sig]))
    ps, ts = pix[sig][order], ev.t[sig][order]
    same = ps[1:] == ps[:-1]
    assert np.all(np.diff(ts)[same] >= 500_000 - 1000)  # refractory (1 us rounding)
    n_noise = int(np.count_nonzero(kind == KIND_NOISE))
    expect = 50.0 * SMALL.n_pixels * 0.04
    assert abs(n_noise - expect) < 5 * math.sqrt(expect)
    hot = np.unique(pix[kind == KIND_HOT])
    assert hot.size == 2
    assert abs(int(np.count_nonzero(kind == KIND_HOT)) - 2 * 2000 * 0.04) < 5 * math.sqrt(160)


def test_deterministic_given_the_seed() -> None:
    cfg = quiet(profile="steps", texture="sparse", duration=0.03)
    a = simulate(cfg)
    b = simulate(cfg, threads=1)
    assert a.events.equals(b.events)
    np.testing.assert_array_equal(a.kind, b.kind)
    np.testing.assert_array_equal(a.imu_gyro, b.imu_gyro)
    np.testing.assert_array_equal(a.gt_omega, b.gt_omega)
    c = simulate(cfg, seed=8)
    assert not c.events.equals(a.events)


def _flow_x(ev: Events, t0: int, dt: int, width: int, height: int) -> int:
    """Horizontal shift (pixels) that best aligns the event-count image of [t0, t0+dt)
    with that of [t0+dt, t0+2dt): the scene's image motion over dt."""
    def img(a: int) -> np.ndarray:
        m = (ev.t >= a) & (ev.t < a + dt)
        out = np.zeros((height, width))
        np.add.at(out, (ev.y[m].astype(np.int64), ev.x[m].astype(np.int64)), 1.0)
        return out - out.mean()

    first, second = img(t0), img(t0 + dt)
    best, arg = -np.inf, 0
    for s in range(-8, 9):
        a = first[:, 10:-10]
        b = second[:, 10 + s:second.shape[1] - 10 + s]
        score = float((a * b).sum())
        if score > best:
            best, arg = score, s
    return arg


@pytest.mark.parametrize("profile, axis", [("pan", 1), ("tilt", 0), ("roll", 2)])
def test_sign_convention_recovered_by_the_solver(profile: str, axis: int) -> None:
    """+omega about y pans right: the scene moves toward -x; a local CM solver on a 10 ms
    window recovers omega with the right sign, close to the ground truth."""
    from cm_bnb_ros.core.local import solve_local
    from cm_bnb_ros.core.model.problem import Problem

    cam = davis240c_like(120, 90)
    r = simulate(quiet(camera=cam, profile=profile, peak_rate_deg=100.0, duration=0.04,
                       texture="dense"))
    ev = r.events
    t0 = r.start_ns + 20_000_000
    m = (ev.t >= t0) & (ev.t < t0 + 10_000_000)
    w = ev[m]
    prob = Problem.from_events((w.t - t0) * 1e-9, w.x, w.y, cam)
    est = solve_local(prob, method="gd", r_max=None, max_iterations=60, time_limit=math.inf,
                      xtol=1e-6).omega
    gt = r.omega_at([t0 + 5_000_000])[0]
    assert gt[axis] > 1.7
    assert est[axis] > 0 and abs(est[axis] - gt[axis]) < 0.15 * gt[axis]
    # rolls move few pixels in 10 ms: contrast maximisation confuses a little of them with
    # a pan (the simulated events themselves are exact: see test_events_lie_on_their_levels)
    assert np.linalg.norm(est - gt) < (0.4 if profile == "roll" else 0.15) * gt[axis]
    if profile == "pan":  # model-free: the events' image moves toward -x
        assert _flow_x(ev, r.start_ns + 10_000_000, 10_000_000, cam.width, cam.height) < 0
    if profile == "tilt":  # +omega about x tilts the camera up: the scene moves toward +y
        tr = Events(ev.y, ev.x, ev.t, ev.p)  # transpose: y flow as x flow
        assert _flow_x(tr, r.start_ns + 10_000_000, 10_000_000, cam.height, cam.width) > 0


def test_bad_configuration_raises_config_error() -> None:
    bad = [dict(duration=0), dict(duration=-1.0), dict(duration=float("nan")),
           dict(profile="wobble"), dict(peak_rate_deg=-1.0), dict(threshold_pos=0.0),
           dict(threshold_noise=-0.1), dict(refractory_us=-1.0), dict(noise_rate=-2.0),
           dict(hot_pixels=-1), dict(hot_pixels=10**9), dict(seed=-1), dict(seed=1.5),
           dict(start_ns=1500), dict(max_step_px=0.0), dict(min_step_us=0),
           dict(max_step_us=1, min_step_us=2), dict(texture=""), dict(camera="DAVIS")]
    for kw in bad:
        with pytest.raises(ConfigError):
            SimConfig(**kw)
    with pytest.raises(ConfigError, match="unknown simulation parameter"):
        simulate(quiet(), speed=3)
    with pytest.raises(InputError, match="does not exist"):
        simulate(quiet(texture="/no/such/image.png"))
    with pytest.raises(ConfigError):
        davis240c_like(0, 10)


# ====================================================================== bag writer
@pytest.mark.parametrize("encoding", ["evt3", "dvs", "both"])
def test_bag_round_trip_gives_the_simulated_events(tmp_path: Path, small_result,
                                                   encoding: str) -> None:
    r = small_result
    out = tmp_path / f"sim_{encoding}.mcap"
    summary = write_bag(r, out, encoding=encoding)
    assert out.is_file() and summary.size_bytes == out.stat().st_size
    topics = [EVT3_TOPIC] * (encoding != "dvs") + [DVS_TOPIC] * (encoding != "evt3")
    for topic in topics:
        ev, rep = read_events(out, topic, skip_bad=False)
        assert ev.equals(r.events)
        assert (rep.width, rep.height) == (SMALL.width, SMALL.height)
        assert rep.n_lost == 0 and rep.n_dropped == 0
    with open_bag(out) as bag:
        names = set(bag.topics)
        assert {"/imu", "/ground_truth/twist", "/camera_info", "/sim/info"} <= names
        assert (EVT3_TOPIC in names) == (encoding != "dvs")
        assert (DVS_TOPIC in names) == (encoding != "evt3")


def test_bag_topics_stamps_and_contents(tmp_path: Path, small_result) -> None:
    r = small_result
    out = tmp_path / "sim.mcap"
    write_bag(r, out, encoding="evt3")
    by_topic: dict[str, list] = {}
    for m in iter_messages(out):
        by_topic.setdefault(m.topic, []).append(m)
    stamp = lambda msg: msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec  # noqa: E731
    for topic, msgs in by_topic.items():
        if topic != "/sim/info":
            assert all(stamp(m.message) == m.timestamp_ns for m in msgs), topic
            assert all(m.message.header.frame_id == "camera_optical_frame" for m in msgs)
    imu = by_topic["/imu"]
    assert len(imu) == 41 and np.all(np.diff([m.timestamp_ns for m in imu]) == 1_000_000)
    gyro = np.array([[m.message.angular_velocity.x, m.message.angular_velocity.y,
                      m.message.angular_velocity.z] for m in imu])
    np.testing.assert_array_equal(gyro, r.imu_gyro)
    tw = by_topic["/ground_truth/twist"]
    assert len(tw) == 9 and np.all(np.diff([m.timestamp_ns for m in tw]) == 5_000_000)
    ang = np.array([[m.message.twist.angular.x, m.message.twist.angular.y,
                     m.message.twist.angular.z] for m in tw])
    np.testing.assert_array_equal(ang, r.gt_omega)
    ci = by_topic["/camera_info"]
    assert len(ci) == 1 and ci[0].timestamp_ns == r.start_ns
    info = ci[0].message
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (64, 48)
    np.testing.assert_allclose(info.d, SMALL.dist)
    np.testing.assert_allclose(np.reshape(info.k, (3, 3)), SMALL.K)
    np.testing.assert_allclose(np.reshape(info.p, (3, 4))[:, :3], SMALL.K)
    pk = by_topic[EVT3_TOPIC]
    assert [m.message.seq for m in pk] == list(range(len(pk)))
    assert all(m.message.time_base == 0 and m.message.encoding == "evt3" for m in pk)
    first = [int(r.events.t[np.searchsorted(r.events.t, m.timestamp_ns)]) for m in pk]
    assert first == [m.timestamp_ns for m in pk]  # stamp = the packet's first event
    assert np.all(np.diff([m.timestamp_ns for m in pk]) <= 8_000_000)  # ~4 ms packets
    doc = json.loads(by_topic["/sim/info"][0].message.data)
    assert doc["config"]["seed"] == 7 and doc["gyro_bias"] == r.gyro_bias.tolist()


def test_rosbag2_folder_output_and_overwrite(tmp_path: Path, small_result) -> None:
    out = tmp_path / "folder_bag"
    write_bag(small_result, out, encoding="dvs", compress=False)
    assert (out / "metadata.yaml").is_file() and (out / "folder_bag.mcap").is_file()
    ev, _ = read_events(out, DVS_TOPIC)
    assert ev.equals(small_result.events)
    with pytest.raises(ConfigError, match="exists"):
        write_bag(small_result, out)
    write_bag(small_result, out, overwrite=True)
    assert read_events(out, EVT3_TOPIC)[0].equals(small_result.events)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left


# ============================================================================== CLI
def test_cli_simulate_writes_a_bag_and_prints_one_line(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli.mcap"
    rc = main(["simulate", str(out), "--duration", "0.02", "--profile", "pan",
               "--peak-rate", "90", "--texture", "sparse", "--encoding", "both",
               "--seed", "4", "--width", "48", "--height", "36", "--threshold", "0.25,0.3",
               "--refractory-us", "50", "--noise-rate", "1", "--hot-pixels", "1"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    lines = captured.out.strip().splitlines()
    assert len(lines) == 1 and "events in 0.020 s" in lines[0] and "Mev/s" in lines[0]
    ev, rep = read_events(out, EVT3_TOPIC)
    assert (rep.width, rep.height) == (48, 36) and len(ev) > 0
    assert read_events(out, DVS_TOPIC)[0].equals(ev)
    doc = json.loads(next(iter_messages(out, ["/sim/info"])).message.data)
    assert doc["config"]["threshold_neg"] == 0.3 and doc["config"]["hot_pixels"] == 1
    # --json, same seed -> same events
    out2 = tmp_path / "cli2.mcap"
    rc = main(["simulate", str(out2), "--duration", "0.02", "--profile", "pan",
               "--peak-rate", "90", "--texture", "sparse", "--seed", "4", "--width", "48",
               "--height", "36", "--threshold", "0.25,0.3", "--refractory-us", "50",
               "--noise-rate", "1", "--hot-pixels", "1", "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["events"] == len(ev) and s["path"] == str(out2)
    assert read_events(out2, EVT3_TOPIC)[0].equals(ev)


@pytest.mark.parametrize("args, needle", [
    (["--duration", "0"], "duration"),
    (["--duration", "abc"], "--duration"),
    (["--peak-rate", "-5"], "peak rate"),
    (["--texture", "nope"], "--texture"),
    (["--threshold", "0,1"], "--threshold"),
    (["--threshold", "a"], "--threshold"),
    (["--width", "5000"], "width"),
    (["--hot-pixels", "-1"], "hot_pixels"),
    (["--refractory-us", "nan"], "refractory"),
    (["--profile", "wobble"], "--profile"),
    (["--encoding", "evt2"], "--encoding"),
    (["--packet-ms", "0"], "--packet-ms"),
    (["--seed", "-3"], "seed"),
])
def test_cli_simulate_bad_parameters_exit_2(tmp_path: Path, capsys, args, needle) -> None:
    out = tmp_path / "bad.mcap"
    rc = main(["simulate", str(out), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and needle in err and "error" in err
    assert not out.exists()


def test_cli_simulate_refuses_to_overwrite(tmp_path: Path, capsys) -> None:
    out = tmp_path / "exists.mcap"
    out.write_bytes(b"x")
    assert main(["simulate", str(out), "--duration", "0.01"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert main(["simulate", str(tmp_path / "no" / "dir.mcap"), "--duration", "0.01"]) == 2


# ==================================================================== bundled bags
BUNDLED = sorted((REPO_ROOT / "bags").glob("sim_*.mcap"))


@pytest.mark.skipif(not BUNDLED, reason="no bundled simulated bags")
@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.name)
def test_bundled_simulated_bags(path: Path) -> None:
    assert path.stat().st_size < 8_000_000
    doc = json.loads(next(iter_messages(path, ["/sim/info"])).message.data)
    for topic in doc["topics"].values():
        if topic in (EVT3_TOPIC, DVS_TOPIC):
            ev, rep = read_events(path, topic, skip_bad=False)
            assert len(ev) == doc["stats"]["n_events"] and ev.is_sorted()
            assert (rep.width, rep.height) == (240, 180)
    with open_bag(path) as bag:
        dur = doc["config"]["duration"]
        assert bag.topics["/imu"].count == int(round(dur * 1000)) + 1
        assert bag.topics["/ground_truth/twist"].count == int(round(dur * 200)) + 1
