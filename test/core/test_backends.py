"""Inference backends and thread settings (:mod:`tcsfm_ros.core.backends`, ``core.threads``).

Numerics on the golden fill-B weights of ``shared/reference`` (the authors' architecture) and
on the shipped model (ours): each backend gives the depth of torch within 1e-4 relative and
each egomotion pass, and the 4-pass forward/inverse pose, within 1e-5 on the inputs of torch's
own 4-pass run; its first pass meets the golden numbers of the authors' code; the whole
tracker with the shipped model gives the same Estimates as torch. The thread settings are read
back from torch and from the runtimes.
"""

import importlib.util
from pathlib import Path
import sys

import pytest
import torch

from tcsfm_ros.core import threads as threads_module
from tcsfm_ros.core.backends import (BackendError, network_runner, require_backend,
                                     runner_settings)
from tcsfm_ros.core.checkpoint import load_checkpoint
from tcsfm_ros.core.config import Parameterisation
from tcsfm_ros.core.coupling import forward_inverse_egomotion
from tcsfm_ros.core.geometry.warp import WarpConvention
from tcsfm_ros.core.networks.depth import DepthNetwork, disparity_to_depth
from tcsfm_ros.core.networks.egomotion import EgomotionNetwork
from tcsfm_ros.core.threads import (apply_torch_threads, available_cores, cgroup_cpu_limit,
                                    prefer_passive_waiting, ThreadSettings)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference import fill_b_state_dict, load_json, reference_images  # noqa: E402,I100

SHIPPED = Path(__file__).resolve().parents[2] / 'models' / 'tcsfm_synthetic.pt'
RUNTIMES = [pytest.param(name, marks=pytest.mark.skipif(
    importlib.util.find_spec(name) is None or importlib.util.find_spec('onnx') is None,
    reason=f'the optional extra of {name} is not installed')) for name in ('onnxruntime',
                                                                           'openvino')]
ONE_THREAD = ThreadSettings(1, 1)


def _fill_b():
    layout = load_json('tcsfm_checkpoint_layout.json')['networks']
    depth, pose = DepthNetwork(), EgomotionNetwork()
    depth.load_state_dict(fill_b_state_dict(layout['depth']['state_dict']))
    pose.load_state_dict(fill_b_state_dict(layout['pose']['state_dict']))
    return depth.eval(), pose.eval(), Parameterisation.EULER_ADDITIVE, WarpConvention.AUTHORS


def _shipped():
    checkpoint = load_checkpoint(SHIPPED)
    depth, pose = checkpoint.networks()
    model = checkpoint.config.model
    return (depth, pose, model.parameterisation, WarpConvention(model.warp_convention.value),
            (model.image_height, model.image_width), (model.min_depth, model.max_depth))


class _Recorder:
    """A network forward that keeps every input it is given (the egomotion passes')."""

    def __init__(self, network):
        self.network, self.inputs = network, []

    def __call__(self, x):
        self.inputs.append(x.clone())
        return self.network(x)


def _compare(depth_net, pose_net, parameterisation, convention, size, k, backend, bounds):
    """Check the backend against torch on the inputs torch's own 4-pass run gives each pass.

    Depth within 1e-4 relative; every pass's output, and their sum (the 4-pass pose), within
    1e-5. Each pass is fed torch's input: the 4-pass pose is only piecewise continuous in the
    network outputs (pass n > 1 sees the target times the warp's valid mask), and with the
    random fill-B weights a pixel on the mask's edge amplifies a 1e-6 difference of pass 3 into
    ~1e-4 at pass 4 (the golden's own float32 tolerance for 4 passes at 192x640 is 4e-4 for
    that reason); the end-to-end check is on the trained model (test_tracker_estimate_...).
    """
    target, source = reference_images(*size, torch.float32)
    depth_fn = network_runner(depth_net, backend, target, 'depth', ONE_THREAD)
    pose_fn = network_runner(pose_net, backend, torch.zeros(2, 6, *size), 'egomotion',
                             ONE_THREAD)
    recorder = _Recorder(pose_net)
    with torch.inference_mode():
        sigma = torch.cat([depth_net(target), depth_net(source)])
        other_sigma = torch.cat([depth_fn(target), depth_fn(source)])
        depth_t, depth_s = (disparity_to_depth(x, *bounds)[1] for x in sigma.split(1))
        forward, inverse = forward_inverse_egomotion(
            recorder, target, source, depth_t, depth_s, k, 4, parameterisation, convention,
            final_warp=False)
        reference = torch.stack([pose_net(x) for x in recorder.inputs])
        other = torch.stack([pose_fn(x) for x in recorder.inputs])
    relative = ((other_sigma - sigma).abs() / sigma.abs()).max().item()
    assert relative <= 1e-4, f'{backend} depth differs from torch by {relative:.3g} relative'
    assert len(recorder.inputs) == 4
    error = (other - reference).abs().max().item()
    assert error <= 1e-5, f'{backend} pass outputs differ from torch by {error:.3g}'
    pose = other.sum(0)
    assert torch.allclose(reference.sum(0), torch.cat([forward.xi, inverse.xi]), atol=1e-6)
    error = (pose - reference.sum(0)).abs().max().item()
    assert error <= 1e-5, f'{backend} 4-pass pose differs from torch by {error:.3g}'
    return other


@pytest.mark.parametrize('size', [(64, 192), pytest.param((192, 640), marks=pytest.mark.slow)],
                         ids=['64x192', '192x640'])
@pytest.mark.parametrize('backend', RUNTIMES)
def test_golden_fill_b_same_as_torch_and_golden(backend, size):
    golden = load_json('tcsfm_golden_outputs.json')
    name = f'{size[0]}x{size[1]}'
    case, tolerances = golden['cases'][f'fillB_{name}'], golden['tolerances'][f'fillB_{name}']
    k = torch.tensor(golden['inputs']['sizes'][name]['K'], dtype=torch.float32)[None]
    depth_net, pose_net, parameterisation, convention = _fill_b()
    outputs = _compare(depth_net, pose_net, parameterisation, convention, size, k, backend,
                       (0.06, 2.67))
    # Pass 1 of the backend against the authors' code itself (forward direction).
    group = 'pose: first-iteration xi (fwd and inv)'
    tol = tolerances[group]['recommended_abs_tolerance_float32']
    expected = torch.tensor(case['pose_network_first_iteration']['xi_fwd'])
    error = (outputs[0, 0] - expected).abs().max().item()
    assert error <= tol, f'{backend}: first-pass xi off the golden by {error:.3g} > {tol:.3g}'


@pytest.mark.parametrize('backend', RUNTIMES)
def test_shipped_model_same_as_torch(backend):
    depth_net, pose_net, parameterisation, convention, size, bounds = _shipped()
    k = torch.tensor([[[0.6 * size[1], 0.0, size[1] / 2], [0.0, 0.6 * size[1], size[0] / 2],
                       [0.0, 0.0, 1.0]]])
    _compare(depth_net, pose_net, parameterisation, convention, size, k, backend, bounds)


@pytest.mark.parametrize('backend', RUNTIMES)
def test_runtime_thread_settings_read_back(backend):
    net = EgomotionNetwork(channels=(8,) * 7, groups=4).eval()
    runner = network_runner(net, backend, torch.zeros(2, 6, 64, 64), 'egomotion',
                            ThreadSettings(2, 1))
    runner(torch.rand(2, 6, 64, 64))
    read = runner.settings()
    assert read['intra_op'] == 2 and read['inter_op'] == 1
    if backend == 'onnxruntime':
        assert read['intra_op_allow_spinning'] == '0' == read['inter_op_allow_spinning']
    else:
        assert read['cpu_pinning'] is False and read['streams'] == 1
        assert 'f32' in read['precision'] or 'float32' in read['precision']


def test_missing_extra_is_one_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, 'onnxruntime', None)  # import fails as if absent
    with pytest.raises(BackendError, match=r"onnxruntime needs the optional extra 'onnx': "
                                           r"pip install 'tcsfm_ros\[onnx\]'"):
        require_backend('onnxruntime')
    monkeypatch.setitem(sys.modules, 'openvino', None)
    with pytest.raises(BackendError, match=r"pip install 'tcsfm_ros\[openvino\]'"):
        network_runner(DepthNetwork(8), 'openvino', torch.zeros(1, 3, 32, 32), 'depth',
                       ONE_THREAD)
    with pytest.raises(BackendError, match="'tensorrt' is not one of torch, onnxruntime"):
        require_backend('tensorrt')


@pytest.mark.auto_backend
def test_auto_is_the_fastest_installed_backend_where_one_can_run(monkeypatch):
    from tcsfm_ros.core import backends
    monkeypatch.setattr(backends, 'available_backends',
                        lambda: ['torch', 'onnxruntime', 'openvino'])
    assert backends.resolve_backend('auto', 'cpu', torch.float32) == 'openvino'
    assert backends.resolve_backend('auto', 'cpu', torch.float64) == 'torch'
    assert backends.resolve_backend('auto', 'cuda', torch.float32) == 'torch'
    assert backends.resolve_backend('onnxruntime', 'cpu', torch.float32) == 'onnxruntime'
    monkeypatch.setattr(backends, 'available_backends', lambda: ['torch', 'onnxruntime'])
    assert backends.resolve_backend('auto', 'cpu', torch.float32) == 'onnxruntime'
    monkeypatch.setattr(backends, 'available_backends', lambda: ['torch'])
    assert backends.resolve_backend('auto', 'cpu', torch.float32) == 'torch'


def test_torch_backend_is_the_network_and_threads_read_back():
    net = DepthNetwork(8).eval()
    assert network_runner(net, 'torch', torch.zeros(1, 3, 32, 32), 'depth', ONE_THREAD) is net
    before = (torch.get_num_threads(), torch.get_num_interop_threads())
    try:
        read = apply_torch_threads(ThreadSettings(1, before[1]))
        assert read['intra_op'] == 1 == torch.get_num_threads()
        assert read['inter_op'] == before[1] and read['inter_op_note'] == ''
        assert runner_settings(net)['intra_op'] == 1
    finally:
        torch.set_num_threads(before[0])


def test_thread_defaults_are_measured(tmp_path, monkeypatch):
    import os
    assert available_cores() <= len(os.sched_getaffinity(0))
    resolved = ThreadSettings.resolve(0, 1)
    assert resolved.intra_op == available_cores() and resolved.source.startswith('automatic')
    assert ThreadSettings.resolve(3, 2) == ThreadSettings(3, 2)
    with pytest.raises(ValueError, match='inference.threads'):
        ThreadSettings.resolve(-1)
    quota = tmp_path / 'cpu.max'
    quota.write_text('150000 100000\n')
    assert cgroup_cpu_limit(str(quota)) == 1.5
    quota.write_text('max 100000\n')
    assert cgroup_cpu_limit(str(quota)) is None
    monkeypatch.setattr(threads_module, 'cgroup_cpu_limit', lambda: 0.5)
    assert available_cores() == 1


def test_passive_waiting_keeps_a_users_choice():
    environ = {}
    prefer_passive_waiting(environ)
    assert environ['OMP_WAIT_POLICY'] == 'PASSIVE'
    environ = {'OMP_WAIT_POLICY': 'ACTIVE'}
    assert prefer_passive_waiting(environ) is False and environ['OMP_WAIT_POLICY'] == 'ACTIVE'


def _street_frames(camera, count=5):
    """Return ``count`` uint8 frames of the synthetic street, driving 0.8 m per frame."""
    from tcsfm_ros.core.geometry import se3
    from tcsfm_ros.data.street import StreetScene
    scene = StreetScene(seed=7, half_width_m=5.0)
    step = se3.exp(torch.tensor([0.0, 0.0, 0.8, 0.0, -0.01, 0.0], dtype=torch.float64))
    pose, frames = torch.eye(4, dtype=torch.float64), []
    for _ in range(count):
        image, _ = scene.render(camera, pose)
        frames.append((image.permute(1, 2, 0).numpy() * 255).astype('uint8'))
        pose = pose @ step
    return frames


@pytest.mark.parametrize('backend', RUNTIMES)
def test_tracker_estimate_same_as_torch(backend):
    """The whole tracker with the shipped model: the same Estimates as torch, frame by frame."""
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.tracker import Tracker
    checkpoint = load_checkpoint(SHIPPED)
    model = checkpoint.config.model
    camera = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376).scaled(
        model.image_width, model.image_height)
    frames = _street_frames(camera)
    estimates = {}
    for name in ('torch', backend):
        config = checkpoint.run_config.with_overrides({'inference.backend': name})
        tracker = Tracker(config, checkpoint.networks())
        assert tracker.forwards['depth']['backend'] == name == \
            tracker.forwards['egomotion']['backend']
        estimates[name] = [tracker.track((i + 1) * 100_000_000, frame, camera)
                           for i, frame in enumerate(frames)]
    for reference, other in zip(estimates['torch'], estimates[backend]):
        relative = (abs(other.depth - reference.depth) / reference.depth).max()
        assert relative <= 1e-4, f'depth {relative:.3g} relative'
        motion = other.previous_T_camera - reference.previous_T_camera
        motion[:3, 3] /= reference.scale  # network units, as the pose vector
        assert abs(motion).max() <= 1e-5, f'pose {abs(motion).max():.3g}'
    assert abs(estimates['torch'][-1].previous_T_camera[:3, 3]).max() > 0.1  # it moved


@pytest.mark.auto_backend
@pytest.mark.skipif(importlib.util.find_spec('openvino') is None
                    or importlib.util.find_spec('onnx') is None,
                    reason="the optional extra 'openvino' is not installed")
def test_the_default_config_runs_openvino_where_it_is_installed():
    """``inference.backend`` defaults to ``auto``: the shipped model's run config -> openvino."""
    from tcsfm_ros.core.config import Config
    from tcsfm_ros.core.tracker import Tracker
    checkpoint = load_checkpoint(SHIPPED)
    assert Config().inference.backend == 'auto' == checkpoint.run_config.inference.backend
    tracker = Tracker(checkpoint.run_config, checkpoint.networks())
    assert tracker.forwards['depth']['backend'] == 'openvino' == \
        tracker.forwards['egomotion']['backend']
    authors = Config.authors_kitti()
    assert authors.inference.backend == 'auto'
    float64 = authors.with_overrides({'inference.dtype': 'float64'})  # torch: openvino is f32
    assert Tracker(float64, checkpoint.networks()).forwards['depth']['backend'] == 'torch'


@pytest.mark.parametrize('backend', RUNTIMES)
def test_pft_keeps_the_depth_network_in_torch(backend):
    from tcsfm_ros.core.backends import tracker_forwards
    from tcsfm_ros.core.config import Config, ModelConfig
    model = ModelConfig(image_height=32, image_width=64, encoder_width=8,
                        egomotion_channels=(8,) * 7)
    depth = DepthNetwork(8).eval()
    pose = EgomotionNetwork(channels=(8,) * 7).eval()
    inference = Config().inference.__class__(backend=backend, threads=1)
    before = (torch.get_num_threads(), torch.get_num_interop_threads())
    depth_fn, pose_fn, what = tracker_forwards(inference, True, model, depth, pose, 'cpu',
                                               torch.float32)
    # torch's process-wide pools are the entry point's to size, once: a tracker leaves them.
    assert (torch.get_num_threads(), torch.get_num_interop_threads()) == before
    assert what['depth']['intra_op'] == before[0] and what['egomotion']['intra_op'] == 1
    assert depth_fn is depth and what['depth']['backend'] == 'torch'
    assert 'pft.mode' in what['depth']['note'] and what['egomotion']['backend'] == backend
    with pytest.raises(BackendError, match='inference.backend: .* runs in float32'):
        tracker_forwards(inference, False, model, depth, pose, 'cpu', torch.float64)


@pytest.mark.parametrize('backend', RUNTIMES[:1])
def test_export_onnx_writes_the_graphs_and_their_json(tmp_path, capsys, backend):
    import json

    import onnxruntime

    from tcsfm_ros.cli.main import main
    out = tmp_path / 'onnx'
    assert main(['export', str(SHIPPED), '--onnx', '--out', str(out)]) == 0
    record = json.loads((out / 'tcsfm_onnx.json').read_text())
    checkpoint = load_checkpoint(SHIPPED)
    model = checkpoint.config.model
    size = [model.image_height, model.image_width]
    assert record['preprocessing']['network_input_hw'] == size
    assert record['constants']['min_depth'] == model.min_depth
    assert record['constants']['parameterisation'] == model.parameterisation.value
    depth_net, pose_net = checkpoint.networks()
    for kind, network, channels in (('depth', depth_net, 3), ('egomotion', pose_net, 6)):
        entry = record['networks'][kind]
        assert entry['input']['shape'] == ['batch', channels] + size
        assert record['check'][kind]['max_abs_difference_from_torch'] < 1e-5
        session = onnxruntime.InferenceSession(str(out / entry['file']))
        x = torch.rand(2, channels, *size)
        got = session.run(None, {entry['input']['name']: x.numpy()})[0]
        with torch.no_grad():
            assert abs(got - network(x).numpy()).max() < 1e-5
    assert 'wrote' in capsys.readouterr().out
