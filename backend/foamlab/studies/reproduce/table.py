"""The claims table as Markdown (``DIR/claims.md``, written by ``foamlab reproduce``).

One row per claim: the claim, the paper's value, ours (mean ± standard error, per φ where the
claim is per φ, with the seed count), and the verdict. Everything comes from the claims list
of ``summary.json`` / ``claims.json``; redraw it from a finished study with

    python -m foamlab.studies.reproduce.table DIR/claims.json
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

VERDICT = {True: "agree", False: "**disagree**", None: "undecided"}
# keys of an entry of ``ours`` that are bookkeeping, not a measured quantity
_SKIP = {"agree", "phi", "n", "stderr", "value", "combined", "reason", "stderr_rule",
         "n_missing", "window", "n_seeds", "n_points", "n_groups", "phi_c"}


def fmt_num(x, digits: int = 3) -> str:
    """A number in ``digits`` significant digits ('–' for none)."""
    if x is None or isinstance(x, bool):
        return "–" if x is None else str(x)
    if not isinstance(x, int | float):
        return str(x)
    if not math.isfinite(x):
        return "–"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}g}"


def fmt_value(d) -> str:
    """``value ± stderr`` of an entry (its other numbers in brackets when it has no value)."""
    if not isinstance(d, dict):
        return fmt_num(d)
    if "value" in d:
        v = d.get("value")
        if v is None:
            return "no value" + (f" ({d['reason']})" if d.get("reason") else "")
        s = d.get("stderr")
        out = fmt_num(v) + (f" ± {fmt_num(s, 2)}" if isinstance(s, int | float) else "")
        extra = [f"{k} {fmt_num(d[k])}" for k in ("runs_below", "n_runs", "z_min")
                 if k in d and d[k] is not None]
        return out + (f" ({', '.join(extra)})" if extra else "")
    parts = []
    for k, x in d.items():
        if k in _SKIP or x is None:
            continue
        parts.append(f"{k} {fmt_value(x) if isinstance(x, dict) else fmt_num(x)}")
    return "; ".join(parts) if parts else "–"


def fmt_ours(ours) -> str:
    """The ``ours`` cell: per φ entries joined by '<br>', each with its seed count."""
    if isinstance(ours, list):
        if not ours:
            return "not measured"
        cells = []
        for e in ours:
            head = f"φ = {fmt_num(e.get('phi'))}: " if isinstance(e, dict) and "phi" in e else ""
            n = f" (n = {e['n']})" if isinstance(e, dict) and e.get("n") else ""
            cells.append(head + fmt_value(e) + n)
        return "<br>".join(cells)
    if isinstance(ours, dict):
        n = ours.get("n") or ours.get("n_seeds")
        head = f"φ = {fmt_num(ours['phi'])}: " if "phi" in ours else ""
        return head + fmt_value(ours) + (f" (n = {n})" if n else "")
    return fmt_num(ours)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def claims_markdown(claims: list[dict]) -> str:
    """The claims as a Markdown table (claim, paper, ours, verdict, note)."""
    rows = ["| claim | paper | ours | verdict | note |", "|---|---|---|---|---|"]
    for c in claims:
        paper = c.get("paper")
        paper = (", ".join(f"{k} {fmt_num(v)}" for k, v in paper.items())
                 if isinstance(paper, dict) else fmt_num(paper))
        rows.append("| " + " | ".join(_cell(x) for x in (
            f"{c.get('claim', '')} (`{c.get('id', '')}`)", paper, fmt_ours(c.get("ours")),
            VERDICT.get(c.get("agree"), str(c.get("agree"))), c.get("note") or "")) + " |")
    n = {v: sum(c.get("agree") is v for c in claims) for v in (True, False, None)}
    rows.append("")
    rows.append(f"{len(claims)} claims: {n[True]} agree, {n[False]} disagree, "
                f"{n[None]} undecided.")
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m foamlab.studies.reproduce.table DIR/claims.json "
              "(or DIR/summary.json, or DIR)", file=sys.stderr)
        return 2
    p = Path(args[0])
    if p.is_dir():
        p = p / "claims.json"
    try:
        doc = json.loads(p.read_text())
    except OSError as exc:
        print(f"{p}: cannot be read ({exc.strerror or exc})", file=sys.stderr)
        return 2
    except ValueError:
        print(f"{p}: not valid JSON", file=sys.stderr)
        return 2
    claims = doc.get("claims") if isinstance(doc, dict) else None
    if not isinstance(claims, list):
        print(f"{p}: has no 'claims' list (a claims.json or summary.json of foamlab "
              "reproduce)", file=sys.stderr)
        return 2
    sys.stdout.write(claims_markdown(claims))
    return 0


if __name__ == "__main__":  # pragma: no cover - command line
    raise SystemExit(main())
