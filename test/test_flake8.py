"""ament_flake8 over the whole package."""

import os

from ament_flake8.main import main_with_errors
import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# ament_flake8 hands flake8 its own --config, so a [flake8] section in setup.cfg is only read
# when named: setup.cfg repeats ament's settings and adds the first-party package name and the
# excluded folders. Folders starting with '.' or '_' (.venv, __pycache__) ament_flake8 skips.
CONFIG = os.path.join(REPO_ROOT, 'setup.cfg')


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(monkeypatch):
    monkeypatch.chdir(REPO_ROOT)
    rc, errors = main_with_errors(argv=['--config', CONFIG])
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + '\n'.join(errors)
