"""End-to-end tests of the dashboard in headless Chromium (playwright, Debian chromium).

One server (127.0.0.1, a free port) and one browser for the whole module; the browser
tests (marked ``browser``) run in order and share the simulation. The small pure helpers
of the dashboard are tested at the end without a browser.
"""
from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from browser_util import require_chromium, sim_factory_for

browser_test = pytest.mark.browser
W, H = 1280, 720  # test viewport (software WebGL: fewer pixels, faster)

# Gains that make the run blow up quickly (checked against each simulation).
UNSTABLE_REAL = ("Ks", "1e4")  # K_s (13): f_d reacts violently, the state leaves the sane range at once
UNSTABLE_FAKE = ("kn1", "1e6")


@pytest.fixture(scope="module")
def setup():
    require_chromium()
    from tendonlab.dashboard import Dashboard
    from tendonlab.presets import load_preset

    preset = load_preset("two_link")
    factory, real = sim_factory_for(preset)
    # Scene pushed at 5 Hz (30 Hz by default): software WebGL renders every push, slowly.
    dash = Dashboard(preset, host="127.0.0.1", port=0, sim_factory=factory, verbose=False,
                     plots_width=440, controls_width=360, scene_hz=5.0)
    yield dash, preset, real
    dash.stop()


@pytest.fixture(scope="module")
def browser(setup):
    from tendonlab.dashboard.browser import chromium

    with chromium() as b:
        yield b


@pytest.fixture(scope="module")
def page(browser, setup):
    from tendonlab.dashboard.browser import open_dashboard

    dash = setup[0]
    page = open_dashboard(browser, dash.url, width=W, height=H)
    yield page
    page.close()


def wait(pred, timeout=15.0, poll=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


def row(page, label):
    from tendonlab.dashboard.browser import row as _row

    return _row(page, label)


def set_text(page, label, text):
    box = row(page, label).locator("input")
    box.fill(text)
    box.press("Enter")


def wait_input(page, label, expected, timeout_s=15.0):
    """Wait (polling inside the page: one round trip) until the input of row ``label``
    shows ``expected``."""
    page.wait_for_function(
        """([label, expected]) => {
            const l = [...document.querySelectorAll('label')].find(x => x.textContent.trim() === label);
            const row = l && l.closest('.mantine-Flex-root');
            const inp = row && row.querySelector('input');
            return !!inp && inp.value === expected;
        }""", arg=[label, expected], polling=100, timeout=timeout_s * 1000)


def click(page, name):
    """Click a button from inside the page (one round trip; playwright's click needs
    many, each waiting for a software-rendered frame)."""
    ok = page.evaluate("""(name) => {
        const b = [...document.querySelectorAll('button')].find(x => x.textContent.trim() === name);
        if (b) b.click();
        return !!b;
    }""", name)
    assert ok, f"no button {name!r}"


# ----------------------------------------------------------------------------- tests
@browser_test
def test_page_loads_and_controls_are_there(setup, page):
    dash = setup[0]
    assert dash.url.startswith("http://127.0.0.1:")
    found = page.evaluate("""(labels) => {
        const texts = [...document.querySelectorAll('label')].map(l => l.textContent.trim());
        const buttons = [...document.querySelectorAll('button')].map(b => b.textContent.trim());
        return {labels: labels.filter(l => texts.includes(l)), buttons,
                share: document.querySelectorAll('.tabler-icon-share').length};
    }""", ["Sim time", "Speed", "Preset", "Trajectory", "α₁", "log₁₀ k", "Colour max [N]"])
    assert len(found["labels"]) == 7, found["labels"]
    for name in ("Play", "Pause", "Step", "Reset"):
        assert name in found["buttons"]
    assert found["share"] == 0  # viser's share button (tabler share icon) is hidden


@browser_test
def test_plots_advance(setup, page):
    from tendonlab.dashboard.browser import uplot_state

    dash = setup[0]
    s0 = uplot_state(page)
    assert len(s0) == 5
    p0, w0 = dash.plots.pushes, time.perf_counter()
    # Watch the first chart inside the page for 3 s. In software WebGL a frame can hold the
    # page's main thread for ~0.3 s, so the 30 ms interval below fires only a few times a
    # second; 1.5 s sometimes saw just two windows although the pushes kept coming.
    seen = page.evaluate("""() => new Promise(resolve => {
        const seen = new Set(); const t0 = performance.now();
        const id = setInterval(() => {
            const c = Object.values(window.__viserTestpoints.uplots)[0].chart;
            const x = c.data[0]; seen.add(x[x.length - 1]);
            if (performance.now() - t0 > 3000) { clearInterval(id); resolve(seen.size); }
        }, 30);
    })""")
    rate = (dash.plots.pushes - p0) / (time.perf_counter() - w0)
    assert rate >= 8.0  # server pushes ~12 Hz (>= 10 Hz nominal; tolerate a loaded machine)
    assert seen >= 3  # the browser received a stream of windows
    s1 = uplot_state(page)
    for a, b in zip(s0, s1):
        assert b["n"] > 10
        assert b["last"] > a["last"] + 0.3  # simulated time moved on
        assert b["xmax"] == pytest.approx(max(b["last"], 10.0), abs=0.2)
        assert b["xmax"] - b["xmin"] == pytest.approx(10.0, abs=1e-6)  # fixed 10 s window
        if a["last"] > 10.0:
            assert b["xmin"] > a["xmin"]  # ... that slides
    assert len(dash.runner.buffer) <= dash.runner.buffer.capacity


@browser_test
def test_scene_renders_the_arm(setup, page):
    from PIL import Image
    import io

    from tendonlab.dashboard.browser import render_frames

    dash = setup[0]
    f0 = render_frames(page)
    page.wait_for_timeout(500)
    assert render_frames(page) > max(f0, 3)
    # Pause so nothing moves, then compare the viewport with and without the arm.
    click(page, "Pause")
    assert wait(lambda: not dash.runner.state.running)
    page.wait_for_timeout(400)
    canvas = page.locator("canvas").first
    box = canvas.bounding_box()
    with_arm = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=int)
    dash.scene.robot.show_visual = False
    page.wait_for_timeout(500)
    without = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=int)
    dash.scene.robot.show_visual = True
    diff = np.abs(with_arm - without).sum(axis=2) > 60
    ys, xs = np.nonzero(diff)
    assert len(xs) > 2000, "the arm covers too few pixels"
    # ... and those pixels lie inside the 3D viewport, between the two docked panels.
    assert box["x"] <= np.median(xs) <= box["x"] + box["width"]
    left = page.locator("text=Live plots").first.bounding_box()
    assert np.median(xs) > left["x"] + left["width"]
    # The link bodies are blue (URDF material link_a/link_b).
    px = with_arm[ys, xs]
    blue = (px[:, 2] > px[:, 0] + 40) & (px[:, 2] > 90)
    assert blue.sum() > 300
    # (stays paused: the next tests need no motion, and a still scene keeps software WebGL fast)


@browser_test
def test_gain_slider_changes_the_controller_gain(setup, page):
    dash = setup[0]
    runner = dash.runner
    assert not runner.state.running  # gains apply between blocks, paused or not
    k0 = runner.state.gains["k"]
    thumb = row(page, "log₁₀ k").locator("[role=slider]")
    v0 = float(thumb.get_attribute("aria-valuenow"))
    thumb.focus()
    for _ in range(5):
        thumb.press("ArrowRight")
    assert wait(lambda: abs(float(thumb.get_attribute("aria-valuenow")) - (v0 + 0.05)) < 1e-6, 5)
    expected = float(f"{10 ** (v0 + 0.05):.4g}")
    assert wait(lambda: runner.state.gains["k"] == pytest.approx(expected, rel=1e-9), 5)
    assert runner.call(lambda sim: sim.gains["k"]) == pytest.approx(expected, rel=1e-9)
    # The real-value box shows it too.
    wait_input(page, "k", f"{expected:.4g}")
    # Typing a value works as well; put k back.
    set_text(page, "k", f"{k0:g}")
    assert wait(lambda: runner.state.gains["k"] == pytest.approx(k0), 5)


@browser_test
def test_second_tab_sees_the_same_state(setup, page, browser):
    from tendonlab.dashboard.browser import open_dashboard

    dash = setup[0]
    runner = dash.runner
    page2 = open_dashboard(browser, dash.url, width=W, height=H)
    try:
        assert not runner.state.running  # (paused by the scene test)
        a0 = runner.state.gains["alpha1"]
        set_text(page, "α₁", "7.5")
        assert wait(lambda: runner.state.gains["alpha1"] == 7.5, 10)
        wait_input(page2, "α₁", "7.5")
        t_sim = row(page, "Sim time").locator("input").input_value()
        assert row(page2, "Sim time").locator("input").input_value() == t_sim
        # Play in tab 2 shows in tab 1; a gain typed in tab 2 shows in tab 1.
        click(page2, "Play")
        assert wait(lambda: runner.state.running)
        page.get_by_text("Running").first.wait_for(timeout=15000)
        set_text(page2, "α₁", f"{a0:g}")
        assert wait(lambda: runner.state.gains["alpha1"] == a0, 10)
        wait_input(page, "α₁", f"{a0:g}")
    finally:
        page2.close()


@browser_test
def test_pause_resume_reset(setup, page):
    dash = setup[0]
    runner = dash.runner
    click(page, "Pause")
    assert wait(lambda: not runner.state.running)
    t_paused = runner.snapshot.t
    page.wait_for_timeout(400)
    assert runner.snapshot.t == t_paused
    assert wait(lambda: "Paused" in page.locator("text=Paused").first.inner_text(), 3)
    click(page, "Play")
    assert wait(lambda: runner.state.running and runner.snapshot.t > t_paused + 0.1)
    gen = runner.state.generation
    click(page, "Reset")
    assert wait(lambda: runner.state.generation == gen + 1)
    assert runner.snapshot.t < 1.0
    assert wait(lambda: float(row(page, "Sim time").locator("input").input_value().split()[0]) < 2.0, 3)


@browser_test
def test_unstable_gains_notify_and_reset_recovers(setup, page):
    from tendonlab.dashboard.browser import render_frames

    dash, preset, real = setup
    runner = dash.runner
    name, value = UNSTABLE_REAL if real else UNSTABLE_FAKE
    label = {"kn1": "kₙ₁", "Ks": "Kₛ", "k": "k"}[name]  # all in the open "Link loop" folder
    g0 = runner.state.gains.get(name)
    set_text(page, label, value)
    assert wait(lambda: runner.state.diverged, 20), "did not diverge"
    note = page.get_by_text("Simulation diverged — paused")
    assert wait(lambda: note.count() > 0 and note.first.is_visible(), 5)
    assert "diverged" in runner.state.divergence
    # The page stays alive: it keeps rendering (on demand, >= a 1 s heartbeat) and the
    # GUI still answers (below).
    f0 = render_frames(page)
    assert wait(lambda: render_frames(page) > f0, 5)
    set_text(page, label, f"{g0:g}")
    assert wait(lambda: runner.state.gains[name] == pytest.approx(g0), 5)
    click(page, "Reset")
    assert wait(lambda: not runner.state.diverged, 10)
    assert wait(lambda: note.count() == 0, 5)
    click(page, "Play")
    t0 = runner.snapshot.t
    assert wait(lambda: runner.state.running and runner.snapshot.t > t0 + 0.2, 10)


@browser_test
def test_export_downloads_settings_and_run(setup, page, tmp_path):
    from tendonlab.presets import load_preset

    dash = setup[0]
    page.get_by_text("Export", exact=True).click()  # open the folder
    with page.expect_download(timeout=30000) as dl:
        click(page, "Settings as preset TOML")
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    assert path.suffix == ".toml"
    again = load_preset(path)  # the exported settings load back, with the current gains
    assert again.gains.alpha1 == pytest.approx(dash.runner.state.gains["alpha1"])
    with page.expect_download(timeout=60000) as dl:
        click(page, "Run as NPZ")
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    with np.load(path) as z:
        assert len(z.files) > 3


def test_stop_frees_the_port():
    from fake_sim import FakeSimulation
    from tendonlab.dashboard import Dashboard
    from tendonlab.presets import load_preset

    dash = Dashboard(load_preset("two_link"), port=0, sim_factory=FakeSimulation, verbose=False)
    port = dash.port
    dash.stop()
    assert not dash.runner.alive
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))  # raises if the server still holds it


# ------------------------------------------------------------ pure helpers (no browser)
def test_rate_limiter_caps_the_push_rate():
    from tendonlab.dashboard.timing import RateLimiter, due

    assert due(0.0, None, 30.0)
    assert not due(0.01, 0.0, 30.0) and due(1 / 30, 0.0, 30.0)
    rl = RateLimiter(30.0)
    ticks = np.arange(0.0, 2.0, 0.004)  # a 250 Hz display loop
    pushes = sum(rl.ready(float(t)) for t in ticks)
    assert 58 <= pushes <= 61  # 30 Hz over 2 s, not more


def test_sticky_range_is_calm_and_contains_the_data():
    from tendonlab.dashboard.timing import si_factor, sticky_range

    r = sticky_range(0.1, 0.9, None, include=(0.0,))
    assert r[0] == 0.0 and r[1] >= 0.9  # no padding below an included 0
    assert sticky_range(0.2, 0.8, r, include=(0.0,)) == r  # small changes: unchanged
    grown = sticky_range(-2.0, 0.9, r, include=(0.0,))
    assert grown[0] <= -2.0 and grown[1] >= 0.9
    shrunk = sticky_range(-0.01, 0.01, grown, include=(0.0,))
    assert shrunk[1] - shrunk[0] < 0.1  # shrinks once the data uses < half of it
    assert si_factor(0.5) == (1.0, "") and si_factor(0.004) == (1e3, "m") and si_factor(3e-6)[1] == "µ"


def test_tension_colours_mark_slack_tendons():
    from tendonlab.dashboard.colors import SLACK_RGB, TENSION_STOPS, tension_rgb

    rgb = tension_rgb([0.0, -5.0, np.nan, 1e-3, 100.0, 1e6], f_max=100.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (6, 3)
    for i in (0, 1, 2):
        assert tuple(rgb[i]) == SLACK_RGB
    assert tuple(rgb[4]) == TENSION_STOPS[-1][1] == tuple(rgb[5])  # saturates at f_max
    assert tuple(rgb[3]) == TENSION_STOPS[0][1]


def test_log_control_formatting_and_marks():
    from tendonlab.dashboard.panels import decade_marks, fmt, speed_label

    assert fmt(1.5) == "1.5" and fmt(2.5e5) == "2.5e+05" and fmt(1e-7) == "1e-07"
    marks = decade_marks(-2.0, 3.0)
    assert marks[0] == (-2.0, "0.01") and marks[-1] == (3.0, "1000")
    assert speed_label(math.inf) == "as fast as possible" and speed_label(0.25) == "0.25×"


def test_trajectory_overrides_are_absolute_and_complete():
    from tendonlab.dashboard.panels import _trajectory_overrides
    from tendonlab.presets import load_preset

    base = load_preset("two_link")
    ov = _trajectory_overrides(base, "sinusoid", 2.0, 0.5)
    assert ov["trajectory.amplitude"] == pytest.approx(list(2.0 * base.trajectory.amplitude))
    assert ov["trajectory.omega"] == pytest.approx(list(0.5 * base.trajectory.omega))
    assert base.replace(**ov).trajectory.kind == "sinusoid"
    p2p = base.replace(**_trajectory_overrides(base, "point_to_point", 1.0, 1.0))
    assert p2p.trajectory.kind == "point_to_point" and len(p2p.trajectory.waypoints) == 2
    # ... and back from a point-to-point run to a sinusoid (all keys supplied).
    back = p2p.replace(**_trajectory_overrides(base, "sinusoid", 1.0, 1.0))
    assert back.trajectory.kind == "sinusoid"
    assert back.trajectory.offset == pytest.approx(base.trajectory.offset)


def test_loopback_detection():
    from tendonlab.dashboard.app import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10")


def test_scene_kinematics_match_yourdfpy_and_viser_urdf():
    """The dashboard's own FK (tendon drawing) and fast posing (3D view) agree with
    yourdfpy's FK and with ViserUrdf.update_cfg."""
    import viser
    import yourdfpy
    from viser.extras import ViserUrdf

    from tendonlab.dashboard.scene import Kinematics, _FastPoser, _load_urdf
    from tendonlab.presets import load_preset

    path = load_preset("three_link").urdf
    urdf = yourdfpy.URDF.load(path)
    rng = np.random.default_rng(1)
    cfg = rng.uniform(-3, 3, len(urdf.actuated_joint_names))
    urdf.update_cfg(cfg)
    T = Kinematics(urdf).link_transforms(dict(zip(urdf.actuated_joint_names, cfg)))
    for link in urdf.link_map:
        np.testing.assert_allclose(T[link], urdf.get_transform(link), atol=1e-12)

    server = viser.ViserServer(port=0, verbose=False)
    try:
        u2 = _load_urdf(path)
        vu = ViserUrdf(server, u2, root_node_name="/check")
        vu.update_cfg(np.zeros(len(cfg)))
        poser = _FastPoser(vu, u2)
        assert poser.ok
        poser.update(cfg)
        fast = [(f.wxyz.copy(), f.position.copy()) for f in vu._joint_frames]
        vu.update_cfg(cfg)
        for (w, p), f in zip(fast, vu._joint_frames):
            assert min(np.abs(w - f.wxyz).max(), np.abs(w + f.wxyz).max()) < 1e-9  # q ~ -q
            np.testing.assert_allclose(p, f.position, atol=1e-12)
    finally:
        server.stop()
