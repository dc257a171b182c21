"""Fixtures of the bindings' tests: the command line they are compared with, a demo
recording, the shared measured trace. Nothing here skips: what is missing fails the run."""

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared"


def cli_path() -> Path:
    path = Path(os.environ.get("FRICTIOND", ROOT / "target" / "release" / "frictiond"))
    if not os.access(path, os.X_OK):
        raise RuntimeError(f"{path}: the frictiond binary is missing: cargo build --release")
    return path


def cli_status(*args, cwd=None) -> subprocess.CompletedProcess:
    """Runs the command line, whatever its exit status."""
    return subprocess.run([str(cli_path()), *map(str, args)], cwd=cwd, capture_output=True, text=True)


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    """Runs the command line; fails the test with its stderr when it fails."""
    p = cli_status(*args, cwd=cwd)
    if p.returncode != 0:
        raise AssertionError(f"frictiond {' '.join(map(str, args))} exited {p.returncode}:\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def cli() -> Path:
    return cli_path()


@pytest.fixture(scope="session")
def recording(tmp_path_factory) -> Path:
    """A 10 s demo recording (the golden files' input)."""
    d = tmp_path_factory.mktemp("demo")
    run_cli("demo", "--fast", "--duration-s", "10", "--record-dir", d / "rec")
    return d / "rec" / "demo-0001.mcap"


@pytest.fixture(scope="session")
def yanmar():
    """The shared fired single-cylinder trace and its config."""
    trace = SHARED / "data" / "yanmar-l100v-fired-1800rpm-18nm.txt"
    if not trace.is_file():
        raise RuntimeError(f"{trace} is missing: the tests need ../shared beside the checkout")
    return trace, ROOT / "config" / "yanmar-l100v.toml"
