"""ament_pep257 over the whole package."""

import os

from ament_pep257.main import main
import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

EXCLUDES = ['build', 'install', 'log', 'out']

# The ament convention ignores D100-D107, D203, D212 and D404 but still checks D213 and D413,
# which reject numpy-style docstrings (summary on the first line, no blank line after the last
# section), and D406 and D407, which reject Google-style sections ('Returns:'). Both styles
# are accepted here; everything else ament checks stays on.
EXTRA_IGNORES = ['D213', 'D406', 'D407', 'D413']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(REPO_ROOT)
    rc = main(argv=['.', 'test', '--add-ignore', *EXTRA_IGNORES,
                    '--exclude', *EXCLUDES])
    assert rc == 0, 'Found code style errors / warnings'
