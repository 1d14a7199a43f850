"""Platform presets: one name (``platform: car | ground_robot | handheld``) for several keys.

A preset is a set of dotted config values (the geometric stage, where the step length comes
from, the motion prior, the pose refinement, the scale) applied on top of the model's own run
config and *under* whatever the user names: every key stays overridable
(:func:`apply_platform`). The empty name (the default) applies nothing, so the model's config,
the authors' preset included, runs as it is.

- ``car``: a road vehicle with a forward camera at a known height. Rotation and direction from
  the geometric stage, the step length from the road (``geometry.step: road``), no motion prior
  and no photometric refinement: with the geometry on they did not help on real KITTI frames
  (docs/eval/geometry.md).
- ``ground_robot``: a wheeled robot on a floor or path, camera low and fixed: the car's
  geometry and road step, plus the nonholonomic prior with reversing allowed (robots back up).
- ``handheld``: no road and no known height (hand-held, aerial): the geometric stage with the
  step from the inliers triangulated against the network's metric depth (DF-VO's), the
  network's own metric unit as the scale, no prior.
"""

from typing import Any, Dict, Mapping

from tcsfm_ros.core.overrides import ConfigError

#: The presets: name -> dotted config values.
PLATFORMS: Mapping[str, Mapping[str, Any]] = {
    'car': {'geometry.mode': 'essential', 'geometry.step': 'road',
            'motion.model': 'free', 'egomotion.refine': 'off', 'scale.mode': 'camera_height'},
    'ground_robot': {'geometry.mode': 'essential', 'geometry.step': 'road',
                     'motion.model': 'nonholonomic', 'motion.allow_reverse': True,
                     'egomotion.refine': 'off', 'scale.mode': 'camera_height'},
    'handheld': {'geometry.mode': 'essential', 'geometry.step': 'triangulated',
                 'motion.model': 'free', 'egomotion.refine': 'off', 'scale.mode': 'network'},
}


def platform_overrides(name: str) -> Dict[str, Any]:
    """Return the dotted values of platform ``name`` ('' : none); unknown names raise.

    Raises :class:`~tcsfm_ros.core.overrides.ConfigError` naming ``platform`` and the known
    names.
    """
    if not name:
        return {}
    if name not in PLATFORMS:
        raise ConfigError(f'platform: {name!r} is not one of {sorted(PLATFORMS)} '
                          "(or '' for none)")
    return dict(PLATFORMS[name])


def apply_platform(config, name: str, user_overrides: Mapping[str, Any] = None):
    """Return ``config`` with platform ``name`` applied, then ``user_overrides`` on top.

    ``config`` is a :class:`~tcsfm_ros.core.config.Config` (the model's run config); a key
    the user names always wins over the preset.
    """
    values = platform_overrides(name)
    values.update(dict(user_overrides or {}))
    return config.with_overrides(values) if values else config
