"""Entry point: lower the priority and pick the GL backend before anything heavy loads."""

import os
import sys

from cafe.priority import lower_priority  # light: imports only `os`

if "--nice" in sys.argv:  # as early as possible: imports and model building are CPU work
    lower_priority(int(sys.argv[sys.argv.index("--nice") + 1]))
os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede `import mujoco`

from cafe.perception.main import main  # noqa: E402

sys.exit(main())
