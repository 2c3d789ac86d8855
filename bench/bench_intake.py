#!/usr/bin/env python3
"""The node's intake per Mev: CDR parse, decode, cut and cap a bag's EventPacket stream.

What the node's main thread does with every message of the events topic
(``node/intake.py``: ``PacketDecoder.decode_event_packet_cdr``, then
``WindowCutter.push``), timed stage by stage on the serialised messages of a bundled bag,
read into memory first (the bag's reading is not timed: the node receives the bytes):

* ``cdr``: :func:`~cm_bnb_ros.io.stream.read_event_packet_cdr` of each message (the
  fields and a view of the payload);
* ``decode``: :meth:`~cm_bnb_ros.io.stream.PacketDecoder.decode` of the packet (the
  evt3 kernel, the stream's checks and bookkeeping);
* ``cut+cap``: ``WindowCutter.push`` of the decoded packet into the node's cutter (the
  shipped YAML's ``window_s``, ``max_events``, ``seed``): cutting, and each emitted
  window's random subset and its gather;
* ``cut``: the same packets pushed into a cutter without the cap (another pass): the
  windows concatenated whole. (``cut+cap`` can be the cheaper: the cap gathers 3000
  events where the plain cut concatenates them all.)

Every message is parsed, decoded and pushed before the next, as the node does (the
packets' memory is freed as their windows are emitted: decoding every packet first and
keeping them all would add the first touch of ~13 MB of fresh pages per Mev, ~5 ms/Mev
here, that the node does not pay). Each call is timed (``perf_counter`` and
``process_time``, summed per stage). The pass runs ``--repeats`` times (fresh decoder and
cutter each time); given is the minimum (the machine is shared: the least disturbed
pass) and the median, in seconds per million events decoded (s/Mev; the bag's rate in
Mev/s times that is the fraction of a core the stage takes in real time), and the
minimum CPU time.

Usage::

    .venv/bin/python bench/bench_intake.py [--bags bags/sim_fast_dense.mcap ...]
        [--repeats 7] [--out bench/results/intake]

Writes ``OUT.md`` and ``OUT.json``.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from _harness import machine, machine_line, parser, use_this_tree, write_report  # noqa: E402

REPO = use_this_tree()
STAGES = ("cdr", "decode", "cut+cap", "cut")


def load(bag: str, config: str) -> tuple[list[bytes], dict, float]:
    """The serialised messages of ``bag``'s events topic, the YAML's intake settings
    (``window_s``, ``max_events``, ``seed``, ``events_topic``) and the bag's span, s."""
    import yaml

    from cm_bnb_ros.io.bags.reading import open_bag

    values = yaml.safe_load(Path(config).read_text())["rotation_estimator"]["ros__parameters"]
    from cm_bnb_ros.node.params import config_from_values

    cfg = config_from_values(values, cores=2)
    settings = {"window_s": cfg.window_s, "max_events": cfg.max_events or None, "seed": cfg.seed,
                "events_topic": cfg.events_topic}
    with open_bag(bag) as b:
        info = b.resolve_topic(cfg.events_topic)
        raws = [(bytes(r.data), r.timestamp_ns) for r in b.raw_messages([info.name])]
    span = (raws[-1][1] - raws[0][1]) / 1e9 if len(raws) > 1 else 0.0
    return [d for d, _ts in raws], settings, span


def stages(data: list[bytes], s: dict) -> dict[str, tuple[float, float]]:
    """One pass over the messages as the node takes them (each parsed, decoded and pushed
    into the cutter before the next; a window's packets are freed once it is emitted, as
    in the node), every call timed: ``{stage: (wall s, CPU s)}`` summed over the
    messages, ``cut+cap`` the push into the node's cutter; then ``cut``, the same packets
    (decoded again) pushed into a cutter without the cap, timed alike. ``_n``: events,
    windows."""
    from cm_bnb_ros.io.stream import PacketDecoder, read_event_packet_cdr
    from cm_bnb_ros.pipeline.windows import WindowCutter

    topic = s["events_topic"]
    clock, cpu = time.perf_counter, time.process_time
    out: dict[str, list[float]] = {k: [0.0, 0.0] for k in STAGES}
    n_ev = n_win = 0
    for cap, stage in ((s["max_events"], "cut+cap"), (None, "cut")):
        dec = PacketDecoder(topic, skip_bad=True, keep_triggers=False)
        cutter = WindowCutter(s["window_s"], max_events=cap, seed=s["seed"])
        for d in data:
            w0, c0 = clock(), cpu()
            packet = read_event_packet_cdr(d, topic)
            w1, c1 = clock(), cpu()
            ev = dec.decode(packet)
            w2, c2 = clock(), cpu()
            wins = cutter.push(ev, "")
            w3, c3 = clock(), cpu()
            out[stage][0] += w3 - w2
            out[stage][1] += c3 - c2
            if stage == "cut+cap":
                out["cdr"][0] += w1 - w0
                out["cdr"][1] += c1 - c0
                out["decode"][0] += w2 - w1
                out["decode"][1] += c2 - c1
                n_ev += len(ev)
                n_win += len(wins)
            del ev, wins
    res: dict = {k: (v[0], v[1]) for k, v in out.items()}
    res["_n"] = (n_ev, n_win, 0)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, "intake")
    ap.add_argument("--bags", nargs="+", default=[str(REPO / "bags" / f"sim_{k}.mcap")
                                                  for k in ("fast_dense", "slow_dense")])
    ap.add_argument("--config", default=str(REPO / "config" / "rotation_estimator.yaml"))
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--note", default="", help="a sentence added under the table (what changed)")
    a = ap.parse_args(argv)
    import cm_bnb_ros
    from cm_bnb_ros.io import decoders
    from cm_bnb_ros.node.intake import EventIntake

    print(f"package: {Path(cm_bnb_ros.__file__).parent}")
    decoders.warm_up()
    EventIntake.warm_up()
    m0 = machine()
    rows = []
    lines = ["| bag | Mev/s | events | stage | s/Mev min (median) | CPU s/Mev min | "
             "core fraction at 1x |", "|---|---|---|---|---|---|---|"]
    for bag in a.bags:
        data, s, span = load(bag, a.config)
        stages(data, s)  # warm: caches, the cutter's scratch
        runs = [stages(data, s) for _ in range(max(1, a.repeats))]
        n_ev, n_win, _ = runs[0]["_n"]
        mev = n_ev / 1e6
        rate = mev / span if span > 0 else float("nan")
        for st in STAGES:
            walls = [r[st][0] for r in runs]
            cpus = [r[st][1] for r in runs]
            row = {"bag": Path(bag).name, "stage": st, "events": n_ev, "windows": n_win,
                   "messages": len(data), "mev_per_s": rate,
                   "s_per_mev_min": min(walls) / mev, "s_per_mev_median": statistics.median(walls) / mev,
                   "cpu_s_per_mev_min": min(cpus) / mev}
            rows.append(row)
            lines.append(f"| {row['bag']} | {rate:.2f} | {n_ev:,} | {st} | "
                         f"{row['s_per_mev_min']:.4f} ({row['s_per_mev_median']:.4f}) | "
                         f"{row['cpu_s_per_mev_min']:.4f} | {row['s_per_mev_min'] * rate:.3f} |")
        cap = [r for r in rows if r["bag"] == Path(bag).name]
        by = {r["stage"]: r for r in cap}
        total = by["cdr"]["s_per_mev_min"] + by["decode"]["s_per_mev_min"] + by["cut+cap"]["s_per_mev_min"]
        lines.append(f"| {Path(bag).name} | {rate:.2f} | {n_ev:,} | cdr + decode + cut+cap | "
                     f"{total:.4f} | | {total * rate:.3f} |")
    m1 = machine()
    head = ["# The node's intake per Mev (bench/bench_intake.py)", "",
            machine_line(m0, then=f"load average {m0['load'][0]:.1f} at the start, "
                         f"{m1['load'][0]:.1f} at the end (the machine is shared: minimum of "
                         f"{a.repeats} passes)."), "",
            f"Settings of {Path(a.config).name}: window_s {s['window_s']}, max_events "
            f"{s['max_events']}, seed {s['seed']}; the total is the node's path (`cut` is "
            f"the uncapped cutter, for comparison).", ""]
    text = "\n".join(head + lines + ([""] + [a.note] if a.note else []))
    write_report(a.out, text, {"machine": m0, "machine_end": m1, "rows": rows})
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
