"""The operator page in a real browser: Debian's headless Chromium (WebGL via SwiftShader)
driven by Playwright's Python API, against real `cafe serve` processes.

Everything waits on conditions (frame counters, page state) with generous timeouts; no
assertion depends on timing. Screenshots go to `$CAFE_SCREENSHOTS` (default
`build/screenshots/`). Skipped with the reason where Chromium or Playwright is missing
(`.ci/run` installs both).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import pytest

from cafe.io.controller import ControllerRaw, encode_controller
from cafe.robot.cameras import CameraIntrinsics
from cafe.vis.anchors import anchor_to_pixel
from tests.perception_helpers import Served, gl_or_skip, wait_exited, write_config

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless=new",
    "--no-sandbox",  # root in a container
    "--use-angle=swiftshader",  # software WebGL
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 720}
WAIT_MS = 90_000  # a slow, busy 2-core machine: SwiftShader + rendering + the service
ROOT = Path(__file__).resolve().parents[1]
SHOTS = Path(os.environ.get("CAFE_SCREENSHOTS", ROOT / "build" / "screenshots"))
TOL_PX = 2.0
"""Allowed distance between the drawn view centre and where the anchors put it [px]."""

# One synchronous look at the canvas: the page state it was drawn from and its pixels
# (bounding boxes of the two view-border colours, luminance variance of the eye image).
PROBE_JS = """() => {
  const v = window.cafeView, c = document.getElementById('view');
  const gl = c.getContext('webgl'), w = c.width, h = c.height;
  const px = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
  const box = () => ({x0: 1e9, y0: 1e9, x1: -1, y1: -1, n: 0});
  const boxes = {right: box(), left: box()};
  const add = (b, x, y) => { b.n++; b.x0 = Math.min(b.x0, x); b.x1 = Math.max(b.x1, x);
                             b.y0 = Math.min(b.y0, y); b.y1 = Math.max(b.y1, y); };
  const split = w / 2;
  const halves = {right: [box(), box()], left: [box(), box()]};
  let s = 0, s2 = 0, n = 0;
  for (let y = 0; y < h; y++) {
    for (let x = 0; x < w; x++) {
      const i = ((h - 1 - y) * w + x) * 4, r = px[i], g = px[i + 1], b = px[i + 2];
      let side = null;
      if (r > 235 && g < 20 && b > 235) side = 'right';       // magenta border
      else if (r > 235 && g > 235 && b < 20) side = 'left';   // yellow border
      if (side) { add(boxes[side], x, y); add(halves[side][x < split ? 0 : 1], x, y); }
      if ((x & 3) === 0 && (y & 3) === 0) { const l = (r + g + b) / 3; s += l; s2 += l * l; n++; }
    }
  }
  const mean = s / n;
  return {w, h, dpr: window.devicePixelRatio, boxes, halves, variance: s2 / n - mean * mean,
          anchors: v.header.anchors, seq: v.header.seq, hello: v.hello, layout: v.layout,
          stereo: v.stereo, eye: v.eye, rects: v.rects, decoded: v.decoded};
}"""


def _playwright_or_skip():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        pytest.skip(f"playwright is not installed: {exc}")
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} missing (apt-get install chromium)")
    return sync_playwright


class Controller:
    """A VR-controller client on the service's controller port (real UDP datagrams)."""

    def __init__(self, port: int) -> None:
        import socket

        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.seq = 0

    def send(self, primary_right: bool) -> None:
        self.seq += 1
        sides = {"left": ControllerRaw(), "right": ControllerRaw(primary=primary_right)}
        self.sock.sendto(encode_controller(self.seq, time.time(), sides), self.addr)

    def press_r4(self) -> None:
        for pressed in (False, True, False):  # a clean rising edge
            self.send(pressed)
            time.sleep(0.05)


@pytest.fixture(scope="module")
def browser():
    sync_playwright = _playwright_or_skip()
    gl_or_skip()
    import tempfile

    with tempfile.TemporaryDirectory(prefix="cafe-chromium-") as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            profile,
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport=VIEWPORT,
            device_scale_factor=1,
        )
        yield context
        context.close()


def _serve(tmp_path_factory, cfg, demo: bool) -> tuple[Served, str, int]:
    config = write_config(cfg, tmp_path_factory.mktemp("cfg") / "view.yaml")
    served = Served(config, *(["--demo"] if demo else []))
    ctrl_port = int(served.wait_line(r"controller UDP\s+127\.0\.0\.1:(\d+)").group(1))
    url = served.wait_line(r"cafe view: (http://\S+)").group(1)
    return served, url, ctrl_port


def _open(browser, url: str, query: str = ""):
    page = browser.new_page()
    page.goto(url + query)
    page.wait_for_function("window.cafeView && window.cafeView.decoded >= 2", timeout=WAIT_MS)
    return page


def _shot(page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"))


def _expected_centre(probe: dict, arm: str, eye: str, k: int = 0, n_views: int = 1):
    """Where the anchors message puts `arm`'s view in eye `eye` on the canvas [device px],
    computed here with cafe's own `anchor_to_pixel` (not the page's code)."""
    cam = probe["hello"]["cameras"][f"eye_{eye}"]
    W, H = cam["w"], cam["h"]
    intr = CameraIntrinsics(cam["fovy_deg"], W, H)
    a = probe["anchors"]
    entry = a["wrist"][arm]
    if probe["layout"] == "static":
        x, y = entry.get("fixed_u") or probe["hello"]["vis"]["fixed_u"][arm]
    else:
        ax, ay, _ = entry["anchor_u"][eye]
        x, y = ax + entry["offset"][0], ay + entry["offset"][1]
    u, v = anchor_to_pixel([x, y, a["f_w"]], a["f_w"], a["f_e"], intr)
    vw = probe["w"] / n_views
    s = min(vw / W, probe["h"] / H)
    ox, oy = k * vw + (vw - W * s) / 2, (probe["h"] - H * s) / 2
    return ox + (u + 0.5) * s, oy + (v + 0.5) * s


def _drawn_centre(box: dict):
    assert box["n"] > 0, "view border not drawn"
    return (box["x0"] + box["x1"] + 1) / 2, (box["y0"] + box["y1"] + 1) / 2


def _probe_until(page, pred, what: str, timeout_s: float = WAIT_MS / 1000) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        probe = page.evaluate(PROBE_JS)
        if pred(probe):
            return probe
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}; last: layout={probe['layout']}")
        page.wait_for_timeout(200)


def _right_shown(p: dict) -> bool:
    return bool(p["anchors"]["wrist"]["right"]["visible"])


# ------------------------------------------------------------------ demo server
@pytest.fixture(scope="module")
def demo(tmp_path_factory, cfg, browser):
    served, url, _ = _serve(tmp_path_factory, cfg, demo=True)
    yield served, url
    served.stop()


def test_demo_page_shows_live_cameras(browser, demo):
    served, url = demo
    page = _open(browser, url)
    try:
        probe = page.evaluate(PROBE_JS)
        assert probe["variance"] > 100, "canvas looks blank"
        first = page.evaluate("[cafeView.decoded, cafeView.header.state.t, cafeView.header.seq]")
        page.wait_for_function(
            f"cafeView.decoded >= {first[0] + 10} && cafeView.header.state.t > {first[1]}",
            timeout=WAIT_MS,
        )
        state = page.evaluate("cafeView.header.state")
        assert state["arms"]["right"]["mode"] in {"idle", "natural", "fine", "recovering"}
        page.wait_for_function("cafeView.header.state.counters.pose_ok > 0", timeout=WAIT_MS)
        # The status panel shows what the robot is doing.
        page.wait_for_function(
            "document.getElementById('mode-right').textContent !== '–'", timeout=WAIT_MS
        )
        assert "Hz" in page.inner_text("#loop")
        assert page.evaluate("cafeView.stream") == "ok"
        assert not page.is_visible("#banner")
        _shot(page, "demo_situated")
        page.evaluate("cafeView.setStereo(true)")
        page.wait_for_function("Object.keys(cafeView.eyeRects).length === 2", timeout=WAIT_MS)
        _shot(page, "demo_stereo")
    finally:
        page.close()


def test_demo_page_reports_the_lost_stream_when_the_service_stops(browser, demo):
    served, url = demo
    page = _open(browser, url)
    try:
        view_pid = int(served.wait_line(r"perception process, pid (\d+)").group(1))
        code = served.stop()
        assert code == 0, f"exit code {code}; output:\n" + "\n".join(served.lines)
        page.wait_for_function(
            "cafeView.stream === 'closed' || cafeView.stream === 'lost'", timeout=WAIT_MS
        )
        page.wait_for_selector("#banner.shown", timeout=WAIT_MS)
        assert "lost" in page.inner_text("#banner").lower()
        _shot(page, "demo_stream_lost")
        assert "cafe: stopped (arms held)" in served.lines
        assert wait_exited(view_pid), "the perception process outlived the service"
    finally:
        page.close()


# ------------------------------------------------------------------ the test is the operator
@pytest.fixture(scope="module")
def idle(tmp_path_factory, cfg, browser):
    """`cafe serve` without the demo (the demo operator would hold the controller port's
    source lock): this test sends the controller datagrams itself."""
    served, url, ctrl_port = _serve(tmp_path_factory, cfg, demo=False)
    ctrl = Controller(ctrl_port)
    page = _open(browser, url)
    yield served, page, ctrl
    page.close()
    served.stop()


def _set_right_view(page, ctrl, shown: bool) -> dict:
    probe = page.evaluate(PROBE_JS)
    if _right_shown(probe) != shown:
        ctrl.press_r4()
    return _probe_until(page, lambda p: _right_shown(p) == shown, f"right view shown={shown}")


def test_r4_toggles_the_right_wrist_view_placed_at_its_anchor(idle):
    _served, page, ctrl = idle
    page.evaluate("cafeView.setLayout('auto'); cafeView.setStereo(false); cafeView.setEye('left')")
    _set_right_view(page, ctrl, False)
    ctrl.press_r4()
    probe = _probe_until(page, lambda p: _right_shown(p) and p["boxes"]["right"]["n"], "shown")
    assert probe["layout"] == "situated"
    ex, ey = _expected_centre(probe, "right", "left")
    dx, dy = _drawn_centre(probe["boxes"]["right"])
    assert math.hypot(dx - ex, dy - ey) <= TOL_PX, ((dx, dy), (ex, ey))
    assert probe["boxes"]["left"]["n"] == 0  # the left view stays hidden
    _shot(page, "situated_right_shown")
    ctrl.press_r4()
    probe = _probe_until(
        page, lambda p: not _right_shown(p) and p["boxes"]["right"]["n"] == 0, "hidden"
    )
    _shot(page, "situated_right_hidden")
    ctrl.press_r4()
    probe = _probe_until(page, lambda p: _right_shown(p) and p["boxes"]["right"]["n"], "again")
    dx, dy = _drawn_centre(probe["boxes"]["right"])
    ex, ey = _expected_centre(probe, "right", "left")
    assert math.hypot(dx - ex, dy - ey) <= TOL_PX


@pytest.mark.parametrize("layout", ["static", "none", "situated"])
def test_each_layout_draws_the_views_as_specified(idle, layout):
    _served, page, ctrl = idle
    _set_right_view(page, ctrl, True)  # the operator asked for the right view
    page.evaluate(
        f"cafeView.setStereo(false); cafeView.setEye('right'); cafeView.setLayout('{layout}')"
    )
    probe = _probe_until(page, lambda p: p["layout"] == layout and p["eye"] == "right", layout)
    boxes = probe["boxes"]
    if layout == "none":
        assert boxes["right"]["n"] == 0 and boxes["left"]["n"] == 0
    elif layout == "static":  # both views, always, at fixed_u: lower corners
        for arm in ("left", "right"):
            dx, dy = _drawn_centre(boxes[arm])
            ex, ey = _expected_centre(probe, arm, "right")
            assert math.hypot(dx - ex, dy - ey) <= TOL_PX, (arm, (dx, dy), (ex, ey))
            assert dy > probe["h"] / 2
        assert _drawn_centre(boxes["left"])[0] < probe["w"] / 2 < _drawn_centre(boxes["right"])[0]
    else:  # situated: only the toggled view, at its anchor + offset in this eye
        assert boxes["left"]["n"] == 0
        dx, dy = _drawn_centre(boxes["right"])
        ex, ey = _expected_centre(probe, "right", "right")
        assert math.hypot(dx - ex, dy - ey) <= TOL_PX
    _shot(page, f"layout_{layout}")
    page.evaluate("cafeView.setLayout('auto'); cafeView.setEye('left')")


def test_stereo_mode_shows_both_eyes_with_the_view_anchored_in_each(idle):
    _served, page, ctrl = idle
    _set_right_view(page, ctrl, True)
    page.evaluate("cafeView.setLayout('auto'); cafeView.setStereo(true)")
    probe = _probe_until(page, lambda p: p["stereo"] and p["halves"]["right"][1]["n"], "stereo")
    for k, eye in enumerate(("left", "right")):
        dx, dy = _drawn_centre(probe["halves"]["right"][k])
        ex, ey = _expected_centre(probe, "right", eye, k, 2)
        assert math.hypot(dx - ex, dy - ey) <= TOL_PX, (eye, (dx, dy), (ex, ey))
    _shot(page, "stereo")
    page.evaluate("cafeView.setStereo(false)")
