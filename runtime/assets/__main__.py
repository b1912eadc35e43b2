"""``python -m mapless.runtime.assets [example_bag|policy]``: where the shipped data is.

For example ``mapless replay "$(python -m mapless.runtime.assets example_bag)" --model
"$(python -m mapless.runtime.assets policy)" --out out/replay`` works from any directory.
"""

import sys

from mapless.runtime.assets import example_bag, policy_onnx

WHAT = {"example_bag": example_bag, "policy": policy_onnx}
names = sys.argv[1:] or list(WHAT)
unknown = [n for n in names if n not in WHAT]
if unknown:
    sys.stderr.write(f"unknown asset {unknown[0]!r}; shipped: {', '.join(WHAT)}\n")
    raise SystemExit(2)
for name in names:
    print(WHAT[name]() if len(names) == 1 else f"{name}: {WHAT[name]()}")
