import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from adapters.process import ONE_THREAD  # noqa: E402

os.environ.update(ONE_THREAD)      # as `python -m workflow` does: in-process runs give a run's digits
# FreeFEM and YADE are required: `make test` installs them first, and a missing solver fails its tests.


@pytest.fixture
def tmp_results(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path
