"""Tests for tcsfm_ros.core.checkpoint: our format, the authors' format and every refusal."""

import os
from pathlib import Path
import sys

import pytest
import torch

from tcsfm_ros.core.checkpoint import (build_networks, Checkpoint, CheckpointError,
                                       load_checkpoint, save_checkpoint)
from tcsfm_ros.core.config import Config, EgomotionConfig, LossConfig, ModelConfig, \
    Parameterisation, WarpConventionName
from tcsfm_ros.core.networks.depth import DepthNetwork
from tcsfm_ros.core.networks.egomotion import EgomotionNetwork

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference import fill_b_state_dict, load_json  # noqa: E402,I100

LAYOUT = load_json('tcsfm_checkpoint_layout.json')
SMALL = ModelConfig(encoder_width=8, egomotion_channels=(16, 16, 16, 16, 16, 16, 16),
                    image_height=64, image_width=64)


def _small_config():
    return Config(model=SMALL, loss=LossConfig.authors_code())


def _inputs(size=64, batch=2, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(batch, 3, size, size, generator=gen),
            torch.rand(batch, 6, size, size, generator=gen))


def _perturbed_networks(model, seed=1):
    """Build networks and move BatchNorm statistics off their defaults (so they are tested)."""
    depth, egomotion = build_networks(model)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, buffer in depth.named_buffers():
            if name.endswith('running_mean'):
                buffer.copy_(0.1 * torch.randn(buffer.shape, generator=gen))
            elif name.endswith('running_var'):
                buffer.copy_(0.5 + torch.rand(buffer.shape, generator=gen))
    return depth.eval(), egomotion.eval()


def _saved_small(tmp_path, name='model.pt', **kwargs):
    config = _small_config()
    depth, egomotion = _perturbed_networks(config.model)
    path = tmp_path / name
    save_checkpoint(path, config, depth, egomotion, **kwargs)
    return path, config, depth, egomotion


def _outputs(depth, egomotion, size=64, batch=2):
    image, stacked = _inputs(size, batch)
    with torch.no_grad():
        return depth(image), egomotion(stacked)


def _authors_networks():
    depth, pose = DepthNetwork(), EgomotionNetwork()
    depth.load_state_dict(fill_b_state_dict(LAYOUT['networks']['depth']['state_dict']))
    pose.load_state_dict(fill_b_state_dict(LAYOUT['networks']['pose']['state_dict']))
    return depth, pose


@pytest.fixture(scope='module')
def authors_file(tmp_path_factory):
    """Write a best_model.pt as the authors' training script does (after one Adam step).

    Returns ``(path, depth, pose)``, the networks in eval mode (full size, the authors' layout).
    """
    path = tmp_path_factory.mktemp('authors') / 'best_model.pt'
    depth, pose = _authors_networks()
    optimizer = torch.optim.Adam([{'params': depth.parameters(), 'lr': 1e-4},
                                  {'params': pose.parameters(), 'lr': 2e-4}])
    image, stacked = _inputs(size=32, batch=2)
    loss = depth(image).mean() + pose(stacked).abs().mean()
    loss.backward()
    optimizer.step()
    depth.eval()
    pose.eval()
    torch.save({'epoch': 3, 'pose_state_dict': pose.state_dict(),
                'depth_state_dict': depth.state_dict(), 'optimizer': optimizer.state_dict(),
                'best_val_loss': 0.5}, path)
    return path, depth, pose


def _assert_names_file(error, path):
    assert str(path) in str(error.value)


class _WritesMarker:
    """Unpickling this would create ``marker`` (a stand-in for arbitrary code execution)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, 'w'))


class _MakesDirectory:
    """Unpickling this would run ``os.mkdir(marker)`` (torch blocks the whole ``posix`` module)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


REFUSED = 'refused: holds pickled objects, which could run code'


# Round trip ------------------------------------------------------------------------------

def test_round_trip_config_tensors_and_outputs(tmp_path):
    path, config, depth, egomotion = _saved_small(tmp_path, metadata={'step': 7,
                                                                      'command': ['tcsfm']})
    checkpoint = load_checkpoint(path)
    assert isinstance(checkpoint, Checkpoint)
    assert checkpoint.config == config
    for original, loaded in ((depth.state_dict(), checkpoint.depth_state_dict),
                             (egomotion.state_dict(), checkpoint.egomotion_state_dict)):
        assert list(loaded) == list(original)
        for key, tensor in original.items():
            assert loaded[key].dtype == tensor.dtype
            assert torch.equal(loaded[key], tensor), key
    assert checkpoint.metadata['step'] == 7
    assert checkpoint.metadata['command'] == ['tcsfm']
    assert checkpoint.metadata['source_format'] == 'tcsfm'
    assert checkpoint.metadata['preset'] is None
    assert checkpoint.metadata['half'] is False
    assert checkpoint.metadata['path'] == str(path)
    loaded_depth, loaded_egomotion = checkpoint.networks()
    assert not loaded_depth.training and not loaded_egomotion.training
    assert loaded_egomotion.translation_scale == config.model.translation_scale
    assert loaded_egomotion.rotation_scale == config.model.rotation_scale
    for expected, actual in zip(_outputs(depth, egomotion),
                                _outputs(loaded_depth, loaded_egomotion)):
        assert torch.equal(expected, actual)


def test_file_holds_only_plain_data_and_tensors(tmp_path):
    path, config, _, _ = _saved_small(tmp_path)
    raw = torch.load(path, map_location='cpu', weights_only=True)
    assert raw['format'] == 'tcsfm_ros.checkpoint' and raw['version'] == 1
    assert raw['config'] == config.to_dict()
    assert set(raw) == {'format', 'version', 'config', 'depth_state_dict',
                        'egomotion_state_dict', 'metadata'}
    assert all(t.device.type == 'cpu' for t in raw['depth_state_dict'].values())


def test_half_round_trip(tmp_path):
    full, _, depth, egomotion = _saved_small(tmp_path, 'full.pt')
    half = tmp_path / 'half.pt'
    save_checkpoint(half, _small_config(), depth, egomotion, half=True)
    raw = torch.load(half, map_location='cpu', weights_only=True)
    assert raw['depth_state_dict']['encoder.encoder.conv1.weight'].dtype == torch.float16
    assert raw['depth_state_dict']['encoder.encoder.bn1.num_batches_tracked'].dtype == \
        torch.int64
    checkpoint = load_checkpoint(half)
    assert checkpoint.metadata['half'] is True
    for original, loaded in ((depth.state_dict(), checkpoint.depth_state_dict),
                             (egomotion.state_dict(), checkpoint.egomotion_state_dict)):
        for key, tensor in original.items():
            assert loaded[key].dtype == tensor.dtype, key
            if tensor.is_floating_point():
                torch.testing.assert_close(loaded[key], tensor, rtol=1e-3, atol=1e-4)
            else:
                assert torch.equal(loaded[key], tensor)
    ratio = os.path.getsize(half) / os.path.getsize(full)
    assert 0.4 < ratio < 0.6, ratio
    checkpoint.networks()  # loads strictly


def test_dropped_classifier_round_trip_gives_the_same_outputs(tmp_path):
    _, _, depth, egomotion = _saved_small(tmp_path, 'full.pt')
    shipped = tmp_path / 'shipped.pt'
    save_checkpoint(shipped, _small_config(), depth, egomotion, half=True, drop_classifier=True)
    raw = torch.load(shipped, map_location='cpu', weights_only=True)
    assert not [k for k in raw['depth_state_dict'] if '.fc.' in k]
    assert 'encoder.encoder.conv1.weight' in raw['depth_state_dict']
    checkpoint = load_checkpoint(shipped)
    assert checkpoint.metadata['classifier'] == 'dropped'
    assert torch.count_nonzero(checkpoint.depth_state_dict['encoder.encoder.fc.weight']) == 0
    loaded_depth, loaded_egomotion = checkpoint.networks()
    image, pair = _inputs()
    depth.eval()
    egomotion.eval()
    with torch.no_grad():
        torch.testing.assert_close(loaded_depth(image)[0], depth(image)[0], rtol=2e-2, atol=2e-3)
        torch.testing.assert_close(loaded_egomotion(pair), egomotion(pair), rtol=2e-2, atol=2e-3)


def test_missing_classifier_without_the_marker_is_refused(tmp_path):
    _, _, depth, egomotion = _saved_small(tmp_path, 'full.pt')
    path = tmp_path / 'cut.pt'
    save_checkpoint(path, _small_config(), depth, egomotion, drop_classifier=True)
    raw = torch.load(path, map_location='cpu', weights_only=True)
    raw['metadata'].pop('classifier')
    torch.save(raw, path)
    with pytest.raises(CheckpointError, match='missing .encoder.encoder.fc.weight'):
        load_checkpoint(path)


def test_save_unwraps_data_parallel(tmp_path):
    config = _small_config()
    depth, egomotion = build_networks(config.model)
    save_checkpoint(tmp_path / 'dp.pt', config, torch.nn.DataParallel(depth), egomotion)
    checkpoint = load_checkpoint(tmp_path / 'dp.pt')
    assert list(checkpoint.depth_state_dict) == list(depth.state_dict())


def test_save_refuses_networks_that_do_not_match_the_config(tmp_path):
    depth, egomotion = build_networks(SMALL)
    path = tmp_path / 'wrong.pt'
    with pytest.raises(CheckpointError) as error:
        save_checkpoint(path, Config(), depth, egomotion)
    _assert_names_file(error, path)
    assert 'depth_state_dict' in str(error.value)
    assert list(tmp_path.iterdir()) == []


def test_save_refuses_non_plain_metadata(tmp_path):
    depth, egomotion = build_networks(SMALL)
    path = tmp_path / 'meta.pt'
    with pytest.raises(CheckpointError) as error:
        save_checkpoint(path, _small_config(), depth, egomotion,
                        metadata={'run': {'dir': Path('/tmp')}})
    _assert_names_file(error, path)
    assert 'metadata.run.dir' in str(error.value)
    assert list(tmp_path.iterdir()) == []


def test_save_is_atomic(tmp_path, monkeypatch):
    path, _, depth, egomotion = _saved_small(tmp_path)
    before = path.read_bytes()

    def crash(obj, handle):
        handle.write(b'partial')
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, 'save', crash)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, _small_config(), depth, egomotion)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_save_to_missing_folder(tmp_path):
    depth, egomotion = build_networks(SMALL)
    path = tmp_path / 'no' / 'such' / 'model.pt'
    with pytest.raises(CheckpointError) as error:
        save_checkpoint(path, _small_config(), depth, egomotion)
    _assert_names_file(error, path)


# The authors' format -------------------------------------------------------------------------

def test_layout_state_dict_loads_strictly():
    for network, name in ((DepthNetwork(), 'depth'), (EgomotionNetwork(), 'pose')):
        entries = LAYOUT['networks'][name]['state_dict']
        state = fill_b_state_dict(entries)
        network.load_state_dict(state, strict=True)
        ours = network.state_dict()
        assert list(ours) == [e['key'] for e in entries]
        assert [list(t.shape) for t in ours.values()] == [e['shape'] for e in entries]
    authors = build_networks(ModelConfig.authors_kitti())
    assert list(authors[0].state_dict()) == [
        e['key'] for e in LAYOUT['networks']['depth']['state_dict']]


def test_authors_checkpoint_with_preset(tmp_path, authors_file):
    path, depth, pose = authors_file
    assert 'exp_avg' in torch.load(path, weights_only=True)['optimizer']['state'][0]
    checkpoint = load_checkpoint(path, preset='authors_kitti')
    model = checkpoint.config.model
    assert checkpoint.config == Config.authors_kitti()
    assert model.parameterisation is Parameterisation.EULER_ADDITIVE
    assert model.warp_convention is WarpConventionName.AUTHORS
    assert (model.min_depth, model.max_depth) == (0.06, 2.67)
    assert (model.translation_scale, model.rotation_scale) == (0.01, 0.01)
    assert checkpoint.metadata['source_format'] == 'authors'
    assert checkpoint.metadata['preset'] == 'authors_kitti'
    assert checkpoint.metadata['epoch'] == 3
    assert checkpoint.metadata['best_val_loss'] == 0.5
    assert 'encoder.encoder.fc.weight' in checkpoint.depth_state_dict
    loaded_depth, loaded_pose = checkpoint.networks()
    assert torch.equal(loaded_depth.state_dict()['encoder.encoder.fc.weight'],
                       depth.state_dict()['encoder.encoder.fc.weight'])
    for expected, actual in zip(_outputs(depth, pose, 32),
                                _outputs(loaded_depth, loaded_pose, 32)):
        assert torch.equal(expected, actual)
    # Converting to our format keeps the preset's config and the weights.
    converted = tmp_path / 'converted.pt'
    save_checkpoint(converted, checkpoint.config, loaded_depth, loaded_pose,
                    metadata={'converted_from': str(path)})
    again = load_checkpoint(converted)
    assert again.config == checkpoint.config
    assert again.metadata['source_format'] == 'tcsfm'


@pytest.mark.parametrize('preset', [None, 'paper'])
def test_authors_checkpoint_needs_a_known_preset(authors_file, preset):
    path = authors_file[0]
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path, preset=preset)
    _assert_names_file(error, path)
    assert 'preset' in str(error.value)
    assert 'no usable config' in str(error.value)
    assert "'authors_kitti'" in str(error.value)


# Refusals --------------------------------------------------------------------------------

def test_missing_file(tmp_path):
    path = tmp_path / 'absent.pt'
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    assert 'does not exist' in str(error.value)


def test_directory(tmp_path):
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(tmp_path)
    _assert_names_file(error, tmp_path)
    assert 'directory' in str(error.value)


def test_empty_file(tmp_path):
    path = tmp_path / 'empty.pt'
    path.write_bytes(b'')
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    assert 'empty' in str(error.value)


@pytest.mark.parametrize('content', ['half', 'garbage'])
def test_truncated_or_corrupt_file(tmp_path, content):
    path, _, _, _ = _saved_small(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2] if content == 'half' else b'not a checkpoint\n' * 9)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    assert 'truncated or corrupt' in str(error.value)
    assert 'safety' not in str(error.value)
    assert REFUSED not in str(error.value)


@pytest.mark.parametrize('protocol', [0, 2, 4])
def test_truncated_bare_pickle_is_corrupt_not_refused(tmp_path, protocol):
    """A cut bare pickle of plain data is truncated, at every protocol.

    (Protocols 0 and 4 use opcodes the safe loader does not implement, so these are judged by
    the static scan, which needs a complete stream.)
    """
    import pickle
    path = tmp_path / 'cut.pt'
    data = pickle.dumps({'format': 'tcsfm_ros.checkpoint', 'weights': list(range(50)),
                         'names': [f'layer{i}' for i in range(20)]}, protocol=protocol)
    path.write_bytes(data[:len(data) - 20])
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    assert 'truncated or corrupt' in str(error.value)
    assert REFUSED not in str(error.value)


def test_mismatched_state_dict_names_the_keys(tmp_path):
    path, _, _, _ = _saved_small(tmp_path)
    raw = torch.load(path, map_location='cpu', weights_only=True)
    state = raw['depth_state_dict']
    state['iconvs.0.0.conv.weight'] = torch.zeros(3, 3, 3, 3)
    del state['encoder.encoder.bn1.running_var']
    state['extra.weight'] = torch.zeros(2)
    torch.save(raw, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    message = str(error.value)
    _assert_names_file(error, path)
    assert 'depth_state_dict' in message and '3 problem(s)' in message
    assert "missing 'encoder.encoder.bn1.running_var'" in message
    assert "'iconvs.0.0.conv.weight' expected [32, 32, 3, 3], found [3, 3, 3, 3]" in message
    assert "unexpected 'extra.weight' (found [2])" in message


def test_mismatch_lists_at_most_five(tmp_path):
    path, _, _, _ = _saved_small(tmp_path)
    raw = torch.load(path, map_location='cpu', weights_only=True)
    raw['config']['model']['encoder_width'] = 16  # every encoder/decoder weight mismatches
    torch.save(raw, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    message = str(error.value)
    _assert_names_file(error, path)
    assert 'model.encoder_width=16' in message
    assert message.count(' expected [') == 5
    assert 'more' in message


def test_invalid_embedded_config(tmp_path):
    path, _, _, _ = _saved_small(tmp_path)
    raw = torch.load(path, map_location='cpu', weights_only=True)
    raw['config']['model']['min_depth'] = -1.0
    torch.save(raw, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    assert 'config' in str(error.value) and 'model.min_depth' in str(error.value)


def test_malicious_pickle_is_refused_and_not_executed(tmp_path):
    marker = tmp_path / 'marker'
    path = tmp_path / 'evil.pt'
    torch.save({'format': 'tcsfm_ros.checkpoint', 'payload': _WritesMarker(marker)}, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    message = str(error.value)
    _assert_names_file(error, path)
    assert 'non-tensor Python objects' in message and 'refused for safety' in message
    assert REFUSED in message and 'truncated or corrupt' not in message
    assert 'global io.open' in message or 'global builtins.open' in message  # what would run
    assert not marker.exists()
    # The file really is hostile: an unsafe load runs the payload.
    torch.load(path, map_location='cpu', weights_only=False)
    assert marker.exists()


@pytest.mark.parametrize('layout', ['torch_zip', 'pickle_0', 'pickle_2', 'pickle_4',
                                    'training_state'])
def test_objects_refused_by_the_safe_loader_say_so(tmp_path, layout):
    """Not "truncated or corrupt": the file is whole, it holds objects that could run code.

    The payload calls ``os.mkdir``, whose module torch blocks outright (its message differs
    from the one for an unknown class); bare pickles of every protocol are read statically.
    """
    import pickle
    from tcsfm_ros.training.state import load_resume, state_path
    marker = tmp_path / 'marker'
    payload = {'format': 'tcsfm_ros.checkpoint', 'payload': _MakesDirectory(marker)}
    path = tmp_path / 'evil.pt'
    if layout == 'torch_zip':
        torch.save(payload, path)
    elif layout.startswith('pickle_'):
        path.write_bytes(pickle.dumps(payload, protocol=int(layout[-1])))
    else:
        checkpoint = tmp_path / 'last.pt'
        save_checkpoint(checkpoint, Config(model=SMALL), *build_networks(SMALL),
                        metadata={'step': 1})
        path = state_path(checkpoint)
        torch.save(payload, path)
    with pytest.raises(CheckpointError) as error:
        if layout == 'training_state':
            load_resume(tmp_path / 'last.pt')
        else:
            load_checkpoint(path)
    message = str(error.value)
    _assert_names_file(error, path)
    assert REFUSED in message, message
    assert 'truncated or corrupt' not in message
    assert 'mkdir' in message  # the global that would have run
    assert not marker.exists(), 'loading ran the payload'
    # The file really is hostile: an unsafe load runs the payload.
    with open(path, 'rb') as handle:
        pickle.load(handle) if layout.startswith('pickle_') else torch.load(
            handle, map_location='cpu', weights_only=False)
    assert marker.is_dir()


@pytest.mark.parametrize('payload', [{'weights': torch.zeros(1)}, [1, 2, 3],
                                     {'format': 'something.else'}])
def test_neither_format(tmp_path, payload):
    path = tmp_path / 'other.pt'
    torch.save(payload, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    message = str(error.value)
    assert any(text in message for text in ('neither', 'not a checkpoint', 'unknown')), message


def test_newer_version_is_refused(tmp_path):
    path, _, _, _ = _saved_small(tmp_path)
    raw = torch.load(path, map_location='cpu', weights_only=True)
    raw['version'] = 2
    torch.save(raw, path)
    with pytest.raises(CheckpointError) as error:
        load_checkpoint(path)
    _assert_names_file(error, path)
    assert 'version 2' in str(error.value)


@pytest.mark.parametrize('layout', ['legacy_pickle', 'training_state'])
def test_malicious_legacy_pickle_and_training_state_are_refused(tmp_path, layout):
    """A bare pickle (no torch zip) and a resume state file are refused the same way."""
    import pickle
    from tcsfm_ros.training.state import load_resume, state_path
    marker = tmp_path / 'marker'
    if layout == 'legacy_pickle':
        path = tmp_path / 'evil.pt'
        with open(path, 'wb') as handle:
            pickle.dump({'format': 'tcsfm_ros.checkpoint', 'payload': _WritesMarker(marker)},
                        handle, protocol=2)
        with pytest.raises(CheckpointError) as error:
            load_checkpoint(path)
        _assert_names_file(error, path)
    else:
        path = tmp_path / 'last.pt'
        save_checkpoint(path, Config(model=SMALL), *build_networks(SMALL), metadata={'step': 1})
        torch.save({'format': 'x', 'payload': _WritesMarker(marker)}, state_path(path))
        with pytest.raises(CheckpointError) as error:
            load_resume(path)
        _assert_names_file(error, state_path(path))
    assert 'Unsupported global' in str(error.value) or 'refused for safety' in str(error.value)
    assert not marker.exists(), 'loading ran the payload'


def test_run_config_is_what_the_node_and_replay_run(tmp_path, authors_file):
    # Ours: the embedded model and loss; how it was trained is not how a robot runs it.
    trained = Config(model=SMALL, loss=LossConfig.authors_code(),
                     egomotion=EgomotionConfig(iterations=2))
    path = tmp_path / 'ours.pt'
    save_checkpoint(path, trained, *build_networks(SMALL))
    run = load_checkpoint(path).run_config
    assert run == Config.run_defaults(SMALL, LossConfig.authors_code())
    assert run.egomotion.iterations == Config().egomotion.iterations != 2
    assert run.geometry.mode == 'essential' and run.geometry.step == 'road'
    # The authors': their whole preset, the paper's pipeline.
    assert load_checkpoint(authors_file[0], preset='authors_kitti').run_config == \
        Config.authors_kitti()
