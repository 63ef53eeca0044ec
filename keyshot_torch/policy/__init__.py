"""The learned key-frame policy: features from 2D tracks and the IMU, a small GRU, torch and ONNX runtimes.

Nothing here imports Lightning, ``training`` or ``export``. The features need only numpy; the model and the
runtimes (torch, and onnxruntime only when an ONNX policy is loaded) are imported on first use, so that
``keyshot_torch.selectors`` stays light.
"""
from importlib import import_module

from .features import FEATURE_NAMES, POLICY_VERSION, PolicyFeatureExtractor

_LAZY = {"KeyframePolicyNet": "model", "StreamingPolicy": "model", "OnnxPolicy": "runtime",
         "PolicyBundle": "runtime", "TorchPolicy": "runtime", "load_policy": "runtime", "read_bundle": "runtime",
         "save_bundle": "runtime"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["FEATURE_NAMES", "POLICY_VERSION", "PolicyFeatureExtractor", *_LAZY]
