"""The one pre-processing (:mod:`tcsfm_ros.core.preprocess`) and the authors' pipeline fields."""

import io

import cv2
import numpy as np
from PIL import Image
import pytest
import torch

from tcsfm_ros.core.config import Config, ConfigError, ModelConfig, Parameterisation
from tcsfm_ros.core.coupling import (average_forward_inverse, combine_forward_inverse,
                                     motion_from_vector, target_T_source_from_vector)
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.core.preprocess import (jpeg_round_trip, network_input, PreprocessError,
                                       to_tensor)
from tcsfm_ros.core.scale import dnet_surface_normals, estimate_camera_height

SMALL = ModelConfig(image_height=32, image_width=96, encoder_width=16)
CAMERA = Intrinsics(100.0, 100.0, 60.0, 20.0, 120, 40)


def _image(channels=3, seed=0):
    shape = (40, 120) if channels == 1 else (40, 120, channels)
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def _config(**input_fields):
    return Config(model=SMALL).with_overrides({f'input.{k}': v for k, v in input_fields.items()})


def test_area_is_opencv_inter_area_and_mono_is_replicated_first():
    grey = _image(1)
    out = network_input(grey, CAMERA, _config())
    expected = cv2.resize(np.repeat(grey[:, :, None], 3, axis=2), (96, 32),
                          interpolation=cv2.INTER_AREA)
    assert out.was_mono and np.array_equal(out.image, expected)
    # Pixel-centre K for our models: cx' = (cx + 0.5) s - 0.5.
    assert out.intrinsics == Intrinsics(80.0, 80.0, 60.5 * 0.8 - 0.5, 20.5 * 0.8 - 0.5, 96, 32)


def test_lanczos_and_jpeg_are_pillows_on_the_grey_image():
    grey = _image(1, seed=1)
    out = network_input(grey, CAMERA, _config(resize='lanczos', jpeg_quality=75,
                                              intrinsics_scaling='plain'))
    resized = Image.fromarray(grey).resize((96, 32), Image.LANCZOS)
    buffer = io.BytesIO()
    resized.save(buffer, format='JPEG', quality=75)
    decoded = np.asarray(Image.open(io.BytesIO(buffer.getvalue())).convert('RGB'))
    assert np.array_equal(out.image, decoded)
    assert not np.array_equal(out.image[..., 0], np.asarray(resized))  # the JPEG did change it
    assert out.intrinsics == Intrinsics(80.0, 80.0, 48.0, 16.0, 96, 32)  # plain scaling


def test_colour_jpeg_round_trip_keeps_rgb_and_quality_matters():
    colour = _image(3, seed=2)
    low, high = jpeg_round_trip(colour, 10), jpeg_round_trip(colour, 95)
    assert low.shape == high.shape == colour.shape and low.dtype == np.uint8
    assert np.abs(high.astype(int) - colour).mean() < np.abs(low.astype(int) - colour).mean()


def test_intrinsics_scaling_model_follows_the_warp_convention():
    authors = Config.authors_kitti().with_overrides({'input.intrinsics_scaling': 'model'})
    camera = Intrinsics(700.0, 700.0, 600.0, 180.0, 1280, 384)
    image = np.zeros((384, 1280, 3), dtype=np.uint8)
    k = network_input(image, camera, authors)
    assert k.intrinsics.cx == 600.0 * 0.5  # the authors' warp: plain


def test_to_tensor_is_a_true_division_in_the_dtype():
    values = np.arange(256, dtype=np.uint8).reshape(16, 16, 1).repeat(3, axis=2)
    for dtype in (torch.float32, torch.float64):
        tensor = to_tensor(values, 'cpu', dtype)
        assert tensor.dtype == dtype and tensor.shape == (1, 3, 16, 16)
        expected = torch.arange(256, dtype=dtype).reshape(16, 16) / 255
        assert torch.equal(tensor[0, 1], expected)


@pytest.mark.parametrize('field, value', [('resize', 'bicubic'), ('jpeg_quality', 101),
                                          ('jpeg_quality', -1), ('intrinsics_scaling', 'half')])
def test_bad_input_fields_are_refused_naming_them(field, value):
    with pytest.raises(ConfigError, match=f'input.{field}'):
        _config(**{field: value})


@pytest.mark.parametrize('override', [{'egomotion.average': 'mean'},
                                      {'egomotion.integration': 'euler'},
                                      {'scale.ground_normals': 'sobel'},
                                      {'inference.dtype': 'float16'}])
def test_bad_pipeline_fields_are_refused_naming_them(override):
    with pytest.raises(ConfigError, match=list(override)[0].replace('.', r'\.')):
        Config().with_overrides(override)


def test_bad_images_are_refused_with_the_reason():
    with pytest.raises(PreprocessError, match='uint8'):
        network_input(_image(3).astype(np.float32), CAMERA, _config())
    with pytest.raises(PreprocessError, match='intrinsics are for'):
        network_input(_image(3)[:, :100], CAMERA, _config())


def test_vector_average_and_se3_exp_integration():
    torch.manual_seed(0)
    forward, inverse = 0.05 * torch.randn(3, 6, dtype=torch.float64), \
        0.05 * torch.randn(3, 6, dtype=torch.float64)
    euler = Parameterisation.EULER_ADDITIVE
    vector = average_forward_inverse(forward, inverse, euler, 'vector', 'se3_exp')
    assert torch.allclose(vector, se3.exp((forward - inverse) / 2), atol=1e-15)
    # Our default is the SE(3) mean of the warp-consistent transforms, as before.
    assert torch.equal(average_forward_inverse(forward, inverse, euler),
                       combine_forward_inverse(forward, inverse, euler))
    # The two integrations coincide for SE(3)-exponential models, not for Euler ones.
    exp_model = Parameterisation.SE3_EXP
    assert torch.allclose(motion_from_vector(forward, exp_model, 'se3_exp'),
                          motion_from_vector(forward, exp_model, 'warp'), atol=1e-15)
    assert not torch.allclose(motion_from_vector(forward, euler, 'se3_exp'),
                              target_T_source_from_vector(forward, euler), atol=1e-6)


def test_dnet_normals_and_height_of_a_known_plane():
    """A road 1.5 m below a level camera: normal (0, +-1, 0) and height 1.5 m exactly."""
    height, width = 24, 40
    k = torch.tensor([[[30.0, 0, 20.0], [0, 30.0, 2.0], [0, 0, 1]]], dtype=torch.float64)
    v = torch.arange(height, dtype=torch.float64)[:, None].expand(height, width)
    depth = (1.5 * 30.0 / (v - 2.0)).clamp(min=0.5)  # rows below the horizon see the road
    depth = torch.where(v > 2.0, depth, torch.full_like(depth, 50.0))[None, None]
    points = torch.linalg.inv(k[0]) @ torch.stack(
        [torch.arange(width, dtype=torch.float64).expand(height, width), v,
         torch.ones(height, width, dtype=torch.float64)]).reshape(3, -1)
    points = (points * depth.reshape(1, -1)).reshape(1, 3, height, width)
    normals = dnet_surface_normals(points)
    road = (v[None, None] > 4).expand(1, 3, height, width)
    assert torch.allclose(normals[:, 1][road[:, 1]].abs(), torch.ones(1, dtype=torch.float64),
                          atol=1e-12)
    ground = estimate_camera_height(depth, k, (0.0, -1.0, 0.0), normals='dnet')
    assert bool(ground.valid[0]) and abs(float(ground.height[0]) - 1.5) < 1e-12
