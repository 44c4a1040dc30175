"""The second way the measurement tool renders WebGL without a GPU: ANGLE on Mesa's
llvmpipe with GPU compositing (:mod:`tendonlab.dashboard.browser`).

The latency figures of ``python -m tendonlab.dashboard.measure --gl llvmpipe`` mean
something only if this mode really renders the live scene with llvmpipe (and does not
fall back to SwiftShader or stop drawing) and the controls work in it. Checked here;
the figures themselves are measured, not asserted.
"""
from __future__ import annotations

import time

import pytest

from browser_util import require_chromium


@pytest.mark.browser
def test_llvmpipe_mode_renders_the_live_scene_and_the_controls_work():
    require_chromium()
    from tendonlab.dashboard import Dashboard
    from tendonlab.dashboard.browser import chromium, open_dashboard, render_frames, row, webgl_renderer

    dash = Dashboard("two_link", host="127.0.0.1", port=0, verbose=False)
    try:
        with chromium(gl="llvmpipe") as browser:
            page = open_dashboard(browser, dash.url, width=1280, height=720)
            assert "llvmpipe" in webgl_renderer(page)
            # frames keep coming while the simulation pushes poses (not only on load)
            f0, t0 = render_frames(page), dash.runner.snapshot.t
            time.sleep(3.0)
            assert render_frames(page) >= f0 + 3
            assert dash.runner.snapshot.t > t0 + 1.0
            # canvas pixels: the arm is drawn. As in test_dashboard_browser's scene test,
            # compare the (paused) view with and without the robot.
            import io

            import numpy as np
            from PIL import Image

            def shot():
                png = page.locator("canvas").nth(1).screenshot()
                return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)

            dash.runner.pause().wait()
            page.wait_for_timeout(500)
            with_arm = shot()
            dash.scene.robot.show_visual = False
            page.wait_for_timeout(800)
            without = shot()
            dash.scene.robot.show_visual = True
            diff = np.abs(with_arm - without).sum(axis=2) > 60
            assert diff.sum() > 2000, "the arm covers too few pixels"
            px = with_arm[diff]
            assert ((px[:, 2] > px[:, 0] + 40) & (px[:, 2] > 90)).sum() > 300    # blue links
            dash.runner.play().wait()
            # a gain slider reaches the controller
            a0 = dash.runner.state.gains["alpha1"]
            thumb = row(page, "log₁₀ α₁").locator("[role=slider]")
            thumb.focus()
            thumb.press("ArrowRight")
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and dash.runner.state.gains["alpha1"] == a0:
                time.sleep(0.02)
            assert dash.runner.state.gains["alpha1"] > a0
    finally:
        dash.stop()
