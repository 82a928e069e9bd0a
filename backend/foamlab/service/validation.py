"""Bounded validation of untrusted scenes: error lists are capped (the first
:data:`MAX_ERRORS` plus one entry counting the rest), and a scene whose long lists would make
the validator build one error object per bad entry is refused from a cheap scan first, so a
small bad body cannot cost the web process many times its size."""

from __future__ import annotations

import math

from foamlab.scene import Scene, SceneError, load_scene

MAX_ERRORS = 50
MAX_LIST = 10_000  # entries in any list of a scene but initial.positions and initial.radii
MAX_VALUES = 100_000  # values (keys and entries) in a scene outside those two lists
MORE = "(more)"


def capped(errors: list[dict], total: int | None = None, k: int = MAX_ERRORS) -> list[dict]:
    """The first ``k`` of ``errors`` (``{"field", "msg"}``) and, when there were more, one
    entry ``{"field": "(more)", "msg": "<m> more errors not listed (<total> in all)"}``."""
    total = len(errors) if total is None else total
    out = list(errors[:k])
    if total > len(out):
        out.append({"field": MORE, "msg": f"{total - len(out)} more errors not listed "
                                          f"({total} in all)"})
    return out


class ScreenError(ValueError):
    """Errors found by :func:`screen` (already capped), with the total count."""

    def __init__(self, errors: list[dict], total: int):
        self.errors, self.total = errors, total
        super().__init__(f"{total} errors; first: {errors[0]['field']}: {errors[0]['msg']}")


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


class _Found:
    """Bad entries seen by :func:`screen`: the first few, their count, and whether one of
    them alone means the scene is refused before the full validator (a list too long)."""

    def __init__(self):
        self.first: list[dict] = []
        self.count = 0
        self.too_long = False

    def add(self, field: str, msg: str, too_long: bool = False) -> None:
        self.count += 1
        self.too_long |= too_long
        if len(self.first) < MAX_ERRORS:
            self.first.append({"field": field, "msg": msg})


def _scan_initial(init: dict, max_n: int, found: _Found) -> None:
    box = init.get("box")
    dim = len(box) if isinstance(box, list) and len(box) in (2, 3) else None
    for key in ("positions", "radii"):
        vals = init.get(key)
        if not isinstance(vals, list):
            continue
        if len(vals) > max_n:
            found.add(f"initial.{key}", f"has {len(vals)} entries; n: at most {max_n} "
                                        "(FOAMLAB_MAX_N)", too_long=True)
            continue
        for k, v in enumerate(vals):
            if key == "radii":
                if not (_number(v) and v > 0):
                    found.add(f"initial.radii[{k}]", "must be a finite number > 0")
            elif not (isinstance(v, list) and len(v) in (2, 3) and len(v) == (dim or len(v))
                      and all(_number(c) for c in v)):
                found.add(f"initial.positions[{k}]", f"must be {dim or 'dim'} finite numbers")


def screen(data, max_n: int) -> None:
    """Raise :class:`ScreenError` when ``data`` (a parsed scene) has a list longer than
    :data:`MAX_LIST` (``initial.positions``/``radii``: longer than ``max_n``), or more than
    :data:`MAX_ERRORS` bad entries in ``initial.positions``/``radii``. Cheap: one pass, no
    objects per entry; scenes that pass go to the full validator, whose errors are then few."""
    if not isinstance(data, dict):
        return
    found = _Found()
    init = data.get("initial")
    stack = [(k, v) for k, v in data.items() if k != "initial"]
    if isinstance(init, dict):
        _scan_initial(init, max_n, found)
        stack += [(f"initial.{k}", v) for k, v in init.items() if k not in ("positions", "radii")]
    values = len(stack)
    while stack:
        path, v = stack.pop()
        if isinstance(v, dict | list):
            values += len(v)
            if values > MAX_VALUES:
                found.add("(scene)", f"holds more than {MAX_VALUES} values outside "
                                     "initial.positions and initial.radii", too_long=True)
                break
        if isinstance(v, dict):
            stack.extend((f"{path}.{k}", x) for k, x in v.items())
        elif isinstance(v, list):
            if len(v) > MAX_LIST:
                found.add(path, f"has {len(v)} entries; at most {MAX_LIST} are accepted",
                          too_long=True)
                continue
            stack.extend((f"{path}[{k}]", x) for k, x in enumerate(v) if isinstance(x, dict | list))
    if found.too_long or found.count > MAX_ERRORS:
        raise ScreenError(capped(found.first, found.count), found.count)


def checked_scene(data, max_n: int) -> Scene:
    """:func:`foamlab.scene.load_scene` behind :func:`screen`; raises :class:`ScreenError` or
    :class:`SceneError` (whose ``errors`` the caller caps with :func:`capped`)."""
    screen(data, max_n)
    return load_scene(data, max_n=max_n)


def error_list(exc: SceneError | ScreenError, prefix: str = "") -> tuple[list[dict], int]:
    """``(first errors, total count)`` of a failed :func:`checked_scene`, fields prefixed by
    ``prefix`` (``"scene."``: the scene's own ``(scene)`` becomes ``scene``)."""

    def name(loc: str) -> str:
        if not prefix:
            return loc
        return prefix.rstrip(".") if loc == "(scene)" else prefix + loc

    if isinstance(exc, ScreenError):
        first = [e for e in exc.errors if e["field"] != MORE]
        return [{"field": name(e["field"]), "msg": e["msg"]} for e in first], exc.total
    return ([{"field": name(loc), "msg": msg} for loc, msg in exc.errors[:MAX_ERRORS]],
            len(exc.errors))


def scene_errors(exc: SceneError | ScreenError, prefix: str = "") -> list[dict]:
    """The capped ``{"field", "msg"}`` list of a failed :func:`checked_scene`."""
    return capped(*error_list(exc, prefix))
