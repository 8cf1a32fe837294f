"""The interactive 3D view of metareg.viz.view_clouds: its page, and what headless Chromium draws.

The drawing check runs where a headless Chromium is installed (Debian: chromium-headless-shell or
chromium) and is skipped elsewhere: it opens the view as a page, takes a screenshot and counts the
cloud's paper colours on the canvas, so a view that draws nothing (a blank frame) fails.
"""

import shutil
import subprocess

import numpy as np
import pytest
from picture_checks import hue_masks, read_rgb

from metareg.viz import view_clouds

CHROMIUM = shutil.which("chromium-headless-shell") or shutil.which("chromium")


def _clouds(n: int = 300):
    rng = np.random.default_rng(0)
    source = rng.normal(size=(n, 3)) * 5  # (N, 3)
    return {"source": source, "target": source + [8.0, 0.0, 0.0]}


def test_view_embeds_points_and_script_without_network():
    html = view_clouds(_clouds(), title="a pair").data
    assert "<canvas" in html and "<script>" in html and "a pair" in html
    assert "http" not in html  # no library fetched: it works offline
    assert html.count('"name"') == 2
    with pytest.raises(ValueError, match="up must be"):
        view_clouds(_clouds(), up="x")


def test_view_colours_by_values_on_one_scale():
    clouds = _clouds(50)
    html = view_clouds(clouds, values={"source": np.linspace(0, 1, 50)}).data
    assert "0 (light) to 1 (dark)" in html
    assert html.count("#") > 50  # one colour per point of the coloured cloud


@pytest.mark.skipif(CHROMIUM is None, reason="no headless Chromium installed")
def test_view_draws_in_headless_chromium(tmp_path):
    page = tmp_path / "view.html"
    page.write_text("<html><body>" + view_clouds(_clouds()).data + "</body></html>")
    png = tmp_path / "view.png"
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        f"--screenshot={png}",
        "--window-size=600,600",
        page.as_uri(),
    ]
    subprocess.run(cmd, capture_output=True, timeout=120, check=True)
    masks = hue_masks(read_rgb(png))
    canvas = (slice(0, 500), slice(0, 500))  # the 480-pixel canvas, below no other content
    assert masks["red"][canvas].sum() > 200 and masks["green"][canvas].sum() > 200, "a blank frame"
    # the target lies 8 to the right of the source: the green points sit right of the red ones
    cols = np.arange(600)
    assert (masks["green"].sum(0) * cols).sum() / masks["green"].sum() > (
        masks["red"].sum(0) * cols
    ).sum() / masks["red"].sum()
