"""Stereo: dataset loaders, metrics and protocols, methods, evaluation and tables."""

from .datasets import DATASETS, Dataset, open_dataset
from .methods import Method, Prediction, PredictionsMethod, SGBMMethod, open_method
from .metrics import bad_error, d1_error, end_point_error, fill_background, image_stats
from .protocols import PROTOCOLS, Protocol, get_protocol

__all__ = [
    "DATASETS", "Dataset", "open_dataset", "Method", "Prediction", "PredictionsMethod", "SGBMMethod",
    "open_method", "bad_error", "d1_error", "end_point_error", "fill_background", "image_stats",
    "PROTOCOLS", "Protocol", "get_protocol",
]
