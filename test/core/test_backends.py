"""Inference backends and thread settings (:mod:`tcsfm_ros.core.backends`, ``core.threads``).

Numerics on the golden fill-B weights of ``shared/reference`` (the authors' architecture) and
on the shipped model (ours): each backend gives the depth of torch within 1e-4 relative and the
4-pass forward/inverse pose within 1e-5, and the 4-pass pose still meets the golden numbers of
the authors' code. The thread settings are read back from torch and from the runtimes.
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


def _compare(depth_net, pose_net, parameterisation, convention, size, k, backend, bounds):
    target, source = reference_images(*size, torch.float32)
    depth_fn = network_runner(depth_net, backend, target, 'depth', ONE_THREAD)
    stacked = torch.zeros(2, 6, *size)
    pose_fn = network_runner(pose_net, backend, stacked, 'egomotion', ONE_THREAD)
    out = {}
    with torch.inference_mode():
        for name, depth_call, pose_call in (('torch', depth_net, pose_net),
                                            (backend, depth_fn, pose_fn)):
            sigma_t, sigma_s = depth_call(target), depth_call(source)
            depth_t = disparity_to_depth(sigma_t, *bounds)[1]
            depth_s = disparity_to_depth(sigma_s, *bounds)[1]
            forward, inverse = forward_inverse_egomotion(
                pose_call, target, source, depth_t, depth_s, k, 4, parameterisation,
                convention, final_warp=False)
            out[name] = (torch.cat([sigma_t, sigma_s]), forward.xi, inverse.xi)
    reference, other = out['torch'], out[backend]
    relative = ((other[0] - reference[0]).abs() / reference[0].abs()).max().item()
    assert relative <= 1e-4, f'{backend} depth differs from torch by {relative:.3g} relative'
    for index in (1, 2):
        error = (other[index] - reference[index]).abs().max().item()
        assert error <= 1e-5, f'{backend} 4-pass pose differs from torch by {error:.3g}'
    return other


@pytest.mark.parametrize('backend', RUNTIMES)
def test_golden_fill_b_same_as_torch_and_golden(backend):
    golden = load_json('tcsfm_golden_outputs.json')
    size, key = (64, 192), 'fillB_64x192'
    k = torch.tensor(golden['inputs']['sizes']['64x192']['K'], dtype=torch.float32)[None]
    depth_net, pose_net, parameterisation, convention = _fill_b()
    # The golden depth comes from the golden sigmoid: the real head, in the golden units.
    target, source = reference_images(*size, torch.float32)
    runner = network_runner(depth_net, backend, target, 'depth', ONE_THREAD)
    with torch.inference_mode():
        sigma = runner(target)
    case, tolerances = golden['cases'][key], golden['tolerances'][key]
    expected = case['depth_network']['sigmoid_disp_target']['stats']['mean']
    assert abs(sigma.double().mean().item() - expected) < 1e-5
    _, forward_xi, _ = _compare(depth_net, pose_net, parameterisation, convention, size, k,
                                backend, (0.06, 2.67))
    group = 'iterative: accumulated xi after 4 iterations'
    tol = tolerances[group]['recommended_abs_tolerance_float32']
    error = (forward_xi[0].double() - torch.tensor(
        case['iterative_egomotion']['iterations_4']['xi_fwd_accumulated'],
        dtype=torch.float64)).abs().max().item()
    assert error <= tol, f'{backend}: 4-pass xi off the golden by {error:.3g} > {tol:.3g}'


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


def _reference_frames(size):
    """Return the golden inputs (README §3) as uint8 frames: the source, then the target."""
    target, source = reference_images(*size)
    return [(255 * image[0].permute(1, 2, 0)).round().to(torch.uint8).numpy()
            for image in (source, target)]


@pytest.mark.parametrize('backend', RUNTIMES)
def test_tracker_estimate_same_as_torch(backend):
    """The whole tracker (authors' pipeline, fill-B weights): the same Estimate as torch.

    On the golden inputs and camera. The 4-pass pose is only piecewise continuous in the
    network outputs: pass n > 1 sees the target times the warp's valid mask, so a pixel whose
    projection sits on the image border can flip with a 1e-7 difference and move the next
    pass by ~1e-4 (seen on other frames with either runtime, and between torch builds alike).
    """
    import dataclasses

    from tcsfm_ros.core.config import Config
    from tcsfm_ros.core.geometry.camera import Intrinsics
    from tcsfm_ros.core.tracker import Tracker
    size = (64, 192)
    golden_k = load_json('tcsfm_golden_outputs.json')['inputs']['sizes']['64x192']['K']
    config = Config.authors_kitti()
    config = dataclasses.replace(config, model=dataclasses.replace(
        config.model, image_height=size[0], image_width=size[1]))
    config = config.with_overrides({'scale.mode': 'network', 'input.jpeg_quality': 0})
    camera = Intrinsics(golden_k[0][0], golden_k[1][1], golden_k[0][2], golden_k[1][2],
                        size[1], size[0])
    estimates = {}
    for name in ('torch', backend):
        depth_net, pose_net, _, _ = _fill_b()
        tracker = Tracker(config.with_overrides({'inference.backend': name}),
                          (depth_net, pose_net))
        assert tracker.forwards['depth']['backend'] == name == \
            tracker.forwards['egomotion']['backend']
        estimates[name] = [tracker.track((i + 1) * 100_000_000, frame, camera)
                           for i, frame in enumerate(_reference_frames(size))]
    for reference, other in zip(estimates['torch'], estimates[backend]):
        relative = (abs(other.depth - reference.depth) / reference.depth).max()
        assert relative <= 1e-4, f'depth {relative:.3g} relative'
        motion = other.previous_T_camera - reference.previous_T_camera
        motion[:3, 3] /= reference.scale  # network units, as the pose vector
        assert abs(motion).max() <= 1e-5, f'pose {abs(motion).max():.3g}'
    assert abs(estimates['torch'][1].previous_T_camera[:3, 3]).max() > 1e-3  # it moved


@pytest.mark.parametrize('backend', RUNTIMES)
def test_pft_keeps_the_depth_network_in_torch(backend):
    from tcsfm_ros.core.backends import tracker_forwards
    from tcsfm_ros.core.config import Config, ModelConfig
    model = ModelConfig(image_height=32, image_width=64, encoder_width=8,
                        egomotion_channels=(8,) * 7)
    depth = DepthNetwork(8).eval()
    pose = EgomotionNetwork(channels=(8,) * 7).eval()
    inference = Config().inference.__class__(backend=backend, threads=1)
    depth_fn, pose_fn, what = tracker_forwards(inference, True, model, depth, pose, 'cpu',
                                               torch.float32)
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
