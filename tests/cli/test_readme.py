"""The README's Python snippet runs as written (it once used an undefined ``scene``)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.support.lab import small_scene

README = Path(__file__).resolve().parents[2] / "README.md"


def blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), flags=re.S)


@pytest.mark.timeout(120)
def test_readme_python_snippet_runs(capsys, monkeypatch):
    """As written, on a smaller quick scene (half the bubbles) to keep it short."""
    import foamlab

    small = small_scene(probes={"gstar": {"at_t_star": [1], "damping": "contact",
                                          "omega": {"min": 1e-3, "max": 1, "points": 8}}})
    monkeypatch.setattr(foamlab.presets, "get_preset", lambda name: small)
    (code,) = [b for b in blocks("python") if "foamlab.run(" in b]
    env: dict = {}
    exec(compile(code, "README.md", "exec"), env)  # noqa: S102 - the README's own snippet
    res = env["res"]
    assert res.series["N"][-1] < res.series["N"][0] and res.gstar
    assert "series" in capsys.readouterr().out  # the stream loop saw frames
