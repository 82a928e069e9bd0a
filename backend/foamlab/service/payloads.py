"""The compact snapshot form streamed to clients: base64 of little-endian float32 positions
[n, dim] (row-major) and radii [n], int32 ids [n], plus the small metadata.

A 10^5-bubble 2D snapshot is 1.6 MB this way (2.1 MB as base64) instead of ~6 MB of JSON
numbers; the stream carries at most ``snapshot_interval``-spaced snapshots and the full
float64 arrays stay available at ``/api/jobs/{id}/snapshots/{k}?format=npz``.
:func:`foamlab.client.decode_snapshot` turns it back into arrays.
"""

from __future__ import annotations

import base64
from collections import OrderedDict
from threading import Lock

import numpy as np

from foamlab.io.rundir import dumps

_cache: OrderedDict[tuple, str] = OrderedDict()
_cache_lock = Lock()
_CACHE_ITEMS = 32


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def compact_snapshot(job_id: str, meta: dict, arrays: dict | None, *, inline: bool) -> str:
    """JSON text of a snapshot event; arrays ride inline when ``inline`` (and given)."""
    k = meta["index"]
    key = (job_id, k, inline)
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
            return hit
    out = dict(meta)
    out["url"] = f"/api/jobs/{job_id}/snapshots/{k}"
    if inline and arrays is not None:
        pos = np.asarray(arrays["positions"])
        out.update(
            encoding="base64",
            dtypes={"positions": "<f4", "radii": "<f4", "ids": "<i4"},
            shape=[int(s) for s in pos.shape],
            positions=_b64(pos, "<f4"),
            radii=_b64(arrays["radii"], "<f4"),
            ids=_b64(arrays["ids"], "<i4"),
        )
    text = dumps(out)
    with _cache_lock:
        _cache[key] = text
        while len(_cache) > _CACHE_ITEMS:
            _cache.popitem(last=False)
    return text

