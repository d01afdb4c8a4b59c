import os
import warnings

import pytest

os.environ.setdefault("USE_HUB_KERNELS", "0")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
warnings.filterwarnings("ignore", message='.*"Matplotlib" related API features.*')


@pytest.fixture(autouse=True)
def _pin_threads():
    import torch

    torch.set_num_threads(1)
    yield
