"""Shared test settings: hypothesis profiles (CI runs the same example counts), and no
zombie Fast DDS shared-memory port in the domains the tests use, and no zombie segment."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

from zo_agent.core import scalar
from zo_field.launch import shm

#: Every ROS_DOMAIN_ID a test may take (the launcher's own ids are cleaned by the launcher).
TEST_DOMAINS = range(100, 233)


def pytest_sessionstart(session: pytest.Session) -> None:
    """Killed processes of earlier sessions leave SHM ports behind that silently eat the
    data of whichever node opens them again (:mod:`zo_field.launch.shm`); the in-process
    node tests do not go through the launcher, so clean every test domain once here."""
    # And every zombie segment: memory that killed participants hold until the host restarts.
    shm.clean_all([*(shm.domain_ports(d) for d in TEST_DOMAINS), shm.HOST_PORTS])
    # Compile the agent's step once (numba caches it) before any test starts node processes,
    # which would otherwise each compile it at the same time on a fresh clone.
    scalar.warm_up()

settings.register_profile(
    "default", deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.load_profile("default")
