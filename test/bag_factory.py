"""Small synthetic recordings for the estimate / evaluate / render tests (not a test module).

:func:`make_bag` writes a rosbag2 MCAP folder with

* ``/events``       event_camera_msgs/EventPacket, evt3 (2 ms packets, encoders.encode_evt3),
* ``/camera_info``  sensor_msgs/CameraInfo (plumb_bob, no distortion),
* ``/gt/twist``     geometry_msgs/TwistStamped: the true omega (piecewise constant per window),
* ``/imu``          sensor_msgs/Imu with the same angular velocity,

of ``len(omegas)`` windows of ``WINDOW_S`` seconds, window ``k`` seen by a camera turning
at ``omegas[k]`` over its own scene of ``N_POINTS`` points (:func:`point_events`).

Why points and not :func:`cm_bnb_ros.core.model.synthetic.synthetic_events`: its scenes are
points spread uniformly along segments, so the flow along each segment is unobservable
(the aperture problem) and, with a few hundred events, the discrete contrast's global
maximum lies 40-80 deg/s away from the true omega (measured on 64x48 windows). Point
scenes pile each point's events into one pixel at the true omega, so BnB's optimum is
within the pixel quantisation (a few deg/s here) of it. Same convention as
``synthetic_events``: an event of scene direction ``b0`` at time ``t`` is seen along
``exp(-[omega t]x) b0``, projected and rounded to the nearest pixel.
Window 0's first event is exactly at the bag's start, so ``cm-bnb estimate --window
WINDOW_S`` cuts exactly these windows. ``few_events_window`` makes that window hold only
5 events (a window estimate must skip); ``bad_packet`` adds one undecodable packet.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cm_bnb_ros.core.model.camera import CameraModel
from cm_bnb_ros.core.model.warp import rotate_bearings
from cm_bnb_ros.io.encoders import Evt3EncoderState, encode_evt3
from cm_bnb_ros.io.events import Events

W, H, FX, FY, CX, CY = 64, 48, 80.0, 80.0, 31.5, 23.5
CAMERA = CameraModel(FX, FY, CX, CY, W, H)
CAM_ARGS = ["--fx", str(FX), "--fy", str(FY), "--cx", str(CX), "--cy", str(CY),
            "--width", str(W), "--height", str(H)]
WINDOW_S = 0.1
START_NS = 2_000_000_000
OMEGAS = np.array([[0.9, -1.6, 0.8], [1.5, 0.7, -0.6], [-1.1, 0.5, 1.4], [0.4, -1.3, -1.0]])
N_EVENTS = 300
N_POINTS = 12
PACKET_NS = 2_000_000
FRAME = "syn_optical"


@dataclass
class SynBag:
    path: Path
    omegas: np.ndarray
    window_s: float = WINDOW_S
    start_ns: int = START_NS
    n_windows: int = 0
    skipped: list[int] = field(default_factory=list)


def point_events(omega, n: int, duration: float, *, n_points: int = N_POINTS, seed: int = 0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``n`` events ``(t, x, y, p)`` of ``n_points`` static scene points seen by a camera
    turning at ``omega`` (rad/s) over ``duration`` seconds; t sorted, x/y int64 pixels."""
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(0.12 * W, 0.88 * W, n_points), rng.uniform(0.12 * H, 0.88 * H, n_points)]
    w = np.asarray(omega, np.float64)
    ts, xs, ys = [], [], []
    have = 0
    while have < n:
        m = 2 * (n - have) + 16
        k = rng.integers(0, n_points, m)
        t = rng.uniform(0.0, duration, m)
        b0 = np.c_[(pts[k, 0] - CX) / FX, (pts[k, 1] - CY) / FY, np.ones(m)]
        b0 /= np.linalg.norm(b0, axis=1, keepdims=True)
        bt = rotate_bearings(b0, t, -w)
        u = CAMERA.project(bt)
        xi, yi = np.floor(u[:, 0] + 0.5), np.floor(u[:, 1] + 0.5)
        ok = (bt[:, 2] > 0) & (xi >= 0) & (xi <= W - 1) & (yi >= 0) & (yi <= H - 1)
        ts.append(t[ok])
        xs.append(xi[ok])
        ys.append(yi[ok])
        have += int(ok.sum())
    t = np.concatenate(ts)[:n]
    x = np.concatenate(xs)[:n].astype(np.int64)
    y = np.concatenate(ys)[:n].astype(np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], x[order], y[order], rng.integers(0, 2, n).astype(np.int8)


def window_events(omegas: np.ndarray, *, n_events: int = N_EVENTS, few_events_window: int | None = None,
                  start_ns: int = START_NS, window_s: float = WINDOW_S) -> Events:
    """The events of every window, whole microseconds, window 0 starting at ``start_ns``."""
    d_us = int(round(window_s * 1e6))
    parts = []
    for k, w in enumerate(omegas):
        n = 5 if k == few_events_window else n_events
        t, x, y, p = point_events(w, n, window_s, seed=10 + k)
        t_us = np.minimum(np.floor(t * 1e6).astype(np.int64), d_us - 1)
        if k == 0:
            t_us[0] = 0
        order = np.argsort(t_us, kind="stable")
        t_ns = start_ns + (k * d_us + t_us[order]) * 1000
        parts.append(Events.from_arrays(x[order], y[order], t_ns, p[order]))
    return Events.concatenate(parts)


def _store():
    from rosbags.typesys import Stores, get_typestore

    from cm_bnb_ros.io.msgs import register_event_types

    ts = get_typestore(Stores.ROS2_JAZZY)
    register_event_types(ts)
    return ts


def _header(T, t_ns: int, frame: str = FRAME):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=int(t_ns // 10**9), nanosec=int(t_ns % 10**9)),
        frame_id=frame)


def make_bag(path: Path, omegas: np.ndarray = OMEGAS, *, camera_info: bool = True,
             events: bool = True, few_events_window: int | None = None, bad_packet: bool = False,
             n_events: int = N_EVENTS) -> SynBag:
    """Write the recording (see the module docstring) as a rosbag2 folder ``path``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = _store()
    T = ts.types
    ev = window_events(omegas, n_events=n_events, few_events_window=few_events_window)
    d_ns = int(round(WINDOW_S * 1e9))
    msgs: list[tuple[int, str, bytes]] = []
    if events:
        k = (ev.t - START_NS) // PACKET_NS
        cuts = np.flatnonzero(np.diff(k)) + 1
        edges = np.concatenate([[0], cuts, [len(ev)]])
        state = Evt3EncoderState()
        for seq, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
            part = ev[int(a):int(b)]
            data = encode_evt3(part, state=state)
            t0 = int(part.t[0])
            msg = T["event_camera_msgs/msg/EventPacket"](
                header=_header(T, t0), height=H, width=W, seq=seq, time_base=0, encoding="evt3",
                is_bigendian=False, events=np.frombuffer(data, np.uint8))
            msgs.append((t0, "/events", bytes(ts.serialize_cdr(msg, "event_camera_msgs/msg/EventPacket"))))
            if bad_packet and seq == 3:
                junk = T["event_camera_msgs/msg/EventPacket"](
                    header=_header(T, t0 + 1), height=H, width=W, seq=10_000, time_base=0,
                    encoding="no_such_encoding", is_bigendian=False,
                    events=np.zeros(6, np.uint8))
                msgs.append((t0 + 1, "/events",
                             bytes(ts.serialize_cdr(junk, "event_camera_msgs/msg/EventPacket"))))
    # ground truth: omega_k on [start_k, start_k + d), 1 kHz, plus 20 ms beyond the end
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    gt_t, gt_w = [], []
    for kk, w in enumerate(omegas):
        s = START_NS + kk * d_ns
        for t in list(range(s, s + d_ns, 1_000_000)) + [s + d_ns - 1000]:
            gt_t.append(t)
            gt_w.append(w)
    last = START_NS + len(omegas) * d_ns
    for t in range(last, last + 20_000_001, 1_000_000):
        gt_t.append(t)
        gt_w.append(omegas[-1])
    for t, w in zip(gt_t, gt_w):
        vec = T["geometry_msgs/msg/Vector3"](x=float(w[0]), y=float(w[1]), z=float(w[2]))
        tw = T["geometry_msgs/msg/TwistStamped"](
            header=_header(T, t), twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=vec))
        msgs.append((t, "/gt/twist", bytes(ts.serialize_cdr(tw, "geometry_msgs/msg/TwistStamped"))))
        imu = T["sensor_msgs/msg/Imu"](
            header=_header(T, t), orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9), angular_velocity=vec,
            angular_velocity_covariance=np.zeros(9), linear_acceleration=zero,
            linear_acceleration_covariance=np.zeros(9))
        msgs.append((t, "/imu", bytes(ts.serialize_cdr(imu, "sensor_msgs/msg/Imu"))))
    if camera_info:
        p = np.zeros((3, 4))
        p[:, :3] = CAMERA.K
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                    do_rectify=False)
        ci = T["sensor_msgs/msg/CameraInfo"](
            header=_header(T, START_NS), height=H, width=W, distortion_model="plumb_bob",
            d=np.zeros(5), k=CAMERA.K.ravel(), r=np.eye(3).ravel(), p=p.ravel(), binning_x=0,
            binning_y=0, roi=roi)
        msgs.append((START_NS - 1, "/camera_info", bytes(ts.serialize_cdr(ci, "sensor_msgs/msg/CameraInfo"))))
    types = {"/events": "event_camera_msgs/msg/EventPacket", "/gt/twist": "geometry_msgs/msg/TwistStamped",
             "/imu": "sensor_msgs/msg/Imu", "/camera_info": "sensor_msgs/msg/CameraInfo"}
    msgs.sort(key=lambda m: m[0])
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        conns = {}
        for topic, typ in types.items():
            if topic == "/camera_info" and not camera_info:
                continue
            conns[topic] = writer.add_connection(topic, typ, typestore=ts)
        for t, topic, data in msgs:
            writer.write(conns[topic], t, data)
    finally:
        writer.close()
    return SynBag(path=path, omegas=np.asarray(omegas, np.float64), n_windows=len(omegas),
                  skipped=[] if few_events_window is None else [few_events_window])


def write_ecd(folder: Path, omegas: np.ndarray = OMEGAS) -> Path:
    """The same events as an Event Camera Dataset folder (events.txt, calib.txt,
    gt_omega.txt with lines 't wx wy wz')."""
    folder.mkdir(parents=True, exist_ok=True)
    ev = window_events(omegas)
    with open(folder / "events.txt", "w") as f:
        for t, x, y, p in zip(ev.t, ev.x, ev.y, ev.p):
            f.write(f"{t // 10**9}.{t % 10**9:09d} {x} {y} {p}\n")
    (folder / "calib.txt").write_text(f"{FX} {FY} {CX} {CY} 0 0 0 0 0\n{W} {H}\n")
    d_ns = int(round(WINDOW_S * 1e9))
    with open(folder / "gt_omega.txt", "w") as f:
        f.write("# t wx wy wz\n")
        for k, w in enumerate(omegas):
            s = START_NS + k * d_ns
            for t in (s, s + d_ns - 1000):
                f.write(f"{t // 10**9}.{t % 10**9:09d} {float(w[0])!r} {float(w[1])!r} {float(w[2])!r}\n")
    return folder
