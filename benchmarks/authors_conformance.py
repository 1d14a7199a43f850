"""Compare a ``tcsfm replay`` trajectory with the authors' end-to-end golden (KITTI 06 0-20).

Usage (after the two replays of docs/authors.md)::

    python benchmarks/authors_conformance.py GOLDEN.json out/replay/kitti06_0-50 float64 4
    python benchmarks/authors_conformance.py GOLDEN.json out32 float32 1

``GOLDEN.json`` is ``tcsfm_e2e_golden_06.json``. With 4 passes the replay's
``camera.kitti.txt`` is compared with the golden's ``unscaled`` trajectory; with 1 pass with
the golden's pass-1 vectors integrated as the authors' evaluation integrates (``(fwd - inv)/2``,
translation x 30, ``est[i+1] = est[i] exp(v)^-1``). Prints the largest translation (m) and
rotation (rad) difference, relative to the first pose.
"""

import json
import sys

import numpy as np

from tcsfm_ros.core.config import Parameterisation
from tcsfm_ros.core.coupling import integrate_vectors
from tcsfm_ros.evaluation.trajectory import read_kitti


def main(golden_path: str, out: str, dtype: str, passes: int) -> int:
    """Print the differences; return 0."""
    with open(golden_path, encoding='utf-8') as handle:
        golden = json.load(handle)['variants']['jpeg_authors_exact'][dtype]
    if passes == 4:
        rows = np.asarray(golden['trajectories']['unscaled']['trajectory_kitti_3x4_rows'])
        expected = np.tile(np.eye(4), (len(rows), 1, 1))
        expected[:, :3, :4] = rows.reshape(-1, 3, 4)
    else:
        vectors = []
        for pair in golden['egomotion_per_pair']:
            vector = (np.array(pair['xi_fwd_per_pass'][passes - 1])
                      - np.array(pair['xi_inv_per_pass'][passes - 1])) / 2
            vector[:3] *= 30.0
            vectors.append(vector)
        expected = integrate_vectors(vectors, Parameterisation.EULER_ADDITIVE, 'se3_exp')
    actual = read_kitti(f'{out}/camera.kitti.txt')
    if len(actual) != len(expected):
        print(f'{len(actual)} poses in {out}, {len(expected)} in the golden')
        return 1
    actual, expected = (np.linalg.inv(p[0]) @ p for p in (actual, expected))
    translation = np.abs(actual[:, :3, 3] - expected[:, :3, 3]).max()
    frobenius = np.linalg.norm(actual[:, :3, :3] - expected[:, :3, :3], axis=(1, 2))
    rotation = (2 * np.arcsin(np.clip(frobenius / np.sqrt(8), 0, 1))).max()
    print(f'{dtype}, {passes} pass(es), {len(actual)} poses: max translation difference '
          f'{translation:.2e} m, max rotation difference {rotation:.2e} rad')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])))
