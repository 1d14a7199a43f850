"""Device names resolve the same way everywhere; impossible requests are named."""

import pytest
import torch

from tcsfm_ros.core.device import select_device


def test_device_names():
    assert select_device('cpu') == torch.device('cpu')
    expected = 'cuda' if torch.cuda.is_available() else 'cpu'
    assert select_device('auto').type == expected
    with pytest.raises(ValueError, match="'nonsense'"):
        select_device('nonsense')
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="'cuda:1' requested but CUDA is not available"):
            select_device('cuda:1')
