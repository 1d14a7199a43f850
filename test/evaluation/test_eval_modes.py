"""``tcsfm eval --modes TRAINED/TEST[+pft][+refine]``: parsing, the +refine setting, the table."""

import json

import pytest

from tcsfm_ros.cli.main import main
from tcsfm_ros.core.config import Config
from tcsfm_ros.evaluation.protocol import EvalError, Mode, parse_modes


def test_the_five_modes_of_issue_22_parse_side_by_side():
    modes = parse_modes('1/1,4/4,4/4+refine,4/4+pft,4/4+pft+refine')
    assert [m.label for m in modes] == ['1/1', '4/4', '4/4+refine', '4/4+PFT', '4/4+PFT+refine']
    assert [(m.trained, m.test, m.pft, m.refine) for m in modes] == [
        (1, 1, False, False), (4, 4, False, False), (4, 4, False, True), (4, 4, True, False),
        (4, 4, True, True)]
    assert modes[0] == Mode('1/1', 1, 1, False, False)


def test_mode_suffixes_are_case_blind_and_spaces_are_dropped():
    expected = [Mode('4/2+PFT', 4, 2, True, False), Mode('1/8+refine', 1, 8, False, True)]
    assert parse_modes(' 4/2+PFT , 1/8+Refine ') == expected


@pytest.mark.parametrize('text', ['4-4', '4/4+refine+pft', '4/4+pft+pft', '4/4+refine+refine',
                                  '0/4', '4/0', '4/4+', '4/4 +pft', '4/4+refined', ''])
def test_bad_modes_are_refused(text):
    with pytest.raises(EvalError, match='--modes'):
        parse_modes(text)


def test_a_mode_given_twice_is_refused():
    with pytest.raises(EvalError, match='twice'):
        parse_modes('4/4+refine,4/4+REFINE')


def test_refine_sets_the_core_refinement_and_nothing_else():
    assert Mode('4/4', 4, 4, False).overrides() == {}
    assert Mode('4/4+PFT', 4, 4, True).overrides() == {}
    overrides = Mode('4/4+refine', 4, 4, False, True).overrides()
    assert overrides == {'egomotion.refine': 'photometric'}
    config = Config().with_overrides(overrides)  # the key of the core (issue 22)
    assert config.egomotion.refine == 'photometric'
    assert Config().egomotion.refine == 'off'


def test_tcsfm_eval_shows_refine_beside_the_plain_mode(tiny_model, shared_data_dir, tmp_path):
    out = tmp_path / 'eval'
    argv = ['eval', '--model', str(tiny_model),
            '--kitti', str(shared_data_dir / 'data' / 'kitti_odometry'),
            '--kitti-sequences', '06', '--modes', '4/4,4/4+refine', '--set', 'inference.threads=1',
            '--out', str(out), '--quiet']
    assert main(argv) == 0
    result = json.loads((out / 'eval.json').read_text())
    assert result['modes'] == ['4/4', '4/4+refine']
    rows = result['kitti']['full']['rows']
    assert list(rows) == ['4/4', '4/4+refine']
    for label in rows:
        assert rows[label]['runs']['06']['frames'] == 51
    # The per-frame cost of every mode: the refinement's stage only where it ran.
    timing = result['timing']
    assert 'refine' not in timing['4/4'] and timing['4/4+refine']['refine'] > 0
    assert timing['4/4+refine']['total'] >= timing['4/4+refine']['refine']
    assert result['settings']['refine']['refine'] == 'photometric'
    report = (out / 'eval.md').read_text()
    assert '| 4/4 |' in report and '| 4/4+refine |' in report
    assert '+refine: the photometric pose refinement' in report
    assert '| mode | frames | depth | egomotion | PFT | refine | scale | total |' in report
