"""The perception process end to end on real sockets: a running service (ZeroMQ PUB), the
MuJoCo renderer, the aiohttp server and a WebSocket client (no browser: see
test_perception_browser.py)."""

import asyncio
import json

import aiohttp
import numpy as np
import pytest
import simplejpeg

from cafe.config import config_from_dict
from cafe.perception import CAMERAS
from cafe.perception.frame import Frame
from cafe.perception.main import hello_message
from cafe.perception.process import PerceptionProcess
from cafe.perception.server import ViewServer
from cafe.perception.sources import MujocoRenderSource
from cafe.perception.wire import unpack
from tests.perception_helpers import gl_or_skip
from tests.service_helpers import loopback_config, running_service

TIMEOUT = 30.0  # generous: a busy 2-core machine renders slowly


@pytest.fixture
def svc_cfg(cfg):
    gl_or_skip()
    return loopback_config(cfg)


class Client:
    """A browser-like WebSocket client of the view server."""

    def __init__(self, ws):
        self.ws = ws

    async def next(self, timeout=TIMEOUT):
        msg = await asyncio.wait_for(self.ws.receive(), timeout)
        if msg.type == aiohttp.WSMsgType.TEXT:
            return "text", json.loads(msg.data)
        if msg.type == aiohttp.WSMsgType.BINARY:
            return "frame", unpack(msg.data)
        return "closed", None

    async def until(self, pred, what, timeout=TIMEOUT):
        async def loop():
            while True:
                kind, obj = await self.next(timeout)
                if kind == "closed":
                    raise AssertionError(f"socket closed while waiting for {what}")
                if pred(kind, obj):
                    return obj

        return await asyncio.wait_for(loop(), timeout)


async def _perception(cfg, endpoint, source=None, consumers=()):
    source = source or MujocoRenderSource(cfg)
    server = ViewServer("127.0.0.1", 0, hello_message(cfg, source))
    proc = PerceptionProcess(
        cfg,
        endpoint,
        source,
        consumers=[server.publish, *consumers],
        status_listeners=[server.set_status],
        demand=[lambda: server.clients > 0],
    )
    await server.start()
    task = asyncio.get_running_loop().create_task(proc.run())
    return server, proc, task


async def _stop(server, proc, task):
    proc.request_stop()
    await asyncio.wait_for(task, TIMEOUT)
    await server.stop()


async def test_frames_carry_the_images_and_the_messages_they_were_rendered_from(svc_cfg):
    got: list[Frame] = []
    async with running_service(svc_cfg) as (service, operator, reader):
        server, proc, task = await _perception(
            svc_cfg, service.publisher.endpoint, consumers=[got.append]
        )
        try:
            # Nobody watches yet: message sets arrive but nothing is rendered.
            while proc.idle < 3:
                await asyncio.sleep(0.05)
            assert proc.frames == 0
            async with aiohttp.ClientSession() as http, http.ws_connect(f"{server.url}ws") as ws:
                c = Client(ws)
                hello = await c.until(lambda k, o: k == "text" and o["type"] == "hello", "hello")
                assert hello["cameras"]["eye_left"] == {"w": 640, "h": 480, "fovy_deg": 70.0}
                assert hello["cameras"]["wrist_right"]["w"] == 320
                frames = [await c.until(lambda k, o: k == "frame", "a frame") for _ in range(3)]
                for t_sent, h, jpegs in frames:
                    assert h["state"]["seq"] == h["anchors"]["seq"]
                    assert h["t_sample"] == h["state"]["t"]
                    assert h["t_sample"] <= h["t_render"] <= h["t_encoded"] <= t_sent
                    assert set(jpegs) == set(CAMERAS)
                    for im in h["images"]:
                        img = simplejpeg.decode_jpeg(jpegs[im["name"]])
                        assert img.shape == (im["h"], im["w"], 3)
                        assert img.std() > 10
                assert [f[1]["seq"] for f in frames] == sorted({f[1]["seq"] for f in frames})
                # L4/R4 on the controller port → the next frames carry the shown view.
                await operator.press("right", "primary")
                _, h, _ = await c.until(
                    lambda k, o: k == "frame" and o[1]["anchors"]["wrist"]["right"]["visible"],
                    "the right view shown",
                )
                assert h["anchors"]["layout"] == "situated"
        finally:
            await _stop(server, proc, task)
    # The consumer hook (a recorder's way in) saw numpy images with their messages.
    assert got and all(f.scene["seq"] == f.state["seq"] == f.anchors["seq"] for f in got)
    assert got[-1].images["eye_right"].shape == (480, 640, 3)
    assert got[-1].scene["model"] == MujocoRenderSource(svc_cfg).fingerprint


async def test_a_slow_client_gets_the_newest_frame_never_a_queue(cfg):
    server = ViewServer("127.0.0.1", 0, {"cameras": {}})
    await server.start()
    img = np.zeros((16, 16, 3), np.uint8)
    jpeg = simplejpeg.encode_jpeg(img, colorspace="RGB")
    try:
        async with aiohttp.ClientSession() as http, http.ws_connect(f"{server.url}ws") as ws:
            c = Client(ws)
            await c.until(lambda k, o: k == "text" and o["type"] == "stream", "status")
            while server.clients == 0:
                await asyncio.sleep(0.01)

            def burst(seqs):  # no await in between: the client cannot keep up
                for s in seqs:
                    server.publish(Frame(seq=s, images={"eye_left": img}, jpeg={"eye_left": jpeg}))

            burst(range(1, 21))
            _, h, _ = await c.until(lambda k, o: k == "frame", "a frame")
            assert h["seq"] == 20
            burst([21])
            _, h, _ = await c.until(lambda k, o: k == "frame", "a frame")
            assert h["seq"] == 21  # frames 1..19 were never sent
            assert server.replaced_total == 19
    finally:
        await server.stop()


async def test_a_scene_of_another_model_is_refused_not_drawn(svc_cfg):
    data = svc_cfg.model_dump(mode="json")
    data["robot"]["sim"]["table"]["center"][0] += 0.05  # the renderer's robot differs
    other = config_from_dict(data, "other")
    async with running_service(svc_cfg) as (service, _operator, _reader):
        server, proc, task = await _perception(
            other, service.publisher.endpoint, source=MujocoRenderSource(other)
        )
        try:
            async with aiohttp.ClientSession() as http, http.ws_connect(f"{server.url}ws") as ws:
                msg = await Client(ws).until(
                    lambda k, o: k == "frame" or (k == "text" and o.get("status") == "refused"),
                    "refused",
                )
                assert isinstance(msg, dict), "a frame of a mismatched model was sent"
                assert "model" in msg["reason"]
                assert proc.frames == 0 and proc.refused >= 1
        finally:
            await _stop(server, proc, task)


async def test_the_stream_is_reported_lost_when_the_service_stops(svc_cfg):
    async with running_service(svc_cfg) as (service, _operator, _reader):
        server, proc, task = await _perception(svc_cfg, service.publisher.endpoint)
        http = aiohttp.ClientSession()
        ws = await http.ws_connect(f"{server.url}ws")
        c = Client(ws)
        await c.until(lambda k, o: k == "frame", "a frame")
    # The service has stopped (the context manager left): the page is told.
    try:
        msg = await c.until(lambda k, o: k == "text" and o.get("status") == "lost", "lost")
        assert "no state" in msg["reason"]
    finally:
        await ws.close()
        await http.close()
        await _stop(server, proc, task)


def test_view_wanted_only_for_the_simulated_robot_when_enabled(cfg):
    from cafe.perception.launch import view_wanted

    assert view_wanted(cfg)
    assert not view_wanted(cfg, enabled=False)  # --no-view
    data = cfg.model_dump(mode="json")
    data["vis"]["stream"]["enabled"] = False
    assert not view_wanted(config_from_dict(data, "test"))


async def test_the_perception_process_signals_once_its_page_is_served(cfg):
    """The service's first tick waits for this (`cafe.child_process`): the byte on
    `--ready-fd` comes once the renderer is open and the page answers."""
    from cafe.perception.launch import ViewProcess
    from tests.perception_helpers import free_tcp_port

    gl_or_skip()
    data = cfg.model_dump(mode="json")
    data["vis"]["stream"]["port"] = free_tcp_port()
    view = ViewProcess(config_from_dict(data, "test"), "tcp://127.0.0.1:1")  # no publisher
    view.start()
    try:
        assert await asyncio.wait_for(view.wait_ready(), 120.0) is True
        async with aiohttp.ClientSession() as http:
            async with http.get(view.url) as r:
                assert r.status == 200  # already served when it said so: no retry needed
        assert view.running()
    finally:
        # A clean exit on SIGTERM, waited for with an outer guard rather than the
        # service's grace period (STOP_TIMEOUT), which a busy machine can outlast.
        assert await view.stop(timeout=30.0) == 0


async def test_cafe_serve_starts_the_view_and_stops_both_cleanly(cfg, tmp_path):
    """`cafe serve` as a user runs it: the banner names the page, the page and its script
    are served, SIGINT stops the service (exit 0) and the perception process with it."""
    from tests.perception_helpers import Served, wait_exited, write_config

    gl_or_skip()
    config = write_config(cfg, tmp_path / "serve.yaml")
    served = Served(config)
    try:
        pid = int(
            served.wait_line(r"operator view\s+\S+\s+\(perception process, pid (\d+)").group(1)
        )
        url = served.wait_line(r"cafe view: (http://\S+)").group(1)
        async with aiohttp.ClientSession() as http:
            async with http.get(url) as r:
                assert r.status == 200 and "<canvas" in await r.text()
            async with http.get(url + "static/view.js") as r:
                assert r.status == 200 and "webgl" in await r.text()
            async with http.get(url + "static/nope.js") as r:
                assert r.status == 404
        code = served.stop()
        assert code == 0, f"exit code {code}; output:\n" + "\n".join(served.lines)
        assert "cafe: stopped (arms held)" in served.lines
        # Reaped by the service; gone at once or very soon.
        assert wait_exited(pid), "the perception process outlived the service"
    finally:
        served.stop()


async def test_a_killed_service_leaves_no_file_and_its_view_exits_by_itself(cfg, tmp_path):
    """SIGKILL gives the service no shutdown at all (as does a second Ctrl-C): the
    perception process sees its parent gone and exits (`--parent-pid`), and nothing is left
    in the temporary directory: the config reached the child through a pipe (a temporary
    file used to stay behind, one per killed service)."""
    import os
    import signal

    from tests.perception_helpers import Served, process_exited, wait_exited, write_config

    gl_or_skip()
    config = write_config(cfg, tmp_path / "serve.yaml")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    served = Served(config, env={"TMPDIR": str(tmp)})
    pid = None
    try:
        pid = int(
            served.wait_line(r"operator view\s+\S+\s+\(perception process, pid (\d+)").group(1)
        )
        served.wait_line(r"cafe view: http://")
        os.kill(served.proc.pid, signal.SIGKILL)
        assert served.proc.wait(30) == -signal.SIGKILL
        # It checks for its parent every 0.1 s; 30 s is only a guard.
        assert wait_exited(pid, tries=300), "the perception process outlived the killed service"
        assert sorted(p.name for p in tmp.iterdir()) == []
    finally:
        served.stop()
        if pid is not None and not process_exited(pid):
            os.kill(pid, signal.SIGKILL)
