"""``tcsfm export --onnx``: both networks as ONNX files plus a JSON of what surrounds them.

The folder gets ``depth.onnx``, ``egomotion.onnx`` (:func:`tcsfm_ros.core.backends.export_onnx`:
opset 17, float32, NCHW, the model's input height and width fixed, the batch dynamic) and
``tcsfm_onnx.json``: the input and output of each graph, the pre-processing a runtime must do
before them, the constants after them (the depth head's range and unit, the pose vector's
parameterisation and units), and what stays outside the graphs (the warp between the
egomotion passes, scale recovery). The files are meant for a runtime such as TensorRT on a
Jetson; only ONNX Runtime and OpenVINO run them in this repository's tests.
"""

import hashlib
import json
from pathlib import Path
from typing import Dict, Optional

import torch

from tcsfm_ros.core.backends import export_onnx, NETWORK_IO, OPSET
from tcsfm_ros.core.networks.depth import INPUT_MEAN, INPUT_STD

#: The JSON file next to the graphs.
BUNDLE_JSON = 'tcsfm_onnx.json'


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def bundle_description(config, files: Dict[str, bytes]) -> Dict[str, object]:
    """Return the JSON record of the exported ``files`` (``{'depth': bytes, ...}``)."""
    model, inputs = config.model, config.input
    height, width = model.image_height, model.image_width
    depth_in, depth_out = NETWORK_IO['depth']
    ego_in, ego_out = NETWORK_IO['egomotion']
    return {
        'format': 'tcsfm_onnx/1', 'opset': OPSET, 'torch': torch.__version__,
        'networks': {
            'depth': {
                'file': 'depth.onnx', 'sha256': _sha256(files['depth']),
                'input': {'name': depth_in, 'shape': ['batch', 3, height, width],
                          'dtype': 'float32', 'layout': 'NCHW',
                          'meaning': 'RGB in [0, 1] at the network input size'},
                'output': {'name': depth_out, 'shape': ['batch', 1, height, width],
                           'dtype': 'float32', 'meaning': 'sigmoid disparity in [0, 1]'}},
            'egomotion': {
                'file': 'egomotion.onnx', 'sha256': _sha256(files['egomotion']),
                'input': {'name': ego_in, 'shape': ['batch', 6, height, width],
                          'dtype': 'float32', 'layout': 'NCHW',
                          'meaning': 'channels 0-2 the target RGB in [0, 1] (times the warp '
                                     'valid mask from pass 2 on), 3-5 the source RGB (pass 1) '
                                     'or the source warped into the target with the current '
                                     'pose (passes 2..N)'},
                'output': {'name': ego_out, 'shape': ['batch', 6],
                           'dtype': 'float32',
                           'meaning': 'pose vector [t (depth units), r (rad)] ~ '
                                      'log(target_T_source); passes add their outputs'}}},
        'preprocessing': {
            'network_input_hw': [height, width], 'colour': 'RGB', 'scale': '1/255',
            'normalisation': f'inside the graphs: (x - {INPUT_MEAN}) / {INPUT_STD}',
            'crop_to_aspect': inputs.crop, 'resize': inputs.resize,
            'jpeg_quality_round_trip': inputs.jpeg_quality,
            'intrinsics_scaling': inputs.intrinsics_scaling},
        'constants': {
            'min_depth': model.min_depth, 'max_depth': model.max_depth,
            'depth_unit_m': model.depth_unit_m,
            'disparity_to_depth': 'disp = 1/max_depth + (1/min_depth - 1/max_depth) * sigma; '
                                  'depth = 1 / disp (depth units)',
            'translation_scale_in_graph': model.translation_scale,
            'rotation_scale_in_graph': model.rotation_scale,
            'parameterisation': model.parameterisation.value,
            'warp_convention': model.warp_convention.value,
            'egomotion_iterations': config.egomotion.iterations},
        'outside_the_graphs': [
            'the warp between egomotion passes (tcsfm_ros/core/geometry/warp.py, with the '
            'recorded warp_convention) and the pose parameterisation',
            'scale recovery (scale.mode) and the integration of the trajectory'],
        'tensorrt': 'not tested here (no TensorRT in this environment); the operators of '
                    'each graph are listed under operators',
        'operators': {kind: _operators(data) for kind, data in files.items()},
    }


def _operators(data: bytes):
    import onnx
    return sorted({node.op_type for node in onnx.load_from_string(data).graph.node})


def write_onnx_bundle(config, networks, out, check_with_onnxruntime: bool = True,
                      source: Optional[str] = None) -> Dict[str, object]:
    """Export ``networks`` (depth, egomotion) of ``config`` into the folder ``out``.

    Returns the JSON record (also written to ``out/tcsfm_onnx.json``). With
    ``check_with_onnxruntime`` and ONNX Runtime installed, each graph is run once on random
    input and its largest difference from torch is recorded under ``check``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    depth_network, egomotion_network = networks
    height, width = config.model.image_height, config.model.image_width
    examples = {'depth': torch.rand(1, 3, height, width, generator=torch.Generator()
                                    .manual_seed(0)),
                'egomotion': torch.rand(2, 6, height, width, generator=torch.Generator()
                                        .manual_seed(1))}
    modules = {'depth': depth_network.float().eval(), 'egomotion': egomotion_network.float()
               .eval()}
    files = {kind: export_onnx(modules[kind], examples[kind], kind) for kind in modules}
    for kind, data in files.items():
        (out / f'{kind}.onnx').write_bytes(data)
    record = bundle_description(config, files)
    if source is not None:
        record['source'] = source
    if check_with_onnxruntime:
        record['check'] = _check(files, modules, examples)
    (out / BUNDLE_JSON).write_text(json.dumps(record, indent=1) + '\n')
    return record


def _check(files, modules, examples) -> Dict[str, object]:
    from tcsfm_ros.core.backends import BackendError, OnnxRuntimeNetwork
    from tcsfm_ros.core.threads import ThreadSettings
    try:
        check = {}
        for kind, data in files.items():
            runner = OnnxRuntimeNetwork(data, ThreadSettings(1, 1))
            with torch.no_grad():
                difference = (runner(examples[kind]) - modules[kind](examples[kind])).abs()
            check[kind] = {'max_abs_difference_from_torch': float(difference.max()),
                           'runtime': f'onnxruntime {runner.version}'}
        return check
    except BackendError as error:
        return {'skipped': str(error)}
