"""Headless-Chromium helpers (playwright) for the browser tests, the measurements and
screenshots. Playwright is a test dependency: it is imported lazily.

Recipe: Debian's Chromium driven by the pip ``playwright`` package with
``executable_path`` (no browser download).

Two ways to render WebGL without a GPU (``gl=``):

* ``"swiftshader"`` (default; the tests use it): SwiftShader WebGL with *software
  compositing*. The compositor reads every WebGL frame back to the CPU, and that
  readback (``GLES2::ReadPixels`` in a Chromium trace) blocks the page's main thread
  until the frame is drawn: while a 3D scene updates, input events wait for it.
* ``"llvmpipe"``: WebGL through ANGLE on Mesa's llvmpipe (software OpenGL), which
  Chromium treats as a GPU (``--ignore-gpu-blocklist``): GPU compositing, the frame
  is drawn in the GPU process while the page's main thread stays free, as in a browser
  with a real GPU. llvmpipe is held to one thread (``LP_NUM_THREADS=1``), since a real
  GPU would not take the CPU cores the server runs on. Needs Mesa's EGL/DRI drivers
  (Debian: libegl-mesa0, libgl1-mesa-dri).
"""
from __future__ import annotations

import os
import shutil
import time
from contextlib import contextmanager

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/lib/chromium/chromium", "/usr/bin/chromium-browser")
_COMMON_ARGS = [
    "--no-sandbox", "--disable-dev-shm-usage", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]
CHROMIUM_ARGS = ["--disable-gpu", "--enable-unsafe-swiftshader", *_COMMON_ARGS]
LLVMPIPE_ARGS = ["--ignore-gpu-blocklist", "--use-gl=angle", "--use-angle=gl-egl", *_COMMON_ARGS]
GL_MODES = ("swiftshader", "llvmpipe")


def find_chromium() -> str | None:
    env = os.environ.get("TENDONLAB_CHROMIUM")
    if env and os.path.exists(env):
        return env
    for path in CHROMIUM_CANDIDATES:
        if os.path.exists(path):
            return path
    return shutil.which("chromium") or shutil.which("chromium-browser")


@contextmanager
def chromium(headless: bool = True, gl: str = "swiftshader"):
    """Yield a launched playwright Browser (closed afterwards); ``gl`` as in the module doc."""
    from playwright.sync_api import sync_playwright

    if gl not in GL_MODES:
        raise ValueError(f"gl={gl!r}: expected one of {GL_MODES}")
    exe = find_chromium()
    if exe is None:
        raise RuntimeError("Chromium not found (apt-get install chromium)")
    if gl == "llvmpipe":
        args, env = LLVMPIPE_ARGS, {**os.environ, "LP_NUM_THREADS": "1"}
    else:
        args, env = CHROMIUM_ARGS, None
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=headless, args=args, env=env)
        try:
            yield browser
        finally:
            browser.close()


def open_dashboard(browser, url: str, width: int = 1600, height: int = 900, timeout_s: float = 30.0):
    """A new page on the dashboard, once the scene has drawn a few frames."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    wait_rendered(page, timeout_s=timeout_s)
    return page


def render_frames(page) -> int:
    return int(page.evaluate(
        "() => (window.__viserTestpoints && window.__viserTestpoints.rendererInfo"
        " && window.__viserTestpoints.rendererInfo.render) ? window.__viserTestpoints.rendererInfo.render.frame : 0"))


def wait_rendered(page, min_frames: int = 4, timeout_s: float = 30.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        frames = render_frames(page)
        if frames > min_frames:
            return frames
        page.wait_for_timeout(100)
    raise TimeoutError(f"the 3D scene did not render {min_frames} frames in {timeout_s} s")


def row(page, label: str):
    """The GUI row (Mantine Flex) whose label text is ``label``."""
    return page.locator(
        f"xpath=//label[normalize-space()='{label}']/ancestor::div[contains(@class,'mantine-Flex-root')][1]")


def uplot_state(page) -> list[dict]:
    """For each uPlot chart: number of points, last x, and the x scale range."""
    return page.evaluate(
        """() => {
        const reg = (window.__viserTestpoints || {}).uplots || {};
        return Object.values(reg).map(r => {
            const c = r.chart; const x = c.data[0] || [];
            return {n: x.length, last: x.length ? x[x.length - 1] : null,
                    xmin: c.scales.x.min, xmax: c.scales.x.max, series: c.series.length,
                    created: r.createCount, title: (c.root.querySelector('.u-title') || {}).textContent || ''};
        });
    }""")


def uplot_count_pushes(page) -> None:
    """Start counting data pushes to every chart (window.__pushes)."""
    page.evaluate(
        """() => { window.__pushes = 0; const reg = (window.__viserTestpoints || {}).uplots || {};
        for (const r of Object.values(reg)) { const c = r.chart;
          (c.hooks.setData = c.hooks.setData || []).push(() => { window.__pushes++; }); } }""")


def webgl_renderer(page) -> str:
    """The WebGL renderer string the page gets (e.g. SwiftShader or llvmpipe)."""
    return page.evaluate(
        """() => { const g = document.createElement('canvas').getContext('webgl2');
        if (!g) return 'no WebGL2'; const e = g.getExtension('WEBGL_debug_renderer_info');
        return e ? g.getParameter(e.UNMASKED_RENDERER_WEBGL) : g.getParameter(g.RENDERER); }""")
