"""Build the mapless wheel and install it with some extras into a throwaway venv, quickly.

Used by tests/test_wheel.py (Python 3.11, runtime + replay extras, no torch) and
tests/test_runtime_only_install.py (Python 3.12, runtime extras only).

pip resolves every dependency itself, from the built wheel and the registry. To stay inside the
test budget with a cold pip cache (the registry answers one lookup at a time, seconds each), the
wheels of the dependencies are first fetched in parallel into a wheelhouse (a cache outside the
checkout, ``$XDG_CACHE_HOME/mapless-test-wheelhouse``, kept between runs like pip's own cache),
one ``pip download --no-deps`` per pinned dependency; then one ``pip install --no-index
--find-links`` installs the wheel with its extras from there, so that pip's resolver, not this
helper, decides what is installed. If the wheelhouse lacks something (an extra gained a
dependency), the install falls back to the registry. The venv is made without pip, and the
development environment's pip installs into it (``pip --python``), without compiling bytecode:
that saves most of the time.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
WHEELHOUSE = (
    Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mapless-test-wheelhouse"
)
PIP_QUIET = ["--quiet", "--disable-pip-version-check"]


def pip(python: Path) -> list[str]:
    """This environment's pip, acting on the environment of interpreter ``python``."""
    return [sys.executable, "-m", "pip", "--python", str(python)]


def run(
    cmd: list[str],
    timeout: float = 300,
    env: dict[str, str] | None = None,
    cwd: Path | None = None,
    expect: int = 0,
) -> subprocess.CompletedProcess[str]:
    """Run ``cmd``; unless it exits ``expect``, raise with its output."""
    out = subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd, check=False
    )
    if out.returncode != expect:
        raise AssertionError(
            f"{' '.join(map(str, cmd))} exited {out.returncode} (expected {expect})\n"
            f"{out.stdout}\n{out.stderr}"
        )
    return out


def build_wheel(out_dir: Path) -> Path:
    """The wheel built from this checkout (build folders under ``out_dir``, not in the tree)."""
    cfg = out_dir / "build.cfg"
    cfg.write_text(f"[build]\nbuild_base = {out_dir / 'build'}\n[egg_info]\negg_base = {out_dir}\n")
    env = {**os.environ, "DIST_EXTRA_CONFIG": str(cfg)}
    run(
        [sys.executable, "-m", "pip", "wheel", *PIP_QUIET, "--no-deps", "--no-build-isolation",
         "--wheel-dir", str(out_dir / "dist"), str(REPO)],
        env=env,
    )  # fmt: skip
    (wheel,) = (out_dir / "dist").glob("mapless-*.whl")
    return wheel


def wheel_requirements(wheel: Path) -> list[str]:
    """The wheel's Requires-Dist lines."""
    with zipfile.ZipFile(wheel) as zf:
        name = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        text = zf.read(name).decode("utf-8")
    return [
        line.split(":", 1)[1].strip()
        for line in text.splitlines()
        if line.startswith("Requires-Dist:")
    ]


def dependency_pins(wheel: Path, extras: set[str], python_version: str) -> list[str]:
    """``name==version`` for every distribution that ``mapless[extras]`` needs on
    ``python_version``, versions as installed in this (the development) environment, which
    requirements.lock pins. Only a hint for the wheelhouse: pip resolves the install."""
    from importlib import metadata

    from packaging.markers import default_environment
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    env = {**default_environment(), "python_version": python_version,
           "python_full_version": f"{python_version}.0"}  # fmt: skip

    def wanted(req: Requirement, active: set[str]) -> bool:
        if req.marker is None:
            return True
        return any(req.marker.evaluate({**env, "extra": e}) for e in (active or {""}))

    pins: dict[str, str] = {}
    todo = [(Requirement(r), extras) for r in wheel_requirements(wheel)]
    while todo:
        req, active = todo.pop()
        if not wanted(req, active):
            continue
        name = canonicalize_name(req.name)
        if name == "mapless":
            todo += [(Requirement(r), set(req.extras)) for r in wheel_requirements(wheel)]
            continue
        key = f"{name}[{','.join(sorted(req.extras))}]"
        if key in pins:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            pins[key] = ""  # not installed here: pip will find it in the registry
            continue
        pins[key] = f"{req.name}=={dist.version.split('+')[0]}"
        todo += [(Requirement(r), set(req.extras)) for r in dist.requires or []]
    return sorted({p for p in pins.values() if p})


def make_venv(python: list[str], path: Path) -> Path:
    """A new virtual environment from interpreter ``python``; returns its python."""
    run([*python, "-m", "venv", "--without-pip", str(path)])
    return path / "bin" / "python"


def fill_wheelhouse(python: Path, pins: list[str], house: Path) -> None:
    """Fetch each pinned wheel for ``python`` into ``house`` (skipped when already there)."""
    house.mkdir(parents=True, exist_ok=True)
    have = {_dist_key(p.name) for p in house.glob("*.whl")}

    def fetch(pin: str) -> None:
        if _pin_key(pin) in have:
            return
        cmd = [*pip(python), "download", *PIP_QUIET, "--no-deps", "--only-binary=:all:"]
        # a miss is fine: the install then falls back to the registry
        subprocess.run(
            [*cmd, "--dest", str(house), pin],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )

    with ThreadPoolExecutor(max_workers=12) as pool:
        list(pool.map(fetch, pins))


def _dist_key(filename: str) -> tuple[str, str]:
    name, version = filename.split("-")[:2]
    return re.sub(r"[-_.]+", "-", name).lower(), version


def _pin_key(pin: str) -> tuple[str, str]:
    name, version = pin.split("==")
    return re.sub(r"[-_.]+", "-", re.sub(r"\[.*\]", "", name)).lower(), version


def install(python: Path, wheel: Path, extras: str, extra_pins: tuple[str, ...] = ()) -> str:
    """Install ``mapless[extras]`` from ``wheel`` (plus ``extra_pins``) into ``python``'s venv.

    Returns how: ``wheelhouse`` (offline from the prefetched wheels) or ``registry``.
    """
    version = run([str(python), "-c", "import sys; print('%d.%d' % sys.version_info[:2])"])
    pyver = version.stdout.strip()
    house = WHEELHOUSE / f"py{pyver}"
    pins = dependency_pins(wheel, set(extras.split(",")), pyver) + list(extra_pins)
    fill_wheelhouse(python, pins, house)
    target = [f"mapless[{extras}] @ {wheel.as_uri()}", *extra_pins]
    cmd = [*pip(python), "install", *PIP_QUIET, "--no-compile"]
    offline = subprocess.run(
        [*cmd, "--no-index", "--find-links", str(house), *target],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    if offline.returncode == 0:
        return "wheelhouse"
    run([*cmd, "--find-links", str(house), *target], timeout=600)
    return "registry"


def lock_pins(*names: str) -> list[str]:
    """``name==version`` lines for ``names`` from requirements.lock."""
    found = {}
    for line in (REPO / "requirements.lock").read_text().splitlines():
        match = re.match(r"^([A-Za-z0-9_.-]+)==(\S+)$", line)
        if match and match.group(1).lower() in names:
            found[match.group(1).lower()] = line
    missing = set(names) - set(found)
    assert not missing, f"requirements.lock lacks {missing}"
    return [found[n] for n in names]
