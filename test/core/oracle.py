"""Oracle networks: exact depth and exact motion of a rendered sequence, for sign tests.

The oracle recognises a frame by exact pixel equality, so it must be fed the rendered images
at network resolution (the tracker's resize is then the identity).
"""

import numpy as np
import torch
from torch import nn

from tcsfm_ros.core.config import Parameterisation
from tcsfm_ros.core.geometry import se3
from tcsfm_ros.core.geometry.camera import Intrinsics
from tcsfm_ros.data.street import StreetScene

HEIGHT, WIDTH = 64, 192
INTRINSICS = Intrinsics(718.856, 718.856, 607.1928, 185.2157, 1241, 376).scaled(WIDTH, HEIGHT)
MIN_DEPTH, MAX_DEPTH = 0.5, 100.0


def render_sequence(frames=8):
    """Drive forward 1 m per frame with a gentle left turn; return images, depths and poses."""
    scene = StreetScene(seed=4, half_width_m=5.0)
    world_T_camera = torch.eye(4, dtype=torch.float64)
    step = se3.exp(torch.tensor([0.0, 0.0, 1.0, 0.0, -0.02, 0.0], dtype=torch.float64))
    images, depths, poses = [], [], []
    for _ in range(frames):
        image, depth = scene.render(INTRINSICS, world_T_camera)
        images.append((image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        depths.append(depth)
        poses.append(world_T_camera.clone())
        world_T_camera = world_T_camera @ step
    return images, depths, poses


class Lookup:
    """Find which rendered frame a network input shows (exact pixel equality)."""

    def __init__(self, images):
        self.tensors = [torch.from_numpy(i).permute(2, 0, 1).float() / 255.0 for i in images]

    def find(self, tensor):
        for index, known in enumerate(self.tensors):
            if tensor.shape == known.shape and torch.equal(tensor, known):
                return index
        return None


class OracleDepth(nn.Module):
    """Return the sigmoid disparity that decodes to the exact depth of the frame shown."""

    def __init__(self, lookup, depths):
        super().__init__()
        self.lookup, self.depths = lookup, depths

    def forward(self, images):
        out = []
        for image in images:
            depth = self.depths[self.lookup.find(image)].clamp(MIN_DEPTH, MAX_DEPTH)
            min_disp, max_disp = 1 / MAX_DEPTH, 1 / MIN_DEPTH
            out.append(((1 / depth - min_disp) / (max_disp - min_disp)).float())
        return torch.stack(out)


class OracleEgomotion(nn.Module):
    """Return the exact xi on the first pass and zero corrections on the feedback passes."""

    def __init__(self, lookup, poses, parameterisation):
        super().__init__()
        self.lookup, self.poses, self.parameterisation = lookup, poses, parameterisation

    def forward(self, stacked):
        out = []
        for sample in stacked:
            target, source = self.lookup.find(sample[:3]), self.lookup.find(sample[3:])
            if target is None or source is None:
                out.append(torch.zeros(6))
                continue
            target_T_source = se3.inverse(self.poses[target]) @ self.poses[source]
            if self.parameterisation is Parameterisation.SE3_EXP:
                out.append(se3.log(target_T_source).float())
            else:  # the warp uses euler(-xi) as source_T_target
                out.append(-se3.euler_mat2vec(se3.inverse(target_T_source)).float())
        return torch.stack(out)


def oracle_networks(images, depths, poses, parameterisation):
    """Return ``(depth, egomotion)`` oracles for a rendered sequence."""
    lookup = Lookup(images)
    return OracleDepth(lookup, depths), OracleEgomotion(lookup, poses, parameterisation)
