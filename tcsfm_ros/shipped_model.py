"""The shipped model: the one lookup ``vo_node``, ``tcsfm replay`` and ``tcsfm demo`` share.

A model ships as ``models/tcsfm_synthetic.pt`` in the source tree and is installed to
``share/tcsfm_ros/models`` (setup.py data_files). :func:`find_shipped_model` decides which file
a tool uses when no model is given: :data:`SHIPPED_MODEL_NAME` when present, else the first
``*.pt`` in sorted order, in the first folder of :func:`shipped_model_dirs` that has one.
"""

import glob
import os
from pathlib import Path
import sys
from typing import List, Optional

#: The model trained on the synthetic world (config/train_synthetic.yaml).
SHIPPED_MODEL_NAME = 'tcsfm_synthetic.pt'


def shipped_model_dirs() -> List[Path]:
    """Return the folders searched, in order.

    The installed ``share/tcsfm_ros/models`` (through the ament index, when
    ``ament_index_python`` is importable and the package is indexed), the one under the Python
    prefix, then the source checkout's ``models/``.
    """
    folders = []
    try:
        from ament_index_python.packages import get_package_share_directory
        folders.append(Path(get_package_share_directory('tcsfm_ros')) / 'models')
    except Exception:  # noqa: B902 - absent from the wheels, or the package is not indexed
        pass
    folders.append(Path(sys.prefix) / 'share' / 'tcsfm_ros' / 'models')
    folders.append(Path(__file__).resolve().parent.parent / 'models')
    unique = []
    for folder in folders:
        if folder not in unique:
            unique.append(folder)
    return unique


def find_shipped_model(folders: Optional[List[Path]] = None) -> Optional[Path]:
    """Return the shipped model in ``folders`` (default :func:`shipped_model_dirs`), or None."""
    for folder in shipped_model_dirs() if folders is None else folders:
        preferred = Path(folder) / SHIPPED_MODEL_NAME
        if preferred.is_file():
            return preferred
        found = sorted(path for path in glob.glob(os.path.join(str(folder), '*.pt'))
                       if os.path.isfile(path))
        if found:
            return Path(found[0])
    return None


def no_model_message() -> str:
    """Return the error text for a tool that found no model to use."""
    where = ', '.join(str(folder) for folder in shipped_model_dirs())
    return (f'no model given and no shipped model found (looked for {SHIPPED_MODEL_NAME} or '
            f'*.pt in {where})')
