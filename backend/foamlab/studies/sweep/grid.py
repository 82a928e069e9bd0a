"""The grid of a sweep: its format, its expansion into points, and the validation of every
point's scene before anything runs.

Format (JSON)::

    {"phi": [0.86, 0.9, 0.95],          an axis: a field and its values (a non-empty list)
     "physics.epsilon": [0.01, 0.05],   dotted paths reach nested fields
     "stages[2].until.t_star": [50],    list entries by index: stages[2] or stages.2
     "zip": {"seed": [1, 2, 3],         one axis whose lists go together, entry by entry
             "radius.cv": [0.1, 0.2, 0.3]}}   (equal lengths); "zip": [{...}, {...}] for several

The points are the Cartesian product of the axes in the order the grid lists them, the last
axis varying fastest (a zip is one axis, placed where its key is). Point ``k`` (from 0) is the
base scene with each field set to its value. Every point's scene is validated by the strict
scene schema (:func:`foamlab.scene.load_scene`) before anything is queued or run; an error is
named by the grid entry that caused it: ``grid.physics.epsilon[2]`` (the third value of that
axis), ``grid.zip.seed[1]``, ``grid.zip[0].seed[1]``; an error of the base scene alone is
``base.<field>``; one that only a combination of values makes is ``points[k].<field>``.

The number of points is bounded: :func:`max_points_limit` (``FOAMLAB_MAX_SWEEP_POINTS``,
default :data:`DEFAULT_MAX_POINTS`), counted before anything is expanded.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

DEFAULT_MAX_POINTS = 1000
MAX_ERRORS = 50
ZIP = "zip"
_SEGMENT = re.compile(r"[a-z_][a-z0-9_]*|\d+")
_PATH = re.compile(r"^[a-z_][a-z0-9_]*(?:\.[a-z_][a-z0-9_]*|\.\d+|\[\d+\])*$")
_LABEL_CHARS = re.compile(r"[^A-Za-z0-9._=+-]+")
LABEL_MAX = 80


def max_points_limit() -> int:
    """The largest number of points a sweep may have (``FOAMLAB_MAX_SWEEP_POINTS``; default
    :data:`DEFAULT_MAX_POINTS`)."""
    try:
        return max(1, int(os.environ.get("FOAMLAB_MAX_SWEEP_POINTS", DEFAULT_MAX_POINTS)))
    except ValueError:
        return DEFAULT_MAX_POINTS


class GridError(ValueError):
    """A bad grid (or a point whose scene is invalid): ``errors`` lists ``(field, reason)``
    with fields as the module docstring names them; ``total`` counts them all (the list holds
    the first :data:`MAX_ERRORS`)."""

    def __init__(self, errors: list[tuple[str, str]], total: int | None = None):
        self.errors = errors[:MAX_ERRORS]
        self.total = len(errors) if total is None else total
        super().__init__("; ".join(f"{f}: {m}" for f, m in self.errors[:5]))


@dataclass(frozen=True)
class Axis:
    """One axis of the product: its fields (one, or several zipped), their values (one list
    per field, equal lengths), and how errors name its entries."""

    fields: tuple[str, ...]
    values: tuple[list, ...]
    where: tuple[str, ...]  # "grid.<field>" or "grid.zip.<field>" / "grid.zip[j].<field>"

    def __len__(self) -> int:
        return len(self.values[0])


@dataclass(frozen=True)
class Point:
    """A point of the sweep: ``index`` (from 0), ``values`` (field -> value, in the grid's
    order), ``label`` (``phi=0.9_seed=2``, safe in a file name) and, per field, the index of
    its value on its axis (``entry``: for error names)."""

    index: int
    values: dict[str, Any]
    label: str
    entry: dict[str, int] = field(default_factory=dict, compare=False)

    @property
    def folder(self) -> str:
        """``<index>-<label>``, the index zero-padded to 3 digits."""
        return f"{self.index:03d}-{self.label}"


def segments(path: str) -> list[str | int]:
    """``"stages[2].until.t_star"`` -> ``["stages", 2, "until", "t_star"]``."""
    return [int(s) if s.isdigit() else s for s in _SEGMENT.findall(path)]


def canonical(path: str) -> str:
    """The path as the scene's errors name fields: ``stages[2].until.t_star``."""
    out = ""
    for s in segments(path):
        out += f"[{s}]" if isinstance(s, int) else ("." if out else "") + s
    return out


def _axes(grid) -> list[Axis]:
    if not isinstance(grid, dict) or not grid:
        raise GridError([("grid", "must be a non-empty object of field -> list of values, "
                                  "e.g. {\"phi\": [0.86, 0.9], \"seed\": [1, 2]}")])
    errs: list[tuple[str, str]] = []
    axes: list[Axis] = []
    seen: dict[str, str] = {}

    def take(where: str, name: str) -> bool:
        if not isinstance(name, str) or not _PATH.match(name):
            errs.append((where, "not a scene field path (lower-case names joined by '.', "
                                "list entries as [k], e.g. physics.epsilon)"))
            return False
        key = canonical(name)
        if key in seen:
            errs.append((where, f"the field is swept twice (also at {seen[key]})"))
            return False
        seen[key] = where
        return True

    def values_ok(where: str, vals) -> bool:
        if not isinstance(vals, list) or not vals:
            errs.append((where, "must be a non-empty list of values"))
            return False
        return True

    for key, val in grid.items():
        if key == ZIP:
            groups = val if isinstance(val, list) else [val]
            for j, group in enumerate(groups):
                zw = f"grid.{ZIP}" if not isinstance(val, list) else f"grid.{ZIP}[{j}]"
                if not isinstance(group, dict) or not group:
                    errs.append((zw, "must be a non-empty object of field -> list of values "
                                     "(the lists go together entry by entry)"))
                    continue
                ok = True
                for name, vals in group.items():
                    ok &= take(f"{zw}.{name}", name) and values_ok(f"{zw}.{name}", vals)
                if not ok:
                    continue
                lengths = {len(v) for v in group.values()}
                if len(lengths) > 1:
                    errs.append((zw, "its lists must have the same length (got " + ", ".join(
                        f"{n}: {len(v)}" for n, v in group.items()) + ")"))
                    continue
                axes.append(Axis(tuple(group), tuple(group.values()),
                                 tuple(f"{zw}.{n}" for n in group)))
        else:
            where = f"grid.{key}"
            if take(where, key) and values_ok(where, val):
                axes.append(Axis((key,), (val,), (where,)))
    for a in axes:
        _repeated_entries(a, errs)
    if errs:
        raise GridError(errs)
    return axes


def _value_key(v):
    """A hashable key equal for equal scene values (1 and 1.0 alike; a boolean is not a
    number; objects and lists by content)."""
    if isinstance(v, bool):
        return ("bool", v)
    if isinstance(v, int | float):
        return ("num", float(v))
    if isinstance(v, str):
        return ("str", v)
    return ("json", json.dumps(v, sort_keys=True, default=str))


def _repeated_entries(a: Axis, errs: list) -> None:
    """An entry of an axis equal to an earlier one (in every field of a zip) would make
    points that are the same scene: the sweep would run it twice and its analysis would count
    the copies as independent seeds."""
    first: dict = {}
    for j in range(len(a.values[0])):
        key = tuple(_value_key(v[j]) for v in a.values)
        i = first.setdefault(key, j)
        if i != j:
            what = (_fmt(a.values[0][j]) if len(a.fields) == 1 else ", ".join(
                f"{f} = {_fmt(v[j])}" for f, v in zip(a.fields, a.values, strict=True)))
            errs.append((f"{a.where[0]}[{j}]", f"repeats entry {i} ({what}): the points "
                         "would be the same scene; the values of an axis must differ"))
            return


def count_points(grid) -> int:
    """The number of points of ``grid`` (raises :class:`GridError` for a bad format)."""
    return math.prod(len(a) for a in _axes(grid))


def _fmt(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int | float | str):
        return str(v) if not isinstance(v, float) else repr(v)
    return json.dumps(v, separators=(",", ":"))


def make_label(values: dict[str, Any]) -> str:
    text = "_".join(f"{k}={_fmt(v)}" for k, v in values.items())
    text = _LABEL_CHARS.sub("_", text).strip("._") or "point"
    return text[:LABEL_MAX]


def expand(grid, *, max_points: int | None = None) -> list[Point]:
    """The points of ``grid`` (format checked; no scene involved). Raises :class:`GridError`
    for a bad format or more than ``max_points`` points (default :func:`max_points_limit`)."""
    limit = max_points_limit() if max_points is None else max_points
    axes = _axes(grid)
    total = math.prod(len(a) for a in axes)
    if total > limit:
        raise GridError([("grid", f"{total} points (" + " x ".join(str(len(a)) for a in axes)
                          + f"); a sweep has at most {limit} (FOAMLAB_MAX_SWEEP_POINTS)")])
    points = []
    for index in range(total):
        rest, picks = index, []
        for a in reversed(axes):  # the last axis varies fastest
            rest, i = divmod(rest, len(a))
            picks.append(i)
        picks.reverse()
        values, entry = {}, {}
        for a, i in zip(axes, picks, strict=True):
            for name, vals in zip(a.fields, a.values, strict=True):
                values[name], entry[name] = vals[i], i
        points.append(Point(index, values, make_label(values), entry))
    return points


def _where(axes: list[Axis]) -> dict[str, str]:
    return {f: w for a in axes for f, w in zip(a.fields, a.where, strict=True)}


def set_field(doc: dict, path: str, value, where: str) -> None:
    """Set ``path`` in the scene document ``doc`` (a validated scene's JSON, every field
    present) to ``value``; an absent optional block (``null``) becomes an object. Raises
    :class:`GridError` naming ``where`` when the path is not a field of the scene."""
    segs = segments(path)
    cur = doc
    done = []
    fresh = False  # inside a block the base left out: its fields are the schema's to check
    for k, s in enumerate(segs):
        last = k == len(segs) - 1
        at = canonical(".".join(str(x) for x in done)) if done else "the scene"
        if isinstance(s, int):
            if not isinstance(cur, list):
                raise GridError([(where, f"{at} is not a list (no entry [{s}])")])
            if s >= len(cur):
                raise GridError([(where, f"{at} has {len(cur)} entries (no entry [{s}])")])
        else:
            if not isinstance(cur, dict):
                raise GridError([(where, f"{at} is not an object (no field {s!r})")])
            if s not in cur and not fresh:
                known = ", ".join(sorted(cur)[:15])
                raise GridError([(where, f"no scene field {s!r} in {at} (known: {known})")])
        if last:
            old = cur[s] if (isinstance(cur, dict) and s in cur) or isinstance(s, int) else None
            cur[s] = _merged(old, value)
            return
        nxt = cur[s]
        if nxt is None:  # an optional block left out of the base: start it
            if isinstance(segs[k + 1], int):
                raise GridError([(where, f"{canonical('.'.join(map(str, done + [s])))} is "
                                         "not set in the base scene (no entries to index)")])
            nxt = cur[s] = {}
            fresh = True
        cur = nxt
        done.append(s)


def _merged(old, value):
    """A grid value set on a field: an object merges into the base's object there, field by
    field and at any depth (``{"physics": [{"epsilon": 0.02}]}`` keeps the base's other
    physics fields); anything else (a number, a list, an object where the base has none)
    replaces it."""
    if isinstance(old, dict) and isinstance(value, dict):
        out = copy.deepcopy(old)
        for k, v in value.items():
            out[k] = _merged(out.get(k), v)
        return out
    return copy.deepcopy(value)


def point_scene(base: dict, point: Point, where: dict[str, str] | None = None) -> dict:
    """The scene document of ``point``: a copy of ``base`` (a validated scene's JSON) with each
    grid field set, named ``<base name> [<label>]`` unless the grid sweeps ``name``."""
    doc = copy.deepcopy(base)
    for name, value in point.values.items():
        set_field(doc, name, value, (where or {}).get(name, f"grid.{name}"))
    if "name" not in {canonical(n) for n in point.values}:
        doc["name"] = f"{doc.get('name', 'scene')} [{point.label}]"[:200]
    return doc


def expand_scenes(base, grid, *, max_points: int | None = None,
                  validate: Callable[[Any], Any] | None = None) -> list[tuple[Point, Any]]:
    """Every point of ``grid`` on ``base`` with its validated scene (``validate(doc)``;
    default :func:`foamlab.scene.load_scene`; it raises :class:`foamlab.scene.SceneError`).
    Raises :class:`GridError` naming every bad field (deduplicated across points) before
    returning anything, so a caller queues all points or none."""
    from foamlab.scene import SceneError, load_scene

    validate = validate or load_scene
    points = expand(grid, max_points=max_points)
    axes = _axes(grid)
    where = _where(axes)
    try:
        base_scene = validate(base)
    except SceneError as exc:
        raise GridError([(f"base.{loc}" if loc != "(scene)" else "base", msg)
                         for loc, msg in exc.errors], len(exc.errors)) from None
    base_doc = base_scene.model_dump(mode="json")
    found: dict[tuple[str, str], None] = {}
    for a in axes:  # every path first, so that each bad one is named (not the first only)
        for name, vals, w in zip(a.fields, a.values, a.where, strict=True):
            try:
                set_field(copy.deepcopy(base_doc), name, vals[0], w)
            except GridError as exc:
                found.update(dict.fromkeys(exc.errors))
    if found:
        raise GridError(list(found))
    out = []
    paths = {name: canonical(name) for name in where}
    for p in points:
        try:
            doc = point_scene(base_doc, p, where)
            out.append((p, validate(doc)))
        except GridError as exc:
            for e in exc.errors:
                found.setdefault(e)
        except SceneError as exc:
            for loc, msg in exc.errors:
                owner = next((n for n, c in paths.items()
                              if loc == c or loc.startswith((c + ".", c + "["))), None)
                if owner is not None:
                    found.setdefault((f"{where[owner]}[{p.entry[owner]}]", msg))
                else:
                    found.setdefault((f"points[{p.index}].{loc}", f"{msg} (point {p.label})"))
        if len(found) > 10 * MAX_ERRORS:
            break
    if found:
        errs = list(found)
        raise GridError(errs, len(errs))
    return out
