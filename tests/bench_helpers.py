"""Loading a `bench/` script as a module, for the tests of its pure parts."""

import importlib.util
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench"


def load_bench(name: str, as_name: str):
    """`bench/<name>.py` as the module `as_name`. bench/ is appended to `sys.path` (its
    scripts import their neighbours, e.g. `_host`; appended, so that none of its modules
    shadows another of the same name) and the module is registered in `sys.modules`
    (dataclasses resolve annotations through it)."""
    if str(BENCH) not in sys.path:
        sys.path.append(str(BENCH))
    spec = importlib.util.spec_from_file_location(as_name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[as_name] = module
    spec.loader.exec_module(module)
    return module
