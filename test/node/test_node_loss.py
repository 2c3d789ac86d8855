"""Loss over real DDS (loopback, separate processes; issue 23): a replayed stream with
``EventPacket.seq`` gaps. The node flags every window that lost events: one that lost
more than ``max_loss`` (0.1) of its span is not published (status ``incomplete`` in its
certificate, WARN), one that lost less is published with its loss in its certificate;
/diagnostics counts both and the packets lost. The helpers are test_node_e2e.py's.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("event_camera_msgs.msg")

from cm_bnb_ros.io.bags import open_bag  # noqa: E402
from cm_bnb_ros.pipeline.windows import WindowCutter  # noqa: E402
from test_node_e2e import (WINDOW_S, packets_of, run_pipeline, synth_stream,  # noqa: E402
                           write_bag)

CERT_TOPIC = "/rotation_estimator/certificate"
PACKET_S = 0.0005  # 0.5 ms packets: one lost is ~5 % of a 10 ms window, three ~15 %

pytestmark = pytest.mark.timeout(180)


def _certificates(bag):
    out = []
    with open_bag(bag) as b:
        for m in b.messages([CERT_TOPIC]):
            out.append((m.message, {kv.key: kv.value for kv in m.message.values}))
    return out


def test_seq_gaps_flag_the_windows_that_lost_events(tmp_path):
    from ros_procs import ros_env

    env = ros_env()
    ev = synth_stream(7, 400, seed=23)
    pk = packets_of(ev, PACKET_S)
    t0 = int(ev.t[0])

    def middle(window: int, k: int = 0) -> int:  # the packet k after window's middle
        return (window * 10 + 5) * 2 + k  # 20 packets per window

    light = {middle(2)}                              # one packet: ~5 % of window 2
    heavy = {middle(4, k) for k in range(3)}         # three: ~15 % of window 4
    bag = tmp_path / "gaps.mcap"
    write_bag(bag, pk, skip=light | heavy)
    # the windows the node cuts (the last never completes)
    cutter = WindowCutter(WINDOW_S)
    windows = [w for i, p in enumerate(pk) if i not in light | heavy
               for w in cutter.push(p, "cam_optical")]
    assert len(windows) == 6 and windows[0].start_ns == t0
    by_start = {(w.start_ns - t0) // 10_000_000: w for w in windows}
    rc, log, twists, diag = run_pipeline(tmp_path, env, bag, rate=0.25,
                                         extra_topics=(CERT_TOPIC,))
    assert rc == 0, log
    stamps = [t[0] for t in twists]
    want = [w.stamp_ns for k, w in sorted(by_start.items()) if k != 4]
    assert stamps == want, log  # every window but the incomplete one, in order
    assert "window 4 incomplete (1 so far): lost 3 packet(s) over" in log, log
    assert "more than max_loss 0.1 of it): not solved, not published" in log
    assert diag["packets_lost"] == "4" and diag["windows_incomplete"] == "1", diag
    assert diag["windows_published_with_loss"] == "1" and diag["windows_failed"] == "0", diag
    certs = _certificates(tmp_path / "out.mcap")
    assert len(certs) == 6 and diag["certificates_published"] == "6", diag
    by = {int(v["index"]): (msg, v) for msg, v in certs}
    msg, v = by[by_start[4].index]
    assert msg.message == "incomplete" and msg.level == 1 and v["lost"] == "true"
    assert v["lost_packets"] == "3" and 0.15 <= float(v["lost_fraction"]) < 0.2, v
    assert v["omega_x"] == "nan"  # no estimate
    msg, v = by[by_start[2].index]
    assert msg.message == "converged" and msg.level == 1, v  # flagged: WARN
    assert v["lost"] == "true" and v["lost_packets"] == "1", v
    assert 0.05 <= float(v["lost_fraction"]) < 0.1 and int(v["lost_ns"]) > 500_000, v
    for k in (0, 1, 3, 5):
        msg, v = by[by_start[k].index]
        assert v["lost"] == "false" and v["lost_packets"] == "0" and msg.level == 0, v
    assert all(np.all(np.isfinite(t[2])) for t in twists)
    # cm-bnb evaluate on the recording: the incomplete window (its certificate, no twist)
    # is left out as such, and every ground-truth window is accounted for
    import json

    from cm_bnb_ros.tools.cli import run_captured

    gt = tmp_path / "gt.txt"  # the synthetic truth: the stream's centre rate, all along
    t = np.arange(t0 - 5_000_000, t0 + 80_000_000, 1_000_000) / 1e9
    gt.write_text("".join(f"{x:.9f} 2.0 -3.0 1.5\n" for x in t))
    rc, out, err = run_captured(["evaluate", tmp_path / "out.mcap", "--ground-truth", gt,
                                 "--gt-type", "omega-txt", "--json"])
    assert rc == 0, err
    (row,) = json.loads(out)["methods"]
    assert row["n"] == 5 and row["left_out"]["incomplete"] == 1, row
    assert row["ground_truth_windows"] == {"windows": 6, "estimated": 5, "incomplete": 1,
                                           "skipped": 0, "error": 0, "missing": 0}, row
