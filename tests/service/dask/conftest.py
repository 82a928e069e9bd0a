"""A real Dask cluster (``distributed.LocalCluster``: 2 worker processes of one thread, with
nannies) for the Dask executor's tests, and a lab on it."""

from __future__ import annotations

import pytest

distributed = pytest.importorskip("distributed")

from tests.support.lab import LabServer  # noqa: E402

LIMITS = {"FOAMLAB_MAX_N": "20000", "FOAMLAB_CHECKPOINT_EVERY": "1"}


@pytest.fixture(scope="module")
def cluster():
    c = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                 dashboard_address=None, scheduler_port=0,
                                 worker_dashboard_address=None)
    client = distributed.Client(c, set_as_default=False)
    try:
        yield c, client
    finally:
        client.close()
        c.close()


def dask_lab(data, cluster, **kw) -> LabServer:
    c, _ = cluster
    return LabServer(data, workers=2, env=LIMITS,
                     args=["--executor", "dask", "--scheduler", c.scheduler_address], **kw)
