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


def _devices() -> list[str]:
    """The devices tensor tests run on: the CPU always, CUDA where a GPU is present (as kornia's suite does).

    ``AQUASTEREO_TEST_DEVICES=cpu,cuda`` names them instead (e.g. ``cuda`` alone on a GPU machine).
    """
    named = os.environ.get("AQUASTEREO_TEST_DEVICES")
    if named:
        return [d.strip() for d in named.split(",") if d.strip()]
    import torch

    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=_devices())
def device(request):
    """A torch device name; a test that takes it runs once per device of :func:`_devices`."""
    return request.param
