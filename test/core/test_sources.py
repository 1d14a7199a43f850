"""The per-frame sources of the motion, counted the one way the node, replay and eval use."""

import json
from types import SimpleNamespace

from tcsfm_ros.core.sources import (COUNT_KEYS, count_values, counts_text, estimated_essential,
                                    frame_sources, median_inliers, SOURCE_FIELDS,
                                    sources_summary)


def _frame(rotation, direction, step, fallback='', tracks=0, inliers=0):
    return SimpleNamespace(rotation_source=rotation, direction_source=direction,
                           step_source=step, geometry_fallback=fallback,
                           geometry_tracks=tracks, geometry_inliers=inliers)


FRAMES = [
    _frame('network', 'network', 'first_frame'),                      # first frame
    _frame('geometry', 'geometry', 'road', '', 120, 100),
    _frame('geometry', 'geometry', 'road', '', 110, 90),
    _frame('geometry_rotation_only', 'network', 'road', 'pure_rotation', 100, 80),
    _frame('standing', 'standing', 'standing', 'low_parallax', 100, 0),   # no estimate
    _frame('network', 'network', 'previous', 'few_corners', 5, 0),        # no estimate
    _frame('network', 'network', 'network', 'no_solution', 60, 0),        # estimated, failed
    _frame('network', 'network', 'network', 'prior_disagrees', 100, 70),
]


def test_counts_of_every_field_known_answers():
    summary = sources_summary(FRAMES)
    assert summary['rotation_sources'] == {'geometry': 2, 'geometry_rotation_only': 1,
                                           'network': 4, 'standing': 1}
    assert summary['direction_sources'] == {'geometry': 2, 'network': 5, 'standing': 1}
    assert summary['step_sources'] == {'first_frame': 1, 'network': 2, 'previous': 1,
                                       'road': 3, 'standing': 1}
    # '' (the geometry used, or off) is not a fallback.
    assert summary['geometry_fallbacks'] == {'few_corners': 1, 'low_parallax': 1,
                                             'no_solution': 1, 'prior_disagrees': 1,
                                             'pure_rotation': 1}
    # The median over the frames that estimated an essential matrix: 100, 90, 80, 0, 70.
    assert summary['geometry_frames'] == 5
    assert summary['geometry_inliers_median'] == 80.0
    assert [estimated_essential(f) for f in FRAMES] == [False, True, True, True, False, False,
                                                        True, True]
    assert set(summary) == set(COUNT_KEYS.values()) | {'geometry_inliers_median',
                                                       'geometry_frames'}


def test_the_geometry_off_and_unknown_records():
    off = [_frame('network', 'network', 'network') for _ in range(3)]
    summary = sources_summary(off)
    assert summary['rotation_sources'] == {'network': 3}
    assert summary['geometry_fallbacks'] == {}
    assert summary['geometry_inliers_median'] is None and summary['geometry_frames'] == 0
    # A record without the fields (tcsfm demo's) counts nothing.
    unknown = SimpleNamespace()
    assert frame_sources(unknown) == dict.fromkeys(SOURCE_FIELDS, '')
    assert all(counts == {} for key, counts in sources_summary([unknown]).items()
               if key in COUNT_KEYS.values())
    assert median_inliers([]) is None


def test_counts_are_sorted_and_the_text_is_json():
    counts = count_values(['road', 'network', '', 'road'])
    assert list(counts.items()) == [('network', 1), ('road', 2)]
    assert json.loads(counts_text(counts)) == counts
    assert counts_text({}) == '{}'
