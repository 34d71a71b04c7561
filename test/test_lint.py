"""Lint as ament_flake8 and ament_pep257 do on Jazzy, with ruff set to the same rules."""

from pathlib import Path
import shutil
import subprocess

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.linter
def test_ruff_flake8_and_pep257_rules():
    ruff = shutil.which('ruff')
    assert ruff, 'ruff is a pinned test requirement; run the tests through scripts/test'
    result = subprocess.run(
        [ruff, 'check', '--no-cache', '--config', str(ROOT / 'ruff.toml'), str(ROOT)],
        capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
