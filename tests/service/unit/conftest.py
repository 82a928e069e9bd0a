"""In-process tests of the service: ``TestClient(create_app(settings, executor=...))`` with a
fake executor that plays scripted worker messages on a thread (no worker processes, no
engine), so the app, the manager, the recorder and the store are exercised in milliseconds."""

from __future__ import annotations

import pytest

from .fakes import FakeExecutor, lab_client, settings_for


@pytest.fixture()
def fake():
    return FakeExecutor()


@pytest.fixture()
def client(tmp_path, fake):
    with lab_client(settings_for(tmp_path / "data"), fake) as c:
        yield c
