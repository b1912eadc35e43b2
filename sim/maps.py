"""ROS map_server maps (YAML + PGM/PNG) as simulator worlds.

Follows the map_server / Nav2 ``map_io`` conventions: the YAML gives ``image``,
``resolution`` (m/pixel), ``origin`` [x, y, yaw] of the lower-left pixel, ``negate``,
``occupied_thresh``, ``free_thresh`` and an optional ``mode`` (trinary, scale, raw). Each
pixel becomes an occupancy value: 0 free, 100 occupied, 1..99 a probability (scale mode),
−1 unknown. Only cells whose value is below ``free_thresh`` (in percent) are traversable;
occupied, uncertain and unknown cells are all obstacles, for the LiDAR and for collisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mapless.sim.errors import SimError
from mapless.sim.layout import Layout

MODES = ("trinary", "scale", "raw")


@dataclass(frozen=True)
class OccupancyMap:
    """A map_server map.

    Attributes:
        occupancy: int8 grid, rows from the bottom (row 0 = lowest y), values −1 (unknown),
            0 (free) .. 100 (occupied).
        resolution: metres per cell.
        origin: world (x, y, yaw) of the lower-left corner of cell (0, 0).
        free_thresh, occupied_thresh, negate, mode: as in the YAML.
        source: the YAML path.
    """

    occupancy: npt.NDArray[np.int8]
    resolution: float
    origin: tuple[float, float, float]
    free_thresh: float
    occupied_thresh: float
    negate: bool
    mode: str
    source: str = ""

    @property
    def traversable(self) -> npt.NDArray[np.bool_]:
        """True where a robot may be: known free space.

        trinary / scale: cells whose value is 0 (p < free_thresh); raw: values in
        [0, free_thresh·100). Occupied, uncertain and unknown cells are not traversable.
        """
        occ = self.occupancy.astype(np.int16)
        if self.mode == "raw":
            return np.asarray((occ >= 0) & (occ < self.free_thresh * 100.0), dtype=bool)
        return np.asarray(occ == 0, dtype=bool)

    @property
    def size_m(self) -> tuple[float, float]:
        h, w = self.occupancy.shape
        return w * self.resolution, h * self.resolution


def _parse_yaml(text: str, path: str) -> dict[str, Any]:
    try:
        import yaml  # PyYAML, if installed
    except ImportError:
        data: Any = _tiny_yaml(text, path)
    else:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" line {mark.line + 1}" if mark is not None else ""
            problem = getattr(exc, "problem", None) or type(exc).__name__
            raise SimError(f"map YAML {path!r}{where}: not valid YAML ({problem})") from None
    if not isinstance(data, dict):
        raise SimError(f"map YAML {path!r} must be a mapping of keys to values")
    return data


def _tiny_yaml(text: str, path: str) -> dict[str, Any]:
    """The flat `key: value` subset map YAMLs use (numbers, strings, [a, b, c] lists)."""
    out: dict[str, Any] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if ":" not in line:
            raise SimError(f"map YAML {path!r} line {lineno}: expected 'key: value', got {raw!r}")
        key, value = (s.strip() for s in line.split(":", 1))
        out[key] = _scalar(value)
    return out


def _scalar(value: str) -> Any:
    if value.startswith("[") and value.endswith("]"):
        return [_scalar(v.strip()) for v in value[1:-1].split(",") if v.strip()]
    if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
        return value[1:-1]
    low = value.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(value)
    except ValueError:
        pass
    try:
        return float(value)
    except ValueError:
        return value


def pixels_to_occupancy(
    pixels: npt.NDArray[Any],
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
    mode: str,
    alpha: npt.NDArray[Any] | None = None,
) -> npt.NDArray[np.int8]:
    """map_server's pixel → occupancy rule. ``pixels`` is the brightness on a 0..255 scale
    (fractional for 16-bit images), image row order; ``alpha`` (scale mode) marks
    non-opaque pixels unknown."""
    if mode not in MODES:
        raise SimError(f"map mode must be one of {MODES}, got {mode!r}")
    v = np.asarray(pixels, dtype=np.float64)
    occ = np.full(v.shape, -1, dtype=np.int16)
    if mode == "raw":
        # raw: the value itself (0..100), whatever negate says; anything above is unknown
        raw = np.rint(v).astype(np.int16)
        occ = np.where(raw <= 100, raw, -1).astype(np.int16)
    else:
        p = v / 255.0 if negate else (255.0 - v) / 255.0
        occ[p > occupied_thresh] = 100
        occ[p < free_thresh] = 0
        if mode == "scale":
            mid = (p >= free_thresh) & (p <= occupied_thresh)
            scaled = 99.0 * (p - free_thresh) / max(occupied_thresh - free_thresh, 1e-9)
            occ[mid] = np.clip(np.rint(scaled[mid]), 1, 99).astype(np.int16)
            if alpha is not None:
                occ[np.asarray(alpha) < 255] = -1
    return occ.astype(np.int8)


#: PIL modes of 16-bit greyscale images (PGM with maxval > 255, 16-bit PNG).
_MODES_16BIT = ("I;16", "I;16B", "I;16L", "I;16N", "I")


def read_map_image(
    image: Path, mode: str
) -> tuple[npt.NDArray[np.float64], npt.NDArray[Any] | None]:
    """Brightness of every pixel on a 0..255 scale (image row order) and, for images with
    an alpha channel, the alpha (0..255).

    As map_server does: the mean of the colour channels; 16-bit greyscale divided by
    65535 (so a 16-bit and an 8-bit image of the same picture give the same map); in
    trinary mode an alpha channel is averaged in with the colours.

    Raises:
        SimError: the file is not an image PIL can read, or has an unsupported pixel type.
    """
    from PIL import Image

    try:
        with Image.open(image) as img:
            img.load()
            kind = img.mode
            if kind in _MODES_16BIT:
                grey = np.asarray(img, dtype=np.float64) * (255.0 / 65535.0)
                return grey, None
            if kind == "P":
                pixels = img.convert("RGBA" if "transparency" in img.info else "RGB")
            elif kind in ("1", "L"):
                pixels = img.convert("L")
            elif kind in ("LA", "La", "PA", "RGBa"):
                pixels = img.convert("RGBA")
            elif kind in ("RGB", "RGBA"):
                pixels = img
            else:
                raise SimError(
                    f"map image {str(image)!r}: pixel type {kind!r} is not supported "
                    "(use 8- or 16-bit greyscale, RGB or RGBA)"
                )
            arr = np.asarray(pixels, dtype=np.float64)
    except OSError as exc:
        raise SimError(f"map image {str(image)!r} cannot be read: {exc}") from None
    if arr.ndim == 2:
        return arr, None
    colour = arr[..., :3].mean(axis=2)
    if arr.shape[2] < 4:
        return colour, None
    alpha = arr[..., 3]
    if mode == "trinary":
        return (arr[..., :3].sum(axis=2) + alpha) / 4.0, alpha
    return colour, alpha


def _field(data: dict[str, Any], key: str, path: Path, default: Any = None) -> float:
    """A numeric YAML field as a float, or a one-line SimError naming the file and field."""
    value = data.get(key, default)
    if value is None:
        raise SimError(f"map YAML {str(path)!r} has no {key!r} field (map_server requires it)")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SimError(f"map YAML {str(path)!r}: {key} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise SimError(f"map YAML {str(path)!r}: {key} must be finite, got {value!r}")
    return out


def load_map_yaml(path: str | Path) -> OccupancyMap:
    """Read a map_server YAML and its image (PGM, PNG or any format PIL reads; 8 or 16 bit).

    Raises:
        SimError: missing file or field, a field of the wrong type, unsupported mode,
            unreadable image. The message is one line naming the file and the field.
    """
    p = Path(path)
    if not p.is_file():
        raise SimError(f"map YAML {str(p)!r} does not exist")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SimError(f"map YAML {str(p)!r} cannot be read: {exc}") from None
    data = _parse_yaml(text, str(p))
    if "image" not in data:
        raise SimError(f"map YAML {str(p)!r} has no 'image' field (map_server requires it)")
    if not isinstance(data["image"], str) or not data["image"]:
        raise SimError(f"map YAML {str(p)!r}: image must be a file name, got {data['image']!r}")
    image = Path(data["image"])
    if not image.is_absolute():
        image = p.parent / image
    if not image.is_file():
        raise SimError(f"map YAML {str(p)!r} names image {str(image)!r}, which does not exist")
    resolution = _field(data, "resolution", p)
    if resolution <= 0:
        raise SimError(f"map YAML {str(p)!r}: resolution must be > 0, got {resolution!r}")
    if "origin" not in data:
        raise SimError(f"map YAML {str(p)!r} has no 'origin' field (map_server requires it)")
    origin = data["origin"]
    if not (isinstance(origin, list) and len(origin) == 3):
        raise SimError(f"map YAML {str(p)!r}: origin must be [x, y, yaw], got {origin!r}")
    ox, oy, oyaw = (_field({"origin": v}, "origin", p) for v in origin)
    mode = data.get("mode", "trinary")
    if mode not in MODES:
        raise SimError(f"map YAML {str(p)!r}: mode must be one of {MODES}, got {mode!r}")
    negate_value = data.get("negate", 0)
    if negate_value not in (0, 1, True, False):
        raise SimError(f"map YAML {str(p)!r}: negate must be 0 or 1, got {negate_value!r}")
    negate = bool(negate_value)
    occupied = _field(data, "occupied_thresh", p, 0.65)
    free = _field(data, "free_thresh", p, 0.196)
    if not (0 <= free < occupied <= 1):
        raise SimError(
            f"map YAML {str(p)!r}: need 0 <= free_thresh < occupied_thresh <= 1, got "
            f"free_thresh {free}, occupied_thresh {occupied}"
        )
    grey, alpha = read_map_image(image, mode)
    if mode != "scale":
        alpha = None
    occ = pixels_to_occupancy(grey, negate, occupied, free, mode, alpha)
    return OccupancyMap(
        occupancy=np.ascontiguousarray(occ[::-1]),
        resolution=resolution,
        origin=(ox, oy, oyaw),
        free_thresh=free,
        occupied_thresh=occupied,
        negate=negate,
        mode=mode,
        source=str(p),
    )


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int, int]]:
    """(row, start, stop) of horizontal runs of True in a 2-D mask (stop exclusive)."""
    h, w = mask.shape
    padded = np.zeros((h, w + 2), dtype=np.int8)
    padded[:, 1:-1] = mask
    diff = np.diff(padded, axis=1)
    rs, cs = np.nonzero(diff == 1)
    _re, ce = np.nonzero(diff == -1)
    return list(zip(rs.tolist(), cs.tolist(), ce.tolist(), strict=True)) if rs.size else []


def grid_edges(
    traversable: npt.NDArray[np.bool_], origin: tuple[float, float], res: float
) -> npt.NDArray[np.float64]:
    """One-sided boundary edges between free and blocked cells, merged into straight runs.

    Outside the grid counts as blocked. Each edge has the free cell on its right.
    """
    free = traversable
    h, w = free.shape
    blocked = np.ones((h + 2, w + 2), dtype=bool)
    blocked[1:-1, 1:-1] = ~free
    f = ~blocked
    ox, oy = origin
    out: list[tuple[float, float, float, float]] = []
    # free cell with blocked cell above: edge on the cell's top, free below -> direction +x
    above = f[1:-1, 1:-1] & blocked[2:, 1:-1]
    for r, c0, c1 in _runs(above):
        y = oy + (r + 1) * res
        out.append((ox + c0 * res, y, ox + c1 * res, y))
    below = f[1:-1, 1:-1] & blocked[:-2, 1:-1]
    for r, c0, c1 in _runs(below):
        y = oy + r * res
        out.append((ox + c1 * res, y, ox + c0 * res, y))
    right = (f[1:-1, 1:-1] & blocked[1:-1, 2:]).T  # rows = columns
    for c, r0, r1 in _runs(right):
        x = ox + (c + 1) * res
        out.append((x, oy + r1 * res, x, oy + r0 * res))
    left = (f[1:-1, 1:-1] & blocked[1:-1, :-2]).T
    for c, r0, r1 in _runs(left):
        x = ox + c * res
        out.append((x, oy + r0 * res, x, oy + r1 * res))
    return np.asarray(out, dtype=np.float64).reshape(-1, 4)


def map_layout(occ_map: OccupancyMap, name: str | None = None) -> Layout:
    """A :class:`Layout` whose obstacles are all non-traversable cells of the map.

    The layout is in the map image's own frame: cell (0, 0)'s lower-left corner at the
    origin's (x, y), rows along +y, columns along +x. A non-zero origin yaw (the map frame
    rotated against the image) is kept in ``map_frame``: the policy sees only relative
    geometry, and :meth:`Layout.from_map_frame` turns poses given in the map frame (fixed
    starts and goals) into the layout. The grid is cropped to the known free space (plus one
    cell), so large unknown areas outside a building cost nothing; outside the grid counts
    as blocked, so the geometry is the same.
    """
    free_full = occ_map.traversable
    if not free_full.any():
        raise SimError(f"map {occ_map.source!r} has no free cell (check negate and thresholds)")
    ox, oy, oyaw = occ_map.origin
    res = occ_map.resolution
    rows = np.flatnonzero(free_full.any(axis=1))
    cols = np.flatnonzero(free_full.any(axis=0))
    h_full, w_full = free_full.shape
    r0, r1 = max(int(rows[0]) - 1, 0), min(int(rows[-1]) + 2, h_full)
    c0, c1 = max(int(cols[0]) - 1, 0), min(int(cols[-1]) + 2, w_full)
    free = np.ascontiguousarray(free_full[r0:r1, c0:c1])
    gx, gy = ox + c0 * res, oy + r0 * res
    h, w = free.shape
    return Layout(
        name=name or Path(occ_map.source).stem or "map",
        bounds=(gx, gy, gx + w * res, gy + h * res),
        edges=grid_edges(free, (gx, gy), res),
        edges_are_collision=True,
        free=free,
        grid_origin=(gx, gy),
        grid_res=res,
        map_frame=(ox, oy, oyaw),
    )
