import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
SHARED = ROOT.parent / "shared" / "data"


def fixture(name: str) -> Path:
    return FIXTURES / name


def shared(name: str) -> Path:
    """A file of ../shared/data. Without it a test is skipped, saying so, except under CI (CI=true),
    where the data must be there and its absence fails the test."""
    path = SHARED / name
    if not path.exists():
        message = f"{path} is missing: the shared data must sit beside the repository (../shared/data)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture
def copy_fixture(tmp_path):
    """Copy fixtures into a scratch folder (inputs in tests are copies, checked to stay unchanged)."""
    def _copy(name: str, new_name: str | None = None) -> Path:
        target = tmp_path / "in" / (new_name or name)
        target.parent.mkdir(exist_ok=True)
        shutil.copyfile(fixture(name), target)
        return target
    return _copy


def run_cli(*args, stdin: str | None = None, cwd=None, timeout=600):
    """Run the installed command in a subprocess, as a user would."""
    env = dict(os.environ)
    env.pop("MOCAPFILL_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "mocapfill.cli", *map(str, args)], input=stdin,
                          capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)


def rmse(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.sqrt(np.mean((a - b) ** 2)))
