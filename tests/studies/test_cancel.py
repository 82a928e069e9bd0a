"""A study cancels through the engine's stop path: the running run ends with stop_reason
"cancelled", the study returns the rows finished before (run_study) or raises StudyCancelled
(accuracy_study, for the service's worker)."""

import time

import pytest

from foamlab.studies.accuracy import StudyCancelled, StudyParams, accuracy_study, run_study
from tests.scenes import tiny_coarsening

TINY = tiny_coarsening("cancel scene", n=60)
PARAMS = StudyParams(tols=[1e-3, 1e-4], dts=[0.1], ref_tol=1e-9)


def test_cancel_after_the_first_row_keeps_it():
    rows, stopped_at = [], []

    def should_stop() -> bool:
        if rows and not stopped_at:
            stopped_at.append(time.perf_counter())
        return bool(rows)

    out = run_study(TINY, PARAMS, on_row=lambda i, r: rows.append(r), should_stop=should_stop)
    assert out.cancelled and len(out.rows) == 1 and out.rows[0]["role"] == "reference"
    assert rows == out.rows
    # the second run stopped within a chunk of work (0.25 s) and a poll interval
    assert time.perf_counter() - stopped_at[0] < 2.0


def test_accuracy_study_raises_studycancelled():
    with pytest.raises(StudyCancelled):
        accuracy_study(TINY, tols=[1e-3], dts=[], ref_tol=1e-6, should_stop=lambda: True)


def test_a_stop_asked_between_runs_is_seen_before_the_next_run():
    """The poll the study hands the engine asks ``should_stop`` at most every 0.05 s, but the
    check before each run asks it now: a stop asked just after a row was added (within the
    throttle's interval) never lets the next run start."""
    from foamlab.studies.accuracy.study import _throttled

    calls = []
    answer = [False]

    def should_stop() -> bool:
        calls.append(1)
        return answer[0]

    poll = _throttled(should_stop, every=60.0)
    assert poll() is False and len(calls) == 1
    answer[0] = True
    assert poll() is False and len(calls) == 1      # throttled: the old answer
    assert poll(force=True) is True and len(calls) == 2
    assert poll() is True and len(calls) == 2       # once true, true for good
