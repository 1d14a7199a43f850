"""Platform presets: their keys over the model's config, under the user's, unknown names named."""

import pytest

from tcsfm_ros.core.config import Config, ConfigError
from tcsfm_ros.core.platforms import apply_platform, platform_overrides, PLATFORMS


def test_each_platform_sets_its_keys_on_the_authors_preset():
    for name, values in PLATFORMS.items():
        config = apply_platform(Config.authors_kitti(), name)
        for dotted, value in values.items():
            section, field = dotted.split('.')
            got = getattr(getattr(config, section), field)
            assert getattr(got, 'value', got) == value, (name, dotted)
        # what the platform does not name stays the authors' (their preprocessing)
        assert config.input.resize == 'lanczos' and config.egomotion.average == 'vector'


def test_a_key_the_user_names_wins_and_no_platform_changes_nothing():
    config = apply_platform(Config(), 'car', {'geometry.step': 'network'})
    assert config.geometry.mode == 'essential' and config.geometry.step == 'network'
    assert apply_platform(Config.authors_kitti(), '') == Config.authors_kitti()
    assert platform_overrides('') == {}
    handheld = apply_platform(Config(), 'handheld')
    assert handheld.geometry.step == 'triangulated' and handheld.scale.mode.value == 'network'


def test_an_unknown_platform_is_refused_naming_the_known_ones():
    with pytest.raises(ConfigError, match=r"^platform: 'boat' is not one of \['car', "):
        platform_overrides('boat')
