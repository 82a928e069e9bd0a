"""Run fuzzed scenes through the CLI entry point, one after another, in this process.

usage: python _fuzz_driver.py BACKEND CASES.json WORKDIR. Prints one JSON line per case:
``{"case": k, "rc": exit code}`` or ``{"case": k, "error": traceback}`` when an exception
escaped the CLI (a crash). A signal (segfault, abort) kills the process; the caller sees it.
"""

import contextlib
import io
import json
import sys
import traceback
from pathlib import Path

sys.path.insert(0, sys.argv[1])

from foamlab.cli import main  # noqa: E402

cases = json.loads(Path(sys.argv[2]).read_text())
work = Path(sys.argv[3])
for k, scene in enumerate(cases):
    f = work / f"case{k}.json"
    f.write_text(json.dumps(scene))
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            rc = main(["run", str(f), "--out", str(work / f"out{k}"), "--quiet"])
        print(json.dumps({"case": k, "rc": rc}), flush=True)
    except BaseException:  # noqa: BLE001 - any escape from the CLI is a crash to report
        print(json.dumps({"case": k, "error": traceback.format_exc()[-2000:]}), flush=True)
