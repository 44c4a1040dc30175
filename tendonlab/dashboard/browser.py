"""Headless-Chromium helpers (playwright) for the browser tests, the measurements and
screenshots. Playwright is a test dependency: it is imported lazily.

Recipe: Debian's Chromium driven by the pip ``playwright`` package with
``executable_path`` (no browser download); WebGL runs in SwiftShader.
"""
from __future__ import annotations

import os
import shutil
import time
from contextlib import contextmanager

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/lib/chromium/chromium", "/usr/bin/chromium-browser")
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-dev-shm-usage",
    "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
]


def find_chromium() -> str | None:
    env = os.environ.get("TENDONLAB_CHROMIUM")
    if env and os.path.exists(env):
        return env
    for path in CHROMIUM_CANDIDATES:
        if os.path.exists(path):
            return path
    return shutil.which("chromium") or shutil.which("chromium-browser")


@contextmanager
def chromium(headless: bool = True):
    """Yield a launched playwright Browser (closed afterwards)."""
    from playwright.sync_api import sync_playwright

    exe = find_chromium()
    if exe is None:
        raise RuntimeError("Chromium not found (apt-get install chromium)")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=headless, args=CHROMIUM_ARGS)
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
