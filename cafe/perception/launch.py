"""Start and stop the perception process from `cafe serve` (one place: `ViewProcess`).

The child is `python -m cafe.perception --config -` with the service's exact configuration
as JSON on its standard input (so CLI overrides and test configs carry over and the child
builds the same MuJoCo model; through a pipe, not a temporary file, so a service that is
killed leaves nothing behind), the service's bound PUB endpoint and the parent's pid (it
exits by itself if the service dies). Like every child of the service it stays in the
service's session, ignores SIGINT and is stopped in order (`cafe.child_process`).
Software OpenGL (Mesa llvmpipe) renders on the calling thread (`LP_NUM_THREADS=0`): the
cheapest in CPU time, and never more than one core.
"""

from __future__ import annotations

import json
import os
import sys

from cafe.child_process import ChildProcess
from cafe.config.loader import STDIN
from cafe.config.models import CafeConfig


def view_wanted(cfg: CafeConfig, enabled: bool = True) -> bool:
    """Whether `cafe serve` starts the perception process: the simulated robot (the only
    camera source today is the MuJoCo renderer), `vis.stream.enabled` and no `--no-view`."""
    return enabled and cfg.vis.stream.enabled and cfg.robot.backend == "mujoco"


class ViewProcess(ChildProcess):
    """The perception process as seen from the service."""

    name = "the perception process"

    def __init__(self, cfg: CafeConfig, endpoint: str, extra_args: list[str] | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.endpoint = endpoint
        self.extra_args = list(extra_args or [])
        """More arguments for `python -m cafe.perception` (e.g. `--record DIR`)."""

    @property
    def url(self) -> str:
        st = self.cfg.vis.stream
        host = f"[{st.host}]" if ":" in st.host else st.host
        return f"http://{host}:{st.port}/"

    def start(self) -> None:
        cmd = [sys.executable, "-m", "cafe.perception", "--config", STDIN]
        cmd += ["--zmq", self.endpoint, "--parent-pid", str(os.getpid())]
        cmd += ["--nice", str(self.cfg.vis.stream.nice), *self.extra_args]
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        env.setdefault("LP_NUM_THREADS", "0")
        self.spawn(cmd, env, stdin=json.dumps(self.cfg.model_dump(mode="json")).encode())
