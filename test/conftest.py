"""Where the tests find the shared test data (real KITTI excerpts, bags, golden references).

That folder is never part of the package, and the package never looks for it: the tests find
it here and pass it to the tools explicitly (``tcsfm bench --data DIR``, ``tcsfm eval --kitti
DIR``). It is ``$TCSFM_SHARED_DIR`` when that is set, else ``shared/`` next to the repository
(``../shared`` from a checkout). Tests take it from the :func:`shared_data_dir` fixture, or
from :func:`shared_dir` (``test/core/reference.py`` re-exports it for module-level paths).

``inference.backend: auto`` (the default) resolves to torch in this process's tests, as on a
machine without the backend extras, unless a test is marked ``auto_backend``: an openvino
export and compile per tracker would cost every tracker test start-up time, and the
network-level goldens are torch's. The backends' own numerics, and ``auto`` choosing openvino,
are tested in ``test/core/test_backends.py`` (marked); the ``tcsfm`` and ``vo_node`` processes
the tests start run the real default. The backend cache (``inference.cache_dir``) of the
session is a temporary folder (``$TCSFM_CACHE_DIR``), never the user's.
"""

import os
from pathlib import Path
from typing import List, Optional

import pytest

# What ``auto`` tries in the package, kept before the session fixture empties it.
from tcsfm_ros.core.backends import AUTO_ORDER as _REAL_AUTO_ORDER

#: The environment variable that names the shared folder.
SHARED_DIR_VARIABLE = 'TCSFM_SHARED_DIR'
#: A file every complete shared folder holds.
SHARED_DIR_MARKER = 'reference/README.md'
_REPOSITORY = Path(__file__).resolve().parents[1]


def shared_dir_candidates() -> List[Path]:
    """Return the folders searched, in order (``$TCSFM_SHARED_DIR`` first when set)."""
    candidates = [os.environ.get(SHARED_DIR_VARIABLE), _REPOSITORY.parent / 'shared']
    return [Path(candidate) for candidate in candidates if candidate]


def find_shared_dir(marker: str = SHARED_DIR_MARKER) -> Optional[Path]:
    """Return the first candidate folder that holds ``marker`` (a relative path), else None."""
    for candidate in shared_dir_candidates():
        if (candidate / marker).exists():
            return candidate
    return None


def shared_dir() -> Path:
    """Return the shared data folder; raise ``FileNotFoundError`` naming what was tried."""
    found = find_shared_dir()
    if found is None:
        raise FileNotFoundError(f'shared data not found: set {SHARED_DIR_VARIABLE} to the '
                                'folder holding reference/ and data/ (tried '
                                f'{[str(c) for c in shared_dir_candidates()]})')
    return found


@pytest.fixture(scope='session')
def shared_data_dir() -> Path:
    """Return the shared data folder (``reference/``, ``data/``): :func:`shared_dir`."""
    return shared_dir()


@pytest.fixture(scope='session', autouse=True)
def _backend_cache_in_a_session_folder(tmp_path_factory):
    """Point the backend cache (``inference.cache_dir: ''``) at a folder of this session.

    Trackers that name a backend, and the ``tcsfm`` and ``vo_node`` processes the tests start
    (they inherit the environment), then never write into the user's own cache folder.
    """
    from tcsfm_ros.core.backend_cache import CACHE_DIR_VARIABLE
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(CACHE_DIR_VARIABLE, str(tmp_path_factory.mktemp('backend_cache')))
        yield


@pytest.fixture(scope='session', autouse=True)
def _auto_backend_is_torch_here():
    """Make ``inference.backend: auto`` torch for the session (module fixtures included)."""
    from tcsfm_ros.core import backends
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(backends, 'AUTO_ORDER', ())
        yield


@pytest.fixture(autouse=True)
def _auto_backend_where_marked(request, monkeypatch):
    """Give a test marked ``auto_backend`` the package's ``AUTO_ORDER`` (openvino first)."""
    if request.node.get_closest_marker('auto_backend') is not None:
        from tcsfm_ros.core import backends
        monkeypatch.setattr(backends, 'AUTO_ORDER', _REAL_AUTO_ORDER)
