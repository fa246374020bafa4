"""Fixtures shared by the fleetctl tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.fleetctl.mqtt_broker import Broker


@pytest.fixture(scope="module")
def broker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Broker]:
    """A real mosquitto on 127.0.0.1 (password file, ACL) for the tests of one module."""
    b = Broker(tmp_path_factory.mktemp("mosquitto"))
    b.start()
    yield b
    b.stop()
