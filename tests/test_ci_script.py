"""`.ci/run` calls `make test` and turns pytest's "no tests collected" (exit 5) into a failure."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _fake_repo(tmp_path: Path, rc: int) -> Path:
    (tmp_path / ".ci").mkdir()
    shutil.copy(ROOT / ".ci" / "run", tmp_path / ".ci" / "run")
    said = "=== no tests ran in 0.01s ===" if rc == 5 else "fake-suite"
    (tmp_path / "Makefile").write_text(f"test:\n\t@echo fake-suite\n\t@echo '{said}'\n\t@exit {rc}\n")
    return tmp_path


@pytest.mark.parametrize("rc, expected", [(0, 0), (1, 2), (2, 2), (5, 1)])  # make reports a failed recipe as 2
def test_exit_codes(tmp_path, rc, expected):
    repo = _fake_repo(tmp_path, rc)
    r = subprocess.run(["bash", str(repo / ".ci" / "run")], capture_output=True, text=True, timeout=60)
    assert "fake-suite" in r.stdout
    assert r.returncode == expected
    assert r.returncode != 0 or rc == 0
    if rc == 5:
        assert "collected no tests" in r.stderr


def test_ci_script_runs_make_test():
    text = (ROOT / ".ci" / "run").read_text()
    assert "make test" in text
