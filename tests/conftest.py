import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs"


def run_ekt(*args, cwd=None):
    """Run the CLI as a user would (python -m keeps it independent of PATH)."""
    return subprocess.run([sys.executable, "-m", "ekt_transient", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


@pytest.fixture
def ekt():
    return run_ekt
