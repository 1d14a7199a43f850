"""The datasets ``tcsfm eval`` reads: the rendered held-out routes and KITTI odometry."""

import json
from pathlib import Path

from tcsfm_ros.evaluation.protocol.modes import EvalError


def heldout_sequences(heldout_file, root):
    """Return ``(HeldoutSet, [(name, KittiOdometrySequence, depth_paths)])`` of rendered routes.

    Every route must be completely rendered (its ``heldout.json`` holds the set's config hash
    and all its frames exist); the command never renders into ``root`` itself.
    """
    from tcsfm_ros.data.kitti import KittiOdometrySequence
    from tcsfm_ros.evaluation.heldout import load_heldout
    heldout = load_heldout(heldout_file)
    expected_hash = heldout.config_hash()
    routes = []
    for seed in heldout.seeds:
        folder = Path(root) / 'sequences' / f'{seed:02d}'
        stamp = folder / 'heldout.json'
        if not stamp.is_file():
            raise EvalError(f'held-out route {seed} is not (completely) rendered: {stamp} is '
                            'missing; render the set first: tcsfm synth --heldout'
                            f'{" " + str(heldout_file) if heldout_file else ""} --out {root}')
        recorded = json.loads(stamp.read_text())
        if recorded != {'seed': seed, 'config_hash': expected_hash}:
            raise EvalError(f'{stamp} records {recorded}, not seed {seed} with config hash '
                            f'{expected_hash}: the folder holds another set')
        sequence = KittiOdometrySequence(root, seed, camera=2)
        if len(sequence) != heldout.route_frames(seed) or sequence.poses is None:
            raise EvalError(f'{folder}: {len(sequence)} frames with poses expected '
                            f'{heldout.route_frames(seed)}')
        depth_paths = [folder / 'depth_2' / p.name for p in sequence.image_paths]
        missing = [p for p in depth_paths if not p.is_file()]
        if missing:
            raise EvalError(f'{folder}: {len(missing)} depth PNGs missing ({missing[0]})')
        routes.append((str(seed), sequence, depth_paths))
    return heldout, routes


def mounting_overrides(sequence) -> dict:
    """Return the config overrides of a rendered sequence's own camera mounting (or ``{}``).

    A sequence written by :func:`tcsfm_ros.data.synthetic.write_kitti_odometry` holds its
    ``base_T_camera.txt`` (the optical frame in the base frame on the road, m): the tracker
    then runs with that extrinsic (``camera.base_T_camera_xyz``/``_rpy``, so the expected
    ground normal is the route's) and that camera height (``scale.camera_height_m``). KITTI
    sequences hold none and keep the defaults (1.65 m, level), which are KITTI's.
    """
    from tcsfm_ros.core.geometry.se3 import rpy_from_rotation
    from tcsfm_ros.data.synthetic.kitti import read_base_T_camera
    root, name = getattr(sequence, 'root', None), getattr(sequence, 'sequence', None)
    if root is None or name is None:
        return {}
    base_T_camera = read_base_T_camera(Path(root) / 'sequences' / str(name))
    if base_T_camera is None:
        return {}
    return {'camera.base_T_camera_xyz': [float(v) for v in base_T_camera[:3, 3]],
            'camera.base_T_camera_rpy': list(rpy_from_rotation(base_T_camera[:3, :3])),
            'scale.camera_height_m': float(base_T_camera[2, 3])}


def kitti_sequences(root, names=None):
    """Return ``[(name, KittiOdometrySequence)]`` of KITTI sequences with poses (camera 0)."""
    from tcsfm_ros.data.kitti import KittiOdometrySequence
    root = Path(root)
    if names is None:
        names = sorted(p.stem for p in (root / 'poses').glob('*.txt')
                       if (root / 'sequences' / p.stem / 'image_0').is_dir())
    if not names:
        raise EvalError(f'{root}: no sequence with poses/NN.txt and sequences/NN/image_0')
    return [(name, KittiOdometrySequence(root, name, camera=0)) for name in names]
