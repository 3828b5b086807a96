"""Shared fixtures: a scratch workcell file, replay directories, and the
detector run as its command line (a subprocess, as a lab runs it)."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
sys.path.insert(0, str(HERE))


@pytest.fixture
def cell(tmp_path) -> Path:
    """A copy of the example workcell (cameras `top` and `side`)."""
    path = tmp_path / "workcell.toml"
    shutil.copy(REPO / "examples" / "workcell.toml", path)
    return path


@pytest.fixture(scope="session")
def ros_domain() -> str:
    """A DDS domain of this test run's own, on loopback."""
    domain = str(random.Random(os.getpid()).randrange(100, 200))
    os.environ["ROS_DOMAIN_ID"] = domain
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return domain


def detector(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """`tandem-detector ARGS` to its end: its exit status and output."""
    return subprocess.run(
        [sys.executable, "-m", "tandem_detector.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ),
    )


def spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tandem_detector.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ),
    )
