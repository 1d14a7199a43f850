"""Where the workplace's shared data lives (real KITTI excerpts, bags, golden references).

That folder is never part of the package: the tests, ``tcsfm bench`` and the examples read
it in place. It is looked up as ``$TCSFM_SHARED_DIR``, then ``shared/`` next to the
repository (``../shared`` from a checkout), then ``/work/shared``.
"""

import os
from pathlib import Path
from typing import List, Optional

_REPOSITORY = Path(__file__).resolve().parents[1]


def shared_dir_candidates() -> List[Path]:
    """Return the folders searched, in order (``$TCSFM_SHARED_DIR`` first when set)."""
    candidates = [os.environ.get('TCSFM_SHARED_DIR'), _REPOSITORY.parent / 'shared',
                  '/work/shared']
    return [Path(candidate) for candidate in candidates if candidate]


def find_shared_dir(marker: str = 'reference/README.md') -> Optional[Path]:
    """Return the first candidate folder that holds ``marker`` (a relative path), else None."""
    for candidate in shared_dir_candidates():
        if (candidate / marker).exists():
            return candidate
    return None
