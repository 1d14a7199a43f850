"""One name per setting: the deprecated flags of ``tcsfm eval`` / ``tcsfm export`` are ``--set``.

Issue 31: ``--window``, ``--scale-source`` and ``--threads`` of ``tcsfm eval``, and
``--backend``, ``--threads`` and ``--cache-dir`` of ``tcsfm export``, are other names of config
keys. Each is kept as an alias translated into its ``--set`` item as it is parsed, so the
command sees one setting; the committed results under docs/eval/ record commands that use
them and must still parse to what they ran.
"""

import json
from pathlib import Path
import re
import shlex

import pytest

from tcsfm_ros.cli.main import build_parser, main
from tcsfm_ros.core.config import Config, parse_overrides

REPO_ROOT = Path(__file__).resolve().parents[2]

#: ``(command line before the flag, flag, value, the config key it names)``.
ALIASES = [
    (['eval', '--model', 'm.pt'], '--window', 'centred', 'egomotion.window'),
    (['eval', '--model', 'm.pt'], '--scale-source', 'network', 'scale.mode'),
    (['eval', '--model', 'm.pt'], '--threads', '3', 'inference.threads'),
    (['export', 'c.pt', '--cache'], '--backend', 'openvino', 'inference.backend'),
    (['export', 'c.pt', '--cache'], '--threads', '4', 'inference.threads'),
    (['export', 'c.pt', '--cache'], '--cache-dir', '/tmp/robot cache', 'inference.cache_dir'),
    (['export', 'c.pt', '--cache'], '--cache-dir', '', 'inference.cache_dir'),
]
IDS = [f'{base[0]}{flag}={value}' for base, flag, value, _ in ALIASES]


def _parse(argv):
    return build_parser().parse_args(argv)


@pytest.mark.parametrize('base, flag, value, key', ALIASES, ids=IDS)
def test_an_alias_gives_the_same_config_as_its_key(base, flag, value, key, capsys):
    by_key = _parse(base + ['--set', f'{key}={json.dumps(value) if value == "" else value}'])
    assert capsys.readouterr().err == ''
    by_flag = _parse(base + [flag, value])
    line = capsys.readouterr().err
    assert parse_overrides(by_flag.set) == parse_overrides(by_key.set)
    assert Config().with_overrides(parse_overrides(by_flag.set)) == \
        Config().with_overrides(parse_overrides(by_key.set))
    # Exactly one line, naming the key with a value that reads back as the flag's.
    assert line.count('\n') == 1 and line.startswith(f'tcsfm {base[0]}: {flag} is deprecated: '
                                                     f'use --set {key}=')
    suggested = line.strip().rpartition('use --set ')[2]
    assert parse_overrides([suggested]) == parse_overrides(by_key.set)


def test_the_deprecation_line_names_the_key_to_use(capsys):
    _parse(['eval', '--model', 'm.pt', '--window', 'centred'])
    assert capsys.readouterr().err == \
        'tcsfm eval: --window is deprecated: use --set egomotion.window=centred\n'


@pytest.mark.parametrize('order', ['flag first', 'set first'])
@pytest.mark.parametrize('base, flag, value, key', ALIASES[:5], ids=IDS[:5])
def test_a_flag_and_its_key_with_different_values_are_refused(
        base, flag, value, key, order, capsys):
    other = {'egomotion.window': 'causal', 'scale.mode': 'fixed', 'inference.threads': '1',
             'inference.backend': 'onnxruntime'}[key]
    pieces = [[flag, value], ['--set', f'{key}={other}', 'pft.epochs=2']]
    argv = base + [piece for part in (pieces if order == 'flag first' else pieces[::-1])
                   for piece in part]
    with pytest.raises(SystemExit) as exit_:
        _parse(argv)
    assert exit_.value.code == 2
    assert f'{flag} and --set {key} name the same setting' in capsys.readouterr().err


def test_a_flag_and_its_key_that_agree_are_one_setting(capsys):
    # As in the recorded commands of docs/eval/ (--scale-source camera_height next to a
    # platform preset's --set scale.mode=camera_height).
    args = _parse(['eval', '--model', 'm.pt', '--scale-source', 'camera_height', '--set',
                   'scale.mode=camera_height', 'pft.epochs=2'])
    assert args.set == ['scale.mode=camera_height', 'pft.epochs=2']
    assert capsys.readouterr().err.count('is deprecated') == 1


def test_a_repeated_flag_keeps_its_last_value_and_set_accumulates(capsys):
    args = _parse(['eval', '--model', 'm.pt', '--threads', '2', '--set', 'pft.epochs=2',
                   '--threads', '1', '--set', 'pft.average_last=1'])
    assert parse_overrides(args.set) == {'inference.threads': 1, 'pft.epochs': 2,
                                         'pft.average_last': 1}


def test_an_alias_refuses_what_the_flag_refused_and_is_hidden_from_help(capsys):
    for argv in (['eval', '--model', 'm.pt', '--window', 'sideways'],
                 ['eval', '--model', 'm.pt', '--threads', 'many'],
                 ['export', 'c.pt', '--threads', '1.5']):
        with pytest.raises(SystemExit):
            _parse(argv)
    capsys.readouterr()
    for command in ('eval', 'export'):
        with pytest.raises(SystemExit):
            _parse([command, '--help'])
        text = capsys.readouterr().out
        assert '--set' in text
        assert not [flag for flag in ('--window', '--scale-source', '--threads', '--backend',
                                      '--cache-dir') if flag in text], text


def test_the_eval_record_names_each_setting_once():
    import argparse

    from tcsfm_ros.evaluation.protocol import command_line
    args = _parse(['eval', '--model', 'm.pt', '--heldout-root', 'r', '--window', 'centred',
                   '--threads', '1', '--set', 'pft.epochs=2'])
    command = command_line(argparse.Namespace(**vars(args)))
    assert '--set egomotion.window=centred inference.threads=1 pft.epochs=2' in command
    assert not [flag for flag in ('--window', '--scale-source', '--threads')
                if flag in command.split()], command


def test_eval_threads_size_torchs_pools_in_the_one_place(tmp_path, capsys):
    import torch
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        # The model is missing, so nothing runs; the pools were sized before that, from --set.
        assert main(['eval', '--model', str(tmp_path / 'missing.pt'), '--kitti', 'k',
                     '--threads', '1', '--quiet']) == 2
        assert torch.get_num_threads() == 1
        assert 'use --set inference.threads=1' in capsys.readouterr().err
    finally:
        torch.set_num_threads(before)


def test_export_cache_reads_the_alias_as_its_key(tmp_path, capsys):
    from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
    from tcsfm_ros.core.config import ModelConfig
    model = ModelConfig(encoder_width=8, egomotion_channels=(8,) * 7, image_height=32,
                        image_width=64)
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=model), *build_networks(model))
    outputs = []
    for argv in (['--cache-dir', 'none'], ['--set', 'inference.cache_dir=none'],
                 ['--backend', 'torch'], ['--set', 'inference.backend=torch']):
        assert main(['export', str(checkpoint), '--cache'] + argv) == 2
        outputs.append(capsys.readouterr().out)
    assert outputs[0] == outputs[1] == \
        'tcsfm export: inference.cache_dir none: there is no cache to build\n'
    assert outputs[2] == outputs[3] and 'inference.backend torch runs torch here' in outputs[2]


def _recorded_runs():
    return sorted((REPO_ROOT / 'docs' / 'eval').rglob('eval.json'))


def test_the_recorded_eval_commands_still_parse_to_what_they_ran(capsys):
    runs = _recorded_runs()
    assert runs, 'no committed eval.json under docs/eval'
    for path in runs:
        result = json.loads(path.read_text())
        argv = shlex.split(result['command'])
        assert argv[:2] == ['tcsfm', 'eval'], path
        args = _parse(argv[1:])
        overrides = parse_overrides(args.set)
        settings = result['settings']
        ran = Config().with_overrides(overrides)
        assert ran.egomotion.window == settings['window'], path
        assert ran.scale.mode.value == settings['scale_source'], path
        if '--threads' in argv:
            assert overrides['inference.threads'] == settings['threads'], path
        # What the command's own --set gave is there unchanged.
        assert {k: v for k, v in overrides.items() if k in settings['overrides']} == \
            settings['overrides'], path
    capsys.readouterr()


def _deprecated_flags(command):
    from tcsfm_ros.cli.arguments import DeprecatedFlagAction
    parser = build_parser()
    subcommands = next(a for a in parser._actions if a.dest == 'command').choices
    return {option for action in subcommands[command]._actions
            if isinstance(action, DeprecatedFlagAction) for option in action.option_strings}


def _taught_command_lines(text, command):
    """Return the ``tcsfm COMMAND ...`` runs of a markdown ``text``.

    In a fenced block: to the end of the line (continued lines joined); in prose: to the end
    of the inline code span it is in (which may go on over a line break).
    """
    found = []
    for index, part in enumerate(text.split('```')):
        if index % 2:  # a fenced block
            found += re.findall(rf'tcsfm {command}\b.*', part.replace('\\\n', ' '))
        else:
            for span in re.findall(r'`([^`]+)`', part):
                found += [' '.join(run.split()) for run in
                          re.findall(rf'tcsfm {command}\b.*', span, flags=re.DOTALL)]
    return found


def test_the_docs_teach_the_one_name():
    # The prose and examples (not the recorded outputs under docs/eval/) give the keys.
    pages = [REPO_ROOT / 'README.md'] + sorted((REPO_ROOT / 'docs').glob('*.md'))
    wrong = []
    for command in ('eval', 'export'):
        flags = _deprecated_flags(command)
        assert flags, command
        pattern = re.compile(r'(?<![\w-])(' + '|'.join(map(re.escape, flags)) + r')(?![\w-])')
        for page in pages:
            for line in _taught_command_lines(page.read_text(encoding='utf-8'), command):
                wrong += [f'{page.name}: {found} in {line.strip()}'
                          for found in pattern.findall(line)]
    assert not wrong, '\n'.join(wrong)


def test_the_docs_check_sees_a_deprecated_flag():
    prose = 'run `tcsfm eval --model m.pt\n--window centred` now, not `--window` alone'
    assert _taught_command_lines(prose, 'eval') == ['tcsfm eval --model m.pt --window centred']
    block = '```sh\ntcsfm eval --model m.pt \\\n    --threads 1\ntcsfm replay b --threads 1\n```'
    assert _taught_command_lines(block, 'eval') == ['tcsfm eval --model m.pt      --threads 1']
    assert '--window' in _deprecated_flags('eval')
