"""Tests of ``cm-bnb render`` (cm_bnb_ros.tools.render) on the synthetic recording of
:mod:`bag_factory` (64x48 camera, four 0.1 s windows with known omega)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from bag_factory import H, OMEGAS, W, WINDOW_S, make_bag, write_ecd

from cm_bnb_ros.tools.cli import run_captured
from cm_bnb_ros.tools.render import PAD_PX, TITLE_PX, default_scale, png_size

WIN = ["--window", str(WINDOW_S)]


def cli(*argv) -> tuple[int, str, str]:
    return run_captured(argv)


def render_json(*argv) -> dict:
    rc, out, err = cli("render", *argv, "--json")
    assert rc == 0, err
    return json.loads(out)


def read_png(path: Path) -> np.ndarray:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg

    return mpimg.imread(path)


def panels(img: np.ndarray, scale: int) -> tuple[np.ndarray, np.ndarray]:
    pw, ph = W * scale, H * scale
    top = TITLE_PX
    left = img[top + 2:top + ph - 2, PAD_PX + 2:PAD_PX + pw - 2, :3]
    x1 = 2 * PAD_PX + pw
    right = img[top + 2:top + ph - 2, x1 + 2:x1 + pw - 2, :3]
    return left, right


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return make_bag(tmp_path_factory.mktemp("render") / "syn_bag")


def test_png_of_the_expected_size_with_different_panels(bag, tmp_path):
    out = tmp_path / "w1.png"
    w = ",".join(repr(float(v)) for v in OMEGAS[1])
    s = render_json(bag.path, *WIN, "--window-index", "1", "--omega", w, "--out", out)
    scale = default_scale(W)
    assert scale == 5 and tuple(s["size"]) == png_size(W, H, scale) == (670, 300)
    img = read_png(out)
    assert img.shape[:2] == (300, 670)
    left, right = panels(img, scale)
    assert left.shape == right.shape
    assert np.abs(left - right).mean() > 1e-3  # the panels differ
    # the compensated window is much sharper: fewer dark pixels, higher contrast
    assert (right < 0.5).sum() < (left < 0.9).sum()
    assert s["contrast"] > 3 * s["contrast_zero"]
    assert s["window"] == "window 1 of 4" and s["n_events"] == 300


def test_render_with_a_method_and_by_start_time(bag, tmp_path):
    out = tmp_path / "gd.png"
    s = render_json(bag.path, *WIN, "--start", "0.1", "--method", "gd", "--scale", "2",
                    "--out", out)
    assert tuple(s["size"]) == png_size(W, H, 2) == (2 * W * 2 + 3 * PAD_PX, H * 2 + TITLE_PX + PAD_PX)
    assert read_png(out).shape[:2] == (H * 2 + TITLE_PX + PAD_PX, 2 * W * 2 + 3 * PAD_PX)
    assert np.linalg.norm(np.array(s["omega"]) - OMEGAS[1]) < 0.2
    assert s["solver"]["source"] == "gd" and s["contrast"] > s["contrast_zero"]
    out2 = tmp_path / "bnb.png"
    s2 = render_json(bag.path, *WIN, "--window-index", "1", "--method", "bnb", "--rmax", "4",
                     "--tol", "3e-3", "--rel-tol", "0", "--time-limit", "inf", "--t-ref", "middle",
                     "--out", out2)
    assert s2["solver"]["status"] == "optimal"
    assert np.linalg.norm(np.array(s2["omega"]) - OMEGAS[1]) < 0.2


def test_render_dataset_text_folder(tmp_path):
    folder = write_ecd(tmp_path / "ecd")
    out = tmp_path / "ecd.png"
    rc, o, e = cli("render", folder, *WIN, "--window-index", "3", "--omega", "0.4,-1.3,-1.0",
                   "--out", out)
    assert rc == 0, e
    assert "window 3 of 4" in o and out.stat().st_size > 1000


@pytest.mark.parametrize("args,needle", [
    (("--window-index", "4", "--omega", "0,0,0"), "out of range"),
    (("--window-index", "-1", "--omega", "0,0,0"), "out of range"),
    (("--start", "5", "--omega", "0,0,0"), "no events in"),
    (("--omega", "0,0,0", "--method", "gd"), "one of the two"),
    ((), "one of the two"),
    (("--omega", "1,2"), "3 comma-separated"),
    (("--window-index", "0", "--start", "0", "--omega", "0,0,0"), "not both"),
    (("--method", "bnb"), "--rmax is required"),
])
def test_render_errors_are_one_line(bag, tmp_path, args, needle):
    out = tmp_path / "x.png"
    rc, o, e = cli("render", bag.path, *WIN, *args, "--out", out)
    assert rc == 2, (o, e)
    assert e.startswith("cm-bnb render: error: ") and e.count("\n") == 1 and needle in e, e
    assert not out.exists()


def test_render_output_path_errors(bag, tmp_path):
    for out, needle in ((tmp_path / "x.jpg", "must name a .png"),
                        (tmp_path / "no" / "x.png", "does not exist")):
        rc, o, e = cli("render", bag.path, "--omega", "0,0,0", "--out", out)
        assert rc == 2 and needle in e and e.count("\n") == 1, e
