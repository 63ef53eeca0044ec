"""The learned key-frame selector: the policy trained by ``keyshot train`` on the geometric selector's choices.

Per frame: :class:`~keyshot_torch.policy.features.PolicyFeatureExtractor` computes the features against the
selector's own last key-frame (2D tracks and IMU only, so it runs without a 3D map), the policy returns a
probability, and the frame is a key-frame when ``probability > threshold``. At a key-frame the extractor takes the
frame as its new key-frame and the policy's recurrent state restarts from its initial state. The first frame is
always a key-frame (reason ``"first"``); the others have reason ``"learned"``. Latency 0.

Stats per frame: ``probability`` and every feature of :data:`~keyshot_torch.policy.features.FEATURE_NAMES`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from ..errors import InputError
from ..policy.features import FEATURE_NAMES, PolicyFeatureExtractor, check_threshold
from ..types import Decision, FrameObservation
from .base import FIRST, Selector, keyframe, non_key

if TYPE_CHECKING:
    from ..policy.runtime import OnnxPolicy, TorchPolicy

REASON = "learned"


@dataclass(frozen=True)
class LearnedConfig:
    """Settings of :class:`LearnedSelector`: ``policy`` is an exported ``.onnx`` (runtime ``onnx``) or a policy
    file / training checkpoint (runtime ``torch``); a frame is a key-frame when its probability exceeds
    ``threshold``."""

    policy: str = ""
    threshold: float = 0.5
    runtime: Literal["onnx", "torch"] = "onnx"

    def __post_init__(self):
        check_threshold(self.threshold, "LearnedConfig.threshold")


class LearnedSelector(Selector):
    """The learned policy (GRU on 2D-track and IMU features) as a selector.

    The policy file is loaded (and its feature contract checked) at construction; without a ``policy`` path the
    selector can be listed but raises :class:`InputError` at its first frame. ``policy`` may also be given as a
    loaded :class:`TorchPolicy` or :class:`OnnxPolicy` (training rolls its student out this way).
    """

    name = "learned"
    stats_keys = ("probability",) + FEATURE_NAMES

    def __init__(self, config: LearnedConfig | None = None, policy: TorchPolicy | OnnxPolicy | None = None):
        super().__init__()
        self.config = config or LearnedConfig()
        if policy is None and self.config.policy:
            from ..policy.runtime import load_policy  # torch and onnxruntime only when a policy is used

            policy = load_policy(self.config.policy, self.config.runtime)
        self.policy = policy
        self._features = PolicyFeatureExtractor()
        self.reset()

    def reset(self) -> None:
        self._features.reset()
        self._state = None
        self._started = False
        self.last_stats = {}

    def process(self, obs: FrameObservation) -> list[Decision]:
        if self.policy is None:
            raise InputError("selector learned: no policy given (set policy: PATH to an exported .onnx file)")
        features = self._features.step(obs)
        probability, state = self.policy.step(features, self._state)
        self._record(probability=probability, **dict(zip(FEATURE_NAMES, features.tolist())))
        if not self._started:
            self._started = True
            decision = keyframe(obs, FIRST)
        elif probability > self.config.threshold:
            decision = keyframe(obs, REASON)
        else:
            self._state = state
            return [non_key(obs)]
        self._features.mark_keyframe()
        self._state = None
        return [decision]
