"""``python -m mapless.runtime.ros``: the same as ``mapless node``."""

from mapless.runtime.ros.cli import main

raise SystemExit(main())
