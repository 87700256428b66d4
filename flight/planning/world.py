"""Worlds: a bounding box plus axis-aligned boxes (blocks) that the vehicle must not touch.

Frame and units: ENU world frame, z up, metres.  Every box is written as its
*extents* ``[xmin, xmax, ymin, ymax, zmin, zmax]``, the order the MEAM 620 /
RotorPy world files use.

Two file forms load into the same :class:`World` (:func:`world_from_mapping`; the files are
read by :func:`flight.files.load_world`):

Our YAML form (``missions/worlds/*.yaml``)::

    name: window                       # optional, defaults to the file stem
    description: a wall with a window  # optional
    bounds_m: [-3, 3, -3, 3, 0, 3]
    blocks:
      - extents_m: [-0.1, 0.1, -3, 3, 0, 1.0]
        color: [0.5, 0.5, 0.5]         # optional, RGB in [0, 1]
      - [-0.1, 0.1, -3, -0.5, 1.0, 3]  # a bare list of extents is accepted too

The MEAM 620 / RotorPy JSON form, read unchanged::

    {"bounds": {"extents": [xmin, xmax, ymin, ymax, zmin, zmax]},
     "blocks": [{"extents": [...], "color": [r, g, b]}, ...]}

Other top-level keys of the JSON form (``start``, ``goal``, ``resolution``,
``margin``, ``features``...) belong to other tools and are ignored, so the
field's existing maps load as they are; inside ``bounds`` and a block, an unknown
key is an error.  Our own YAML form rejects unknown keys everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flight.errors import ConfigError

__all__ = [
    "Block",
    "Extents",
    "World",
    "world_from_mapping",
]

Extents = tuple[float, float, float, float, float, float]
"""``(xmin, xmax, ymin, ymax, zmin, zmax)`` of an axis-aligned box, ENU, m."""

_YAML_KEYS = {"name", "description", "bounds_m", "blocks"}
_YAML_BLOCK_KEYS = {"extents_m", "color"}
_JSON_BLOCK_KEYS = {"extents", "color"}


@dataclass(frozen=True, slots=True)
class Block:
    """One axis-aligned obstacle box.

    Attributes
    ----------
    extents_m:
        ``(xmin, xmax, ymin, ymax, zmin, zmax)``, ENU, m; each min below its max.
    color_rgb:
        Display colour, RGB in [0, 1], or ``None`` when the file gave none.
    """

    extents_m: Extents
    color_rgb: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class World:
    """A flight volume and the obstacle boxes inside it.

    Attributes
    ----------
    bounds_m:
        ``(xmin, xmax, ymin, ymax, zmin, zmax)`` of the flyable volume, ENU, m.
        The planner treats its faces as walls.
    blocks:
        Obstacle boxes.  They may reach past the bounds; only the part inside matters.
    name:
        Short name, for messages and logs.
    description:
        Free text from the file.
    """

    bounds_m: Extents
    blocks: tuple[Block, ...] = ()
    name: str = "world"
    description: str = ""

    @classmethod
    def empty(cls, bounds_m: Sequence[float], name: str = "empty") -> World:
        """A world with no blocks inside ``bounds_m`` (six numbers, m)."""
        return cls(bounds_m=_checked_extents("<code>", "bounds_m", bounds_m), name=name)

    def blocks_array(self) -> NDArray[np.float64]:
        """``(K, 6)`` block extents, m, one row per block (``(0, 6)`` when there are none)."""
        if not self.blocks:
            return np.zeros((0, 6))
        return np.array([b.extents_m for b in self.blocks], dtype=float)

    def contains(self, points_m: ArrayLike) -> NDArray[np.bool_]:
        """Whether each ENU point lies inside the bounds (faces included).

        ``points_m`` is ``(3,)`` or ``(M, 3)``; the result is ``()`` or ``(M,)``.
        """
        p = np.asarray(points_m, dtype=float)
        lo = np.array(self.bounds_m[0::2])
        hi = np.array(self.bounds_m[1::2])
        inside: NDArray[np.bool_] = np.all((p >= lo) & (p <= hi), axis=-1)
        return inside

    def distance_to_blocks_m(self, points_m: ArrayLike) -> NDArray[np.float64]:
        """Euclidean distance from each point to the nearest block, m (0 inside a block).

        ``points_m`` is ``(3,)`` or ``(M, 3)``; the result is ``()`` or ``(M,)``,
        ``inf`` when the world has no blocks.
        """
        p = np.asarray(points_m, dtype=float)
        boxes = self.blocks_array()
        if boxes.shape[0] == 0:
            return np.full(p.shape[:-1], np.inf)
        gap = np.maximum(np.maximum(boxes[:, 0::2] - p[..., None, :], 0.0), p[..., None, :] - boxes[:, 1::2])
        result: NDArray[np.float64] = np.sqrt(np.min(np.sum(gap * gap, axis=-1), axis=-1)).astype(np.float64)
        return result

    def to_rotorpy_dict(self) -> dict[str, Any]:
        """This world in the MEAM 620 / RotorPy JSON form (``json.dump`` it to write a file)."""
        blocks: list[dict[str, Any]] = []
        for b in self.blocks:
            entry: dict[str, Any] = {"extents": list(b.extents_m)}
            if b.color_rgb is not None:
                entry["color"] = list(b.color_rgb)
            blocks.append(entry)
        return {"bounds": {"extents": list(self.bounds_m)}, "blocks": blocks}


def world_from_mapping(data: Mapping[str, Any], source: str, *, default_name: str = "world") -> World:
    """Build a world from an already-parsed mapping in either form; ``source`` names it in errors.

    The RotorPy form is recognised by its ``bounds: {extents: [...]}`` key, ours by ``bounds_m``.
    """
    if "bounds" in data:
        return _from_rotorpy(data, source, default_name)
    unknown = sorted(set(data) - _YAML_KEYS)
    if unknown:
        raise ConfigError(
            source, unknown[0], "unknown field", f"remove it; a world has {', '.join(sorted(_YAML_KEYS))}"
        )
    if "bounds_m" not in data:
        raise ConfigError(
            source, "bounds_m", "missing field", "add bounds_m: [xmin, xmax, ymin, ymax, zmin, zmax] in metres"
        )
    bounds = _checked_extents(source, "bounds_m", data["bounds_m"])
    raw_blocks = data.get("blocks") or []
    if not isinstance(raw_blocks, list):
        raise ConfigError(source, "blocks", f"expected a list, got {raw_blocks!r}", "write blocks: [- extents_m: [...]]")
    blocks = []
    for i, entry in enumerate(raw_blocks):
        field = f"blocks[{i}]"
        if isinstance(entry, Mapping):
            unknown = sorted(set(entry) - _YAML_BLOCK_KEYS)
            if unknown:
                raise ConfigError(
                    source, f"{field}.{unknown[0]}", "unknown field", "a block has extents_m and optional color"
                )
            if "extents_m" not in entry:
                raise ConfigError(source, f"{field}.extents_m", "missing field", "add extents_m: [xmin, xmax, ...]")
            extents = _checked_extents(source, f"{field}.extents_m", entry["extents_m"])
            color = _checked_color(source, f"{field}.color", entry["color"]) if "color" in entry else None
        else:
            extents = _checked_extents(source, field, entry)
            color = None
        blocks.append(Block(extents, color))
    name = data.get("name", default_name)
    description = data.get("description", "")
    if not isinstance(name, str) or not name:
        raise ConfigError(source, "name", f"expected a non-empty string, got {name!r}", "write name: maze")
    if not isinstance(description, str):
        raise ConfigError(source, "description", f"expected text, got {description!r}", "write description: ...")
    return World(bounds_m=bounds, blocks=tuple(blocks), name=name, description=description)


def _from_rotorpy(data: Mapping[str, Any], source: str, name: str) -> World:
    bounds_entry = data["bounds"]
    if not isinstance(bounds_entry, Mapping) or "extents" not in bounds_entry:
        raise ConfigError(
            source, "bounds", f"expected {{\"extents\": [...]}}, got {bounds_entry!r}",
            'write "bounds": {"extents": [xmin, xmax, ymin, ymax, zmin, zmax]}',
        )
    _reject_unknown(source, "bounds", bounds_entry, {"extents"})
    bounds = _checked_extents(source, "bounds.extents", bounds_entry["extents"])
    raw_blocks = data.get("blocks") or []
    if not isinstance(raw_blocks, list):
        raise ConfigError(source, "blocks", f"expected a list, got {raw_blocks!r}", 'write "blocks": [{"extents": [...]}]')
    blocks = []
    for i, entry in enumerate(raw_blocks):
        field = f"blocks[{i}]"
        if not isinstance(entry, Mapping) or "extents" not in entry:
            raise ConfigError(source, field, f"expected {{\"extents\": [...]}}, got {entry!r}", 'write {"extents": [...], "color": [r, g, b]}')
        _reject_unknown(source, field, entry, _JSON_BLOCK_KEYS)
        extents = _checked_extents(source, f"{field}.extents", entry["extents"])
        color = _checked_color(source, f"{field}.color", entry["color"]) if "color" in entry else None
        blocks.append(Block(extents, color))
    return World(bounds_m=bounds, blocks=tuple(blocks), name=name)


def _reject_unknown(source: str, field: str, entry: Mapping[str, Any], known: set[str]) -> None:
    """Inside a bound or a block the JSON form has no room for other tools' keys: a typo there
    would silently drop a colour or, worse, mean something else."""
    unknown = sorted(str(k) for k in entry if k not in known)
    if unknown:
        raise ConfigError(source, f"{field}.{unknown[0]}", "unknown field", f"remove it; here the keys are {', '.join(sorted(known))}")


def _checked_number(source: str, field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, field, f"expected a number, got {value!r}", "write a plain number in metres")
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(source, field, f"{value!r} is not finite", "write a finite number")
    return number


def _checked_extents(source: str, field: str, value: Any) -> Extents:
    if not isinstance(value, (list, tuple)) or len(value) != 6:
        raise ConfigError(
            source, field, f"expected 6 numbers, got {value!r}", "write [xmin, xmax, ymin, ymax, zmin, zmax] in metres"
        )
    numbers = [_checked_number(source, f"{field}[{i}]", v) for i, v in enumerate(value)]
    for axis, (lo, hi) in zip("xyz", zip(numbers[0::2], numbers[1::2])):
        if not lo < hi:
            raise ConfigError(
                source, field, f"{axis}min {lo} is not below {axis}max {hi}",
                "write [xmin, xmax, ymin, ymax, zmin, zmax] with each min below its max",
            )
    return tuple(numbers)  # type: ignore[return-value]


def _checked_color(source: str, field: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(source, field, f"expected [r, g, b], got {value!r}", "write three numbers in [0, 1]")
    rgb = [_checked_number(source, f"{field}[{i}]", v) for i, v in enumerate(value)]
    if not all(0.0 <= c <= 1.0 for c in rgb):
        raise ConfigError(source, field, f"components must be in [0, 1], got {rgb}", "scale 0-255 colours by 1/255")
    return (rgb[0], rgb[1], rgb[2])
