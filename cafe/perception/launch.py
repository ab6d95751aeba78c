"""Start and stop the perception process from `cafe serve` (one place: `ViewProcess`).

The child is `python -m cafe.perception` with the service's exact configuration (written
to a temporary JSON file, so CLI overrides and test configs carry over and the child
builds the same MuJoCo model), the service's bound PUB endpoint and the parent's pid (it
exits by itself if the service dies). Like every child of the service it stays in the
service's session, ignores SIGINT and is stopped in order (`cafe.child_process`).
Software OpenGL (Mesa llvmpipe) renders on the calling thread (`LP_NUM_THREADS=0`): the
cheapest in CPU time, and never more than one core.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile

from cafe.child_process import ChildProcess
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
        self._cfg_path: str | None = None

    @property
    def url(self) -> str:
        st = self.cfg.vis.stream
        host = f"[{st.host}]" if ":" in st.host else st.host
        return f"http://{host}:{st.port}/"

    def start(self) -> None:
        fd, path = tempfile.mkstemp(prefix="cafe-view-", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(self.cfg.model_dump(mode="json"), f)
        self._cfg_path = path
        cmd = [sys.executable, "-m", "cafe.perception", "--config", path]
        cmd += ["--zmq", self.endpoint, "--parent-pid", str(os.getpid())]
        cmd += ["--nice", str(self.cfg.vis.stream.nice), *self.extra_args]
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        env.setdefault("LP_NUM_THREADS", "0")
        self.spawn(cmd, env)

    def cleanup(self) -> None:
        if self._cfg_path is not None:
            try:
                os.unlink(self._cfg_path)
            except OSError:
                pass
            self._cfg_path = None
