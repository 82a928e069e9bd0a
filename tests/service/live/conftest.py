"""A shared lab (2 workers, small limits) for the service tests; tests that restart or need
other settings start their own."""

from __future__ import annotations

import pytest

from tests.support.lab import LabServer

LIMITS = {"FOAMLAB_MAX_N": "20000", "FOAMLAB_MAX_BODY_BYTES": str(2 * 2**20)}


@pytest.fixture(scope="session")
def lab(tmp_path_factory):
    server = LabServer(tmp_path_factory.mktemp("lab") / "data", workers=2, env=LIMITS).start()
    yield server
    server.stop()


@pytest.fixture()
def http(lab):
    with lab.client() as c:
        yield c
