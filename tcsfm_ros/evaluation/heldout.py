"""The frozen held-out synthetic set (``config/heldout_synthetic.yaml``): routes never trained on.

The set is defined by a few settings (seeds, frames, size, moving objects); its identity is the
SHA-256 of the fully resolved :class:`~tcsfm_ros.data.synthetic.SyntheticConfig` of every
route, so a change to the settings *or* to the synthetic world's defaults changes the hash that
model cards record. Routes are rendered once into the KITTI odometry layout
(:func:`render_heldout`) and read back with the KITTI loader.

A set may also give some routes world settings of their own (``routes: {seed: {field: value}}``,
any :class:`~tcsfm_ros.data.synthetic.SyntheticConfig` field, ``town:`` a mapping of
:class:`~tcsfm_ros.data.synthetic.TownConfig` fields), as ``config/heldout_wide.yaml`` does to
span the widened world's speeds, mountings and lenses; its hash then covers every route's
resolved config. Each route's folder also holds its ``base_T_camera.txt`` (the mounting).
"""

import dataclasses
from dataclasses import dataclass
import hashlib
import json
import math
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np
import yaml

from tcsfm_ros.data.synthetic import SyntheticConfig, SyntheticSequence, TownConfig
from tcsfm_ros.data.synthetic.kitti import MOUNTING_FILE, write_base_T_camera, write_kitti_odometry

PathLike = Union[str, Path]
DEFAULT_FILE = Path(__file__).resolve().parents[2] / 'config' / 'heldout_synthetic.yaml'
_KEYS = ('seeds', 'frames', 'width', 'height', 'moving_objects')
_OPTIONAL_KEYS = ('routes',)
#: SyntheticConfig fields added after the held-out set was frozen, with their defaults.
_ADDED_AFTER_FREEZE = {'tall_vehicle_share': 0.0, 'speed_factor': 1.0, 'frame_rate_hz': None,
                       'pitch_deg': 0.0, 'roll_deg': 0.0, 'hfov_deg': None}


@dataclass(frozen=True)
class HeldoutSet:
    """The held-out routes: synthetic seeds rendered with one :class:`SyntheticConfig`."""

    seeds: Tuple[int, ...]
    frames: int
    width: int
    height: int
    moving_objects: int
    routes: Tuple[Tuple[int, str], ...] = ()

    def synthetic_config(self, seed: Optional[int] = None) -> SyntheticConfig:
        """Return the world config of route ``seed`` (None: the set's common config)."""
        common = SyntheticConfig(frames=self.frames, width=self.width, height=self.height,
                                 moving_objects=self.moving_objects)
        settings = dict(self.routes).get(seed)
        if settings is None:
            return common
        settings = {k: tuple(v) if isinstance(v, list) else v
                    for k, v in json.loads(settings).items()}
        town = settings.pop('town', None)
        if town is not None:
            settings['town'] = TownConfig(**{k: tuple(v) if isinstance(v, list) else v
                                             for k, v in town.items()})
        return dataclasses.replace(common, **settings)

    def route_frames(self, seed: int) -> int:
        """Return how many frames route ``seed`` has."""
        return self.synthetic_config(seed).frames

    def sequence(self, seed: int) -> SyntheticSequence:
        """Return the route of ``seed`` (one of :attr:`seeds`)."""
        if seed not in self.seeds:
            raise ValueError(f'seed {seed} is not in the held-out set {list(self.seeds)}')
        return SyntheticSequence(seed, self.synthetic_config(seed))

    def config_hash(self) -> str:
        """Return the SHA-256 (hex) of the resolved world config of every route."""
        resolved = {'seeds': list(self.seeds), 'world': _resolved(self.synthetic_config())}
        if self.routes:
            resolved['routes'] = {str(seed): _resolved(self.synthetic_config(seed))
                                  for seed in self.seeds}
        text = json.dumps(resolved, sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode()).hexdigest()


def _resolved(config: SyntheticConfig) -> dict:
    """Return ``config`` as a plain mapping for the hash.

    Fields added to the world after the first set was frozen are left out at their defaults
    (which render the same scenes as before they existed), so a frozen hash stands.
    """
    world = dataclasses.asdict(config)
    for name, default in _ADDED_AFTER_FREEZE.items():
        if world.get(name) == default:
            del world[name]
    return world


def _route_settings(path: Path, routes, seeds) -> Tuple[Tuple[int, str], ...]:
    """Validate the ``routes`` mapping (seed -> SyntheticConfig fields); return it frozen."""
    if not isinstance(routes, dict) or not all(isinstance(k, int) for k in routes):
        raise ValueError(f'{path}: routes must map seeds to world settings, got {routes!r}')
    fields = {f.name for f in dataclasses.fields(SyntheticConfig)} - {'width', 'height'}
    out = []
    for seed, settings in sorted(routes.items()):
        if seed not in seeds:
            raise ValueError(f'{path}: routes.{seed}: not one of the seeds {list(seeds)}')
        if not isinstance(settings, dict) or set(settings) - fields:
            raise ValueError(f'{path}: routes.{seed}: unknown world settings '
                             f'{sorted(set(settings or {}) - fields)}; known: {sorted(fields)}')
        text = json.dumps(settings, sort_keys=True)
        try:
            HeldoutSet(tuple(seeds), 1, 8, 8, 0, ((seed, text),)).synthetic_config(seed)
        except (TypeError, ValueError) as error:
            raise ValueError(f'{path}: routes.{seed}: {error}') from None
        out.append((seed, text))
    return tuple(out)


def load_heldout(path: Optional[PathLike] = None) -> HeldoutSet:
    """Read a held-out set file (default ``config/heldout_synthetic.yaml``).

    Raises:
        ValueError: a key is missing, unknown, or has a wrong type; the message names it.

    """
    path = Path(path) if path is not None else DEFAULT_FILE
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping of {", ".join(_KEYS)}')
    unknown = sorted(set(data) - set(_KEYS) - set(_OPTIONAL_KEYS))
    missing = [key for key in _KEYS if key not in data]
    if unknown or missing:
        raise ValueError(f'{path}: unknown keys {unknown}, missing keys {missing}')
    seeds = data['seeds']
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and s >= 0 for s in seeds)):
        raise ValueError(f'{path}: seeds must be a list of integer seeds >= 0, got {seeds!r}')
    for key in _KEYS[1:]:
        if not isinstance(data[key], int) or data[key] < 0:
            raise ValueError(f'{path}: {key} must be an integer >= 0, got {data[key]!r}')
    routes = _route_settings(path, data['routes'], seeds) if 'routes' in data else ()
    return HeldoutSet(tuple(seeds), data['frames'], data['width'], data['height'],
                      data['moving_objects'], routes)


@dataclass(frozen=True)
class RouteSummary:
    """What a route contains: length (m), turns (each total heading change in degrees)."""

    seed: int
    frames: int
    length_m: float
    turns_deg: Tuple[float, ...]
    moving_objects: int


def heading_turns(world_T_camera: np.ndarray, max_radius_m: float = 100.0,
                  min_turn_deg: float = 20.0) -> List[float]:
    """Return the heading change (degrees) of every turn of a drive.

    A turn is a maximal run of frame steps whose path curvature exceeds ``1 / max_radius_m``
    (heading change per metre travelled, about the camera's vertical y axis); runs that change
    the heading by less than ``min_turn_deg`` are not counted.

    Args:
        world_T_camera: ``[N,4,4]`` camera poses (camera y down, z forward).
        max_radius_m: steps on a path tighter than this radius (m) count as turning.
        min_turn_deg: smallest heading change (degrees) of a run counted as a turn.

    """
    forward = world_T_camera[:, :3, 2]
    heading = np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))
    steps = np.linalg.norm(np.diff(world_T_camera[:, :3, 3], axis=0), axis=1)
    turning = np.abs(np.diff(heading)) > steps / max_radius_m
    turning &= steps > 1e-6
    turns, start = [], None
    for index, flag in enumerate(list(turning) + [False]):
        if flag and start is None:
            start = index
        elif not flag and start is not None:
            change = math.degrees(abs(heading[index] - heading[start]))
            if change >= min_turn_deg:
                turns.append(change)
            start = None
    return turns


def summarise(sequence: SyntheticSequence) -> RouteSummary:
    """Return the :class:`RouteSummary` of a synthetic route (no rendering)."""
    poses = sequence.world_T_camera
    length = float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())
    return RouteSummary(sequence.seed, len(sequence), length,
                        tuple(heading_turns(poses)), len(sequence.moving_objects))


def render_heldout(heldout: HeldoutSet, root: PathLike, progress=None) -> Dict[int, Path]:
    """Render every route into the KITTI odometry layout under ``root`` (sequence = seed).

    A route whose folder already holds all its frames and a matching ``heldout.json`` (the
    config hash) is kept, so the set is rendered once and reused by every evaluation.

    Returns:
        seed -> sequence folder.

    """
    root = Path(root)
    folders = {}
    for seed in heldout.seeds:
        folder = root / 'sequences' / f'{seed:02d}'
        stamp = folder / 'heldout.json'
        expected = {'seed': seed, 'config_hash': heldout.config_hash()}
        done = (stamp.exists() and json.loads(stamp.read_text()) == expected
                and len(list((folder / 'image_2').glob('*.png'))) == heldout.route_frames(seed))
        if not done:
            write_kitti_odometry(heldout.sequence(seed), root, seq_id=seed, progress=progress)
            stamp.write_text(json.dumps(expected))
        elif not (folder / MOUNTING_FILE).is_file():  # rendered before the file existed
            write_base_T_camera(folder, heldout.sequence(seed).base_T_camera)
        folders[seed] = folder
    return folders
