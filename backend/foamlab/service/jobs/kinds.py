"""The job kinds: one entry per kind, read by the worker (its runner), the recorder (which
frames are stored once per index), the manager (what a restart does), the schemas (the kind
names) and the routes (which result links a job has). A new kind (a parameter sweep, say) is
one more entry here, a runner in :mod:`.runners` and, if it has results of its own, a route.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from . import runners


@dataclass(frozen=True)
class JobKind:
    name: str
    noun: str  # what a job of this kind is called in messages
    summary: str  # what a job of this kind is (the API's description of ``kind``)
    runner: Callable  # runner(task, emit, should_stop), see :mod:`.runners`
    # frame kinds stored once per ``index`` (key ``<kind>:<index>``): a rerun after a restart
    # regenerates them with the same indices and the stored ones are kept
    indexed: tuple[str, ...]
    # after a server restart: "checkpoint" resumes from the last checkpoint (from the start
    # when there is none); "start" runs the job again from the start
    restart: Literal["checkpoint", "start"]
    links: tuple[str, ...]  # result resources: /api/jobs/{id}/<link>


KINDS: dict[str, JobKind] = {k.name: k for k in (
    JobKind("run", noun="run", summary="a scene", runner=runners.run_scene,
            indexed=("series", "gstar", "stage"), restart="checkpoint",
            links=("series", "snapshots", "gstar", "archive")),
    JobKind("accuracy", noun="accuracy study",
            summary="a work-precision study of the scene; rows at links.accuracy",
            runner=runners.run_study, indexed=("accuracy",), restart="start",
            links=("accuracy",)),
)}


def kind_of(job: dict) -> JobKind:
    """The kind of a stored job row."""
    return KINDS[job["kind"]]
