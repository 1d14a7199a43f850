"""The on-disk cache of the exported and compiled networks (:mod:`tcsfm_ros.core.backend_cache`).

Tiny networks (encoder width 8, 32x64 input) on the real runtimes: a warm cache gives the
Estimates of a fresh export (1e-6) without exporting or compiling; a changed checkpoint, another
OpenVINO version, another input size or thread count misses; a truncated, corrupt or stale entry
is rebuilt with one INFO line, never loaded; ``tcsfm export --cache`` pre-builds what a
tracker then hits. Every cache here is a ``tmp_path`` (the session's default folder is a
temporary one too: test/conftest.py).
"""

import copy
import dataclasses
import importlib.util
import json
import logging
import os

import numpy as np
import pytest
import torch

from tcsfm_ros.core import backends
from tcsfm_ros.core.backend_cache import (BackendCache, cache_root, default_cache_dir, MANIFEST,
                                          network_fingerprint)
from tcsfm_ros.core.checkpoint import build_networks, save_checkpoint
from tcsfm_ros.core.config import Config, ConfigError, ModelConfig
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.tracker import Tracker


def _installed(name):
    return importlib.util.find_spec(name) is not None and \
        importlib.util.find_spec('onnx') is not None


NEEDS = {name: pytest.mark.skipif(not _installed(name), reason=f'the optional extra of {name} '
                                  'is not installed') for name in ('openvino', 'onnxruntime')}
RUNTIMES = [pytest.param(name, marks=mark) for name, mark in NEEDS.items()]
OPENVINO = RUNTIMES[:1]
ONNXRUNTIME = RUNTIMES[1:]
# The egomotion blocks at 1x1 (the last two at 32x64) have 2 channels per GroupNorm group (16
# groups): with one, their output is 0 and the pose does not depend on the images.
TINY = ModelConfig(image_height=32, image_width=64, encoder_width=8,
                   egomotion_channels=(8, 8, 8, 8, 16, 32, 32))
FRAME_SIZE = (48, 96)
CAMERA = Intrinsics(60.0, 60.0, 47.5, 23.5, FRAME_SIZE[1], FRAME_SIZE[0])
CACHE_LOG = 'tcsfm_ros.core.backend_cache'


def _networks(seed=0):
    """Return tiny random networks whose egomotion moves (its fresh output layer gives ~1e-10)."""
    torch.manual_seed(seed)
    depth, egomotion = build_networks(TINY)
    with torch.no_grad():
        egomotion.pose_pred.weight.normal_(0.0, 0.05)
    return depth, egomotion


def _config(cache_dir, backend, model=TINY, **inference):
    overrides = {'inference.backend': backend, 'inference.cache_dir': str(cache_dir)}
    overrides.update({f'inference.{k}': v for k, v in inference.items()})
    return Config(model=model).with_overrides(overrides)


def _tracker(networks, cache_dir, backend, **kwargs):
    return Tracker(_config(cache_dir, backend, **kwargs), copy.deepcopy(networks))


def _found(tracker):
    """Return ``{network: {entry: what the cache found}}``."""
    return {kind: {k: v for k, v in info['cache'].items() if k != 'dir'}
            for kind, info in tracker.forwards.items()}


def _estimates(tracker):
    """Track three unrelated random frames (a sliding texture: forward = inverse, no motion)."""
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (*FRAME_SIZE, 3), dtype=np.uint8) for _ in range(3)]
    return [tracker.track((i + 1) * 100_000_000, frame, CAMERA) for i, frame in enumerate(frames)]


def _assert_same(estimates, reference):
    for got, want in zip(estimates, reference):
        assert abs(got.depth - want.depth).max() <= 1e-6
        assert abs(got.odom_T_camera - want.odom_T_camera).max() <= 1e-6
        assert abs(got.previous_T_camera - want.previous_T_camera).max() <= 1e-6
        assert got.scale == pytest.approx(want.scale, abs=1e-6)
        assert got.quality == pytest.approx(want.quality, abs=1e-6, nan_ok=True)
    assert abs(reference[-1].previous_T_camera - np.eye(4)).max() > 1e-3  # it moved


def _entry_files(cache_dir, entry):
    """Return ``[(folder, manifest record)]`` of the cache's entries of kind ``entry``."""
    found = []
    for manifest in sorted(cache_dir.glob(f'v*/*/{MANIFEST}')):
        record = json.loads(manifest.read_text())
        if record['fields']['entry'] == entry:
            found.append((manifest.parent, record))
    return found


@pytest.mark.parametrize('backend', RUNTIMES)
def test_a_hit_gives_the_estimates_of_a_fresh_export(tmp_path, monkeypatch, backend):
    """``none``: exported afresh, nothing written; ``''``: the user folder, cold then warm."""
    user = tmp_path / 'user'
    monkeypatch.setenv('TCSFM_CACHE_DIR', str(user))
    networks = _networks()
    fresh = _tracker(networks, 'none', backend)
    assert {e for found in _found(fresh).values() for e in found.values()} == {'off'}
    reference = _estimates(fresh)
    assert not user.exists()
    cold = _tracker(networks, '', backend)
    assert cold.forwards['depth']['cache']['dir'] == str(user)
    compiled = {'openvino': 'miss'} if backend == 'openvino' else {}
    assert _found(cold) == {kind: {'onnx': 'miss', **compiled} for kind in ('depth', 'egomotion')}
    _assert_same(_estimates(cold), reference)

    def refuse(*args, **kwargs):
        raise AssertionError('a warm cache exported or compiled')
    monkeypatch.setattr(backends, 'export_onnx', refuse)
    monkeypatch.setattr(backends.OpenVinoNetwork, '_compile', refuse)
    warm = _tracker(networks, '', backend)
    expected = {'onnx': 'not read', 'openvino': 'hit'}
    if backend == 'onnxruntime':
        expected = {'onnx': 'hit'}
    assert _found(warm) == {'depth': expected, 'egomotion': expected}
    _assert_same(_estimates(warm), reference)
    if backend == 'openvino':  # the imported model keeps the thread settings
        assert warm.forwards['egomotion']['cpu_pinning'] is False
        assert warm.forwards['egomotion']['streams'] == 1


@pytest.mark.parametrize('backend', OPENVINO)
def test_another_checkpoint_version_size_or_thread_count_misses(tmp_path, monkeypatch, backend):
    import openvino
    networks = _networks()
    _tracker(networks, tmp_path, backend)
    changed = copy.deepcopy(networks)
    with torch.no_grad():  # one weight of each network moved
        for network in changed:
            next(network.parameters()).view(-1)[0] += 1e-3
    miss = {'onnx': 'miss', 'openvino': 'miss'}
    assert _found(_tracker(changed, tmp_path, backend)) == {'depth': miss, 'egomotion': miss}
    wide = dataclasses.replace(TINY, image_width=96)  # the same weights at another size
    assert _found(_tracker(networks, tmp_path, backend, model=wide)) == \
        {'depth': miss, 'egomotion': miss}
    # The ONNX graph does not depend on OpenVINO: only the compiled model misses.
    compiled_only = {'onnx': 'hit', 'openvino': 'miss'}
    before = torch.get_num_threads()
    try:
        threads = _tracker(networks, tmp_path, backend, threads=torch.get_num_threads() + 1)
    finally:
        torch.set_num_threads(before)
    assert _found(threads) == {'depth': compiled_only, 'egomotion': compiled_only}
    monkeypatch.setattr(openvino, '__version__', openvino.__version__ + '.other')
    assert _found(_tracker(networks, tmp_path, backend)) == \
        {'depth': compiled_only, 'egomotion': compiled_only}
    monkeypatch.undo()
    hit = {'onnx': 'not read', 'openvino': 'hit'}
    assert _found(_tracker(networks, tmp_path, backend)) == {'depth': hit, 'egomotion': hit}


def _truncate(path):
    path.write_bytes(path.read_bytes()[:path.stat().st_size // 2])


def _flip_a_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) * 3 // 4] ^= 0x55  # in the weights: same size, another graph
    path.write_bytes(bytes(data))


def _stale_manifest(path):
    manifest = path.parent / MANIFEST
    record = json.loads(manifest.read_text())
    record['fields']['version'] = record['fields'].get('version', '') + '.old'
    record['fields']['torch'] = record['fields'].get('torch', '') + '.old'
    manifest.write_text(json.dumps(record))


@pytest.mark.parametrize('backend, entry, damage, word', [
    pytest.param('openvino', 'openvino', _truncate, 'truncated', marks=NEEDS['openvino'],
                 id='openvino-truncated'),
    pytest.param('onnxruntime', 'onnx', _flip_a_byte, 'corrupt', marks=NEEDS['onnxruntime'],
                 id='onnx-corrupt'),
    pytest.param('onnxruntime', 'onnx', _stale_manifest, 'stale', marks=NEEDS['onnxruntime'],
                 id='onnx-stale')])
def test_a_damaged_entry_is_rebuilt_not_loaded(tmp_path, caplog, backend, entry, damage, word):
    networks = _networks()
    reference = _estimates(_tracker(networks, tmp_path, backend))  # a fresh export, stored
    entries = _entry_files(tmp_path, entry)
    assert len(entries) == 2  # depth and egomotion
    folder, record = entries[0]
    damaged = folder / next(iter(record['files'].values()))['file']
    damage(damaged)
    with caplog.at_level(logging.INFO, logger=CACHE_LOG):
        rebuilt = _tracker(networks, tmp_path, backend)
    lines = [r.getMessage() for r in caplog.records if r.name == CACHE_LOG]
    assert len(lines) == 1 and word in lines[0] and str(folder) in lines[0], lines
    statuses = [found[entry] for found in _found(rebuilt).values()]
    assert sorted(statuses) == ['hit', 'rebuilt']
    _assert_same(_estimates(rebuilt), reference)  # the damaged file never ran
    caplog.clear()
    with caplog.at_level(logging.INFO, logger=CACHE_LOG):
        again = _tracker(networks, tmp_path, backend)
    assert not caplog.records and all(found[entry] == 'hit' for found in _found(again).values())


@pytest.mark.parametrize('backend', OPENVINO)
def test_tcsfm_export_cache_prebuilds_what_the_tracker_reads(tmp_path, capsys, monkeypatch,
                                                             backend):
    from tcsfm_ros.cli.main import main
    networks = _networks()
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, Config(model=TINY), *networks)
    cache = tmp_path / 'robot_cache'
    argv = ['export', str(checkpoint), '--cache', '--cache-dir', str(cache),
            '--backend', backend]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert 'onnx built, openvino built' in out and str(cache) in out
    assert len(_entry_files(cache, 'onnx')) == 2 == len(_entry_files(cache, 'openvino'))
    monkeypatch.setattr(backends, 'export_onnx', lambda *a, **k: pytest.fail('exported'))
    from tcsfm_ros.core.checkpoint import load_checkpoint
    loaded = load_checkpoint(checkpoint)
    config = loaded.run_config.with_overrides({'inference.backend': backend,
                                               'inference.cache_dir': str(cache)})
    tracker = Tracker(config, loaded.networks())  # channels-last, as the node's
    hit = {'onnx': 'not read', 'openvino': 'hit'}
    assert _found(tracker) == {'depth': hit, 'egomotion': hit}
    folder, record = _entry_files(cache, 'openvino')[0]
    _truncate(folder / record['files']['compiled']['file'])
    assert main(argv) == 0  # the rebuilt entry's INFO line is printed
    out = capsys.readouterr().out
    assert out.count('is truncated') == 1 and 'openvino rebuilt' in out
    assert main(['export', str(checkpoint), '--cache', '--cache-dir', 'none']) == 2
    assert main(['export', str(checkpoint)]) == 2  # neither --out nor --cache
    assert '--out is required' in capsys.readouterr().out


def test_the_cache_folder_and_its_setting(tmp_path, monkeypatch):
    assert str(default_cache_dir({'XDG_CACHE_HOME': '/x/cache', 'HOME': '/h'})) == \
        '/x/cache/tcsfm_ros'
    assert str(default_cache_dir({'XDG_CACHE_HOME': 'relative', 'HOME': '/h'})) == \
        '/h/.cache/tcsfm_ros'  # XDG: a relative value is ignored
    assert str(default_cache_dir({'HOME': '/h'})) == '/h/.cache/tcsfm_ros'
    assert str(default_cache_dir({'TCSFM_CACHE_DIR': '/t', 'XDG_CACHE_HOME': '/x'})) == '/t'
    assert cache_root('none') is None and str(cache_root('/abs/dir')) == '/abs/dir'
    assert Config().inference.cache_dir == ''
    for bad in ('relative/dir', 'off', 3):
        with pytest.raises(ConfigError, match='inference.cache_dir'):
            Config().with_overrides({'inference.cache_dir': bad})
    # '': the user cache folder, here $TCSFM_CACHE_DIR (conftest) -> tmp_path
    monkeypatch.setenv('TCSFM_CACHE_DIR', str(tmp_path / 'user'))
    assert cache_root('') == tmp_path / 'user'


@pytest.mark.parametrize('backend', ONNXRUNTIME)
def test_a_cache_that_cannot_be_written_costs_the_build_not_the_start(tmp_path, caplog,
                                                                      backend):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a folder')
    with caplog.at_level(logging.INFO, logger=CACHE_LOG):
        tracker = _tracker(_networks(), blocker, backend)
    assert any('cannot write' in r.getMessage() for r in caplog.records)
    assert len(_estimates(tracker)) == 3


def test_store_is_atomic_and_load_checks_every_file(tmp_path):
    lines = []
    cache = BackendCache(tmp_path, lines.append)
    fields = {'entry': 'test', 'n': 1}
    assert cache.load(fields, 'test entry') == (None, 'miss')
    folder = cache.store(fields, {'a': b'12345', 'b': b'xyz'})
    stored = [MANIFEST, f'a.{_digest(b"12345")}', f'b.{_digest(b"xyz")}']
    assert sorted(p.name for p in folder.iterdir()) == sorted(stored)  # no temporary files
    umask = os.umask(0o022)
    os.umask(umask)
    assert (folder / stored[1]).stat().st_mode & 0o777 == 0o666 & ~umask  # not 0600
    assert cache.load(fields, 'test entry') == ({'a': b'12345', 'b': b'xyz'}, 'hit')
    (folder / MANIFEST).unlink()  # as after an interrupted write
    assert cache.load(fields, 'test entry') == (None, 'rebuilt')
    assert len(lines) == 1 and 'incomplete' in lines[0]
    (folder / MANIFEST).write_text('{not json')
    assert cache.load(fields, 'test entry') == (None, 'rebuilt') and 'corrupt' in lines[1]
    cache.store(fields, {'a': b'54321'})  # a rebuild replaces the entry's files
    assert cache.load(fields, 'test entry') == ({'a': b'54321'}, 'hit')
    assert len([p for p in folder.iterdir() if p.name != MANIFEST]) == 1


def _digest(data):
    import hashlib
    return hashlib.sha256(data).hexdigest()[:16]


def test_fingerprint_reads_weights_and_architecture_not_memory_format():
    depth, egomotion = _networks()
    reference = network_fingerprint(depth)
    assert network_fingerprint(copy.deepcopy(depth).to(memory_format=torch.channels_last)) \
        == reference
    other_scale = build_networks(dataclasses.replace(TINY, translation_scale=0.5))[1]
    other_scale.load_state_dict(egomotion.state_dict())  # same weights, another output scale
    assert network_fingerprint(other_scale) != network_fingerprint(egomotion)


@pytest.mark.parametrize('backend', OPENVINO)
def test_openvino_settings_never_compile(monkeypatch, backend):
    from tcsfm_ros.core.threads import ThreadSettings
    runner = backends.OpenVinoNetwork(lambda: pytest.fail('the graph was read'),
                                      ThreadSettings(1, 1))
    monkeypatch.setattr(runner, '_compile', lambda shape: pytest.fail('compiled'))
    settings = runner.settings()
    assert settings['compiled'] is False and settings['intra_op'] == 1
