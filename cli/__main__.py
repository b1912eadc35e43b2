"""``python -m mapless.cli``: the same as the ``mapless`` console script."""

from mapless.cli import main

raise SystemExit(main())
