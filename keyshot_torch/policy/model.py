"""The learned key-frame policy network: a small GRU with explicit recurrent state, and its streaming wrapper.

:class:`KeyframePolicyNet` takes *normalised* features and the recurrent state and returns a key-frame logit and
the new state; plain tensors in and out, so the same module trains (over whole segments with
:meth:`KeyframePolicyNet.forward_sequence`) and streams (one frame per call with :meth:`KeyframePolicyNet.forward`),
and exports to ONNX with the state as an input and an output. The state holds the memory *since the last
key-frame*: the caller resets it to :meth:`KeyframePolicyNet.initial_state` whenever a key-frame is taken, as the
features themselves restart there.

:class:`StreamingPolicy` is what is deployed: the network behind the feature normalisation
``(features - mean) / std``, returning a probability. Its inputs are the raw features of
:class:`~keyshot_torch.policy.features.PolicyFeatureExtractor`.
"""
from __future__ import annotations

import torch
from torch import nn

from ..errors import ShapeError
from .features import FEATURE_NAMES

MIN_STD = 1e-6


class KeyframePolicyNet(nn.Module):
    """GRU over the feature sequence, then an MLP head on ``[features, hidden]`` giving the key-frame logit.

    Args:
        num_features: F, the length of the feature vector.
        hidden_size: H, the GRU state size.
        head_size: width of the head's hidden layer.

    Shape:
        forward: features ``(B, F)``, state ``(B, H)`` -> logit ``(B,)``, state ``(B, H)``.
        forward_sequence: features ``(B, T, F)``, state ``(B, H)`` or None -> logits ``(B, T)``, state ``(B, H)``.
    """

    def __init__(self, num_features: int = len(FEATURE_NAMES), hidden_size: int = 32, head_size: int = 32):
        super().__init__()
        self.num_features = num_features
        self.hidden_size = hidden_size
        self.gru = nn.GRU(num_features, hidden_size, batch_first=True)
        self.head = nn.Sequential(nn.Linear(num_features + hidden_size, head_size), nn.ReLU(),
                                  nn.Linear(head_size, 1))

    def initial_state(self, batch: int = 1) -> torch.Tensor:
        """The state at a key-frame (and at the start of a sequence). Shape: ``(batch, H)``."""
        return torch.zeros(batch, self.hidden_size)

    def forward(self, features: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if features.ndim != 2 or features.shape[1] != self.num_features:
            raise ShapeError(f"KeyframePolicyNet: features must be (B, {self.num_features}), "
                             f"got {tuple(features.shape)}")
        logits, state = self.forward_sequence(features[:, None, :], state)
        return logits[:, 0], state

    def forward_sequence(self, features: torch.Tensor, state: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        if features.ndim != 3 or features.shape[2] != self.num_features:
            raise ShapeError(f"KeyframePolicyNet: feature sequences must be (B, T, {self.num_features}), "
                             f"got {tuple(features.shape)}")
        if state is None:
            state = self.initial_state(features.shape[0]).to(features)
        if state.ndim != 2 or state.shape != (features.shape[0], self.hidden_size):
            raise ShapeError(f"KeyframePolicyNet: state must be ({features.shape[0]}, {self.hidden_size}), "
                             f"got {tuple(state.shape)}")
        hidden, last = self.gru(features, state[None])
        logits = self.head(torch.cat([features, hidden], dim=2))[..., 0]
        return logits, last[0]


class StreamingPolicy(nn.Module):
    """The deployed policy: raw features -> normalisation -> :class:`KeyframePolicyNet` -> probability.

    Args:
        model: the trained network.
        mean, std: ``(F,)`` feature normalisation (std is floored at ``MIN_STD``).

    Shape: features ``(B, F)``, state ``(B, H)`` -> probability ``(B,)``, state ``(B, H)``.
    """

    def __init__(self, model: KeyframePolicyNet, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        mean = torch.as_tensor(mean, dtype=torch.float32).reshape(-1)
        std = torch.as_tensor(std, dtype=torch.float32).reshape(-1)
        if mean.shape != (model.num_features,) or std.shape != (model.num_features,):
            raise ShapeError(f"StreamingPolicy: mean and std must be ({model.num_features},), "
                             f"got {tuple(mean.shape)} and {tuple(std.shape)}")
        self.model = model
        self.register_buffer("mean", mean)
        self.register_buffer("std", std.clamp_min(MIN_STD))

    def forward(self, features: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logit, state = self.model((features - self.mean) / self.std, state)
        return torch.sigmoid(logit), state
