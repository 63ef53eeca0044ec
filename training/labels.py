"""Teacher labels, student roll-outs, DAgger relabelling and key-frame scores.

The teacher is :class:`~keyshot_torch.selectors.geometric.GeometricSelector` on oracle observations (3D map points
with normals, true poses, IMU). The student sees only the features of
:class:`~keyshot_torch.policy.features.PolicyFeatureExtractor`, computed against *its own* last key-frame.

Segments. Training examples are segments ``(K_i, K_{i+1}]``: the frames after a key-frame up to and including the
next one (the last segment runs to the end of the sequence). The student's recurrent state and its features restart
at every key-frame, so a segment is a self-contained example. Frame 0 is a key-frame by definition and belongs to
no segment.

Behaviour cloning: the key-frames are the teacher's, the features are computed against them, and the label of a
frame is 1 exactly at the teacher's key-frames.

DAgger relabelling (:func:`dagger_labels`): the key-frames are the student's own (a roll-out), and the teacher
answers, for each frame t of a segment starting at the student's key-frame K, "given K as the last key-frame,
would I have taken a key-frame by now?". Label 1 from the teacher's first key-frame after K on, 0 before. So a
student that fires too early is told "not yet", one that is late is told "now" on every overdue frame. How the
teacher is made to answer that:

* Visual criteria (IND zones, threshold, balance, coverage): their state is a function of the key-frame alone
  (its zone record; the reference frame R is the frame after K; the candidate window opens after K). A fresh
  selector with the IMU trigger off, started at K (which it takes as its first frame), is therefore exactly the
  teacher's visual state given K; its first key-frame after K is the visual answer ``j_v``. Its balance window
  may look up to ``balance_window`` frames beyond the segment, as the teacher would.
* IMU trigger: its state after a key-frame is taken as its state after its own firing (:func:`imu_answer`):
  disarmed for the refractory period from K, then re-referenced, then firing on a change of acceleration; its
  first firing after K is the IMU answer ``j_i``. Why not the trigger's rule for other criteria's key-frames
  (re-anchor the reference at K, stay armed)? Under hand shake the change between consecutive frames often
  exceeds the threshold, so a student key-frame one frame before the teacher's would be answered "take the next
  frame too", teaching the student to take key-frames in pairs (measured in a first run with that rule:
  validation key-frame count +96 %, F1 0.69 -> 0.62 after one DAgger round). Seen from K, the disarmed trigger
  gives the teacher's own spacing of IMU key-frames.
* The label of t in ``(K, K']`` is ``t >= min(j_v, j_i)``.

With the student's key-frames equal to the teacher's, the relabelling gives back the teacher's labels: exactly with
the IMU trigger off, and up to the differences listed in :func:`dagger_labels` with it on.
"""
from __future__ import annotations

import dataclasses
import threading
from typing import Sequence

import numpy as np

from keyshot_torch.evaluation.selection import keyframe_tolerance_match
from keyshot_torch.policy.features import FEATURE_NAMES, PolicyFeatureExtractor
from keyshot_torch.selectors.base import run_selector
from keyshot_torch.selectors.geometric import GeometricConfig, GeometricSelector, ImuTrigger
from keyshot_torch.selectors.learned import LearnedConfig, LearnedSelector
from keyshot_torch.stream import drive
from keyshot_torch.types import FrameObservation, ImuSamples

from .config import EvaluationConfig


def teacher_keyframes(observations: Sequence[FrameObservation], config: GeometricConfig
                      ) -> tuple[np.ndarray, list[str | None]]:
    """The teacher's decisions: ``(N,)`` bool key-frame flags and the reason per frame."""
    decisions, _ = run_selector(GeometricSelector(config), observations)
    return np.array([d.is_keyframe for d in decisions]), [d.reason for d in decisions]


def segments(keyframes: np.ndarray) -> list[slice]:
    """The frame ranges ``(K_i, K_{i+1}]`` (as slices) of a key-frame flag sequence; frame 0 is in none."""
    keys = np.flatnonzero(keyframes)
    n = len(keyframes)
    bounds = [0] + [int(k) for k in keys if k > 0] + ([n - 1] if not keyframes[-1] else [])
    return [slice(a + 1, b + 1) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


class _TeacherForcedFeatures:
    """A stage giving each frame's policy features against the last of the given key-frames before it."""

    latency = 0

    def __init__(self, keyframes: np.ndarray):
        self.keyframes = keyframes
        self.extractor = PolicyFeatureExtractor()
        self.position = 0

    def process(self, obs: FrameObservation) -> list[np.ndarray]:
        features = self.extractor.step(obs)
        if self.keyframes[self.position] or self.position == 0:
            self.extractor.mark_keyframe()
        self.position += 1
        return [features]

    def finish(self) -> list[np.ndarray]:
        return []


def teacher_forced_features(observations: Sequence[FrameObservation], keyframes: np.ndarray) -> np.ndarray:
    """Features of every frame against the last of ``keyframes`` before it. Shape: ``(N, F)`` float32."""
    rows = drive(observations, _TeacherForcedFeatures(keyframes)).outputs
    return np.array(rows, dtype=np.float32).reshape(len(observations), len(FEATURE_NAMES))


def rollout(policy, observations: Sequence[FrameObservation], threshold: float = LearnedConfig.threshold
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the student (a :class:`TorchPolicy` or :class:`OnnxPolicy`) as :class:`LearnedSelector`.

    Returns features ``(N, F)`` float32 (against the student's own key-frames), key-frame flags ``(N,)`` bool and
    probabilities ``(N,)``.
    """
    selector = LearnedSelector(LearnedConfig(threshold=threshold), policy=policy)
    decisions, stats = run_selector(selector, observations)
    features = np.array([[s[name] for name in FEATURE_NAMES] for s in stats], dtype=np.float32)
    return features, np.array([d.is_keyframe for d in decisions]), np.array([s["probability"] for s in stats])


def visual_answer(observations: Sequence[FrameObservation], key: int, stop: int, config: GeometricConfig
                  ) -> int | None:
    """The first frame after ``key`` that the teacher's visual criteria take given ``key`` as the last key-frame,
    if it is at most ``stop``; else None."""
    selector = GeometricSelector(dataclasses.replace(config, imu=False))
    answer: list[int | None] = []
    done = threading.Event()
    processed = [key - 1]  # the position of the latest frame processed

    def take(obs: FrameObservation | None, decisions) -> None:
        for d in decisions:
            if done.is_set():
                return
            if d.index > stop:
                answer.append(None)
            elif d.is_keyframe and d.index > key:
                answer.append(d.index)
            if answer:
                done.set()
        if obs is not None:
            processed[0] += 1
            if processed[0] - selector.latency > stop:
                done.set()

    drive(observations[key:], selector, each=take, stop=done)
    return answer[0] if answer else None


def _imu_window(observations: Sequence[FrameObservation], index: int, window_s: float) -> ImuSamples:
    """The IMU samples of frame ``index`` and of as many frames before it as cover ``window_s`` seconds."""
    t_from = observations[index].t_ns - window_s * 1e9
    first = index
    while first > 0 and not (len(observations[first].imu) and observations[first].imu.t_ns[0] <= t_from):
        first -= 1
    blocks = [observations[k].imu for k in range(first, index + 1)]
    return ImuSamples(np.concatenate([b.t_ns for b in blocks]), np.concatenate([b.gyro_rad_s for b in blocks]),
                      np.concatenate([b.accel_m_s2 for b in blocks]))


def imu_answer(observations: Sequence[FrameObservation], key: int, stop: int, config: GeometricConfig
               ) -> int | None:
    """The first frame in ``(key, stop]`` at which the teacher's IMU trigger fires given ``key`` as the last
    key-frame, taken as if the trigger had fired there: disarmed for ``imu_refractory_s``, re-referenced at the
    re-arm frame R (the first frame at least that long after K, with a full window of samples), then firing at the
    first frame whose change since R exceeds the threshold. None when it does not fire by ``stop``."""
    t_rearm = observations[key].t_ns + int(round(config.imu_refractory_s * 1e9))
    rearm = next((k for k in range(key + 1, stop + 1) if observations[k].t_ns >= t_rearm), None)
    if rearm is None:
        return None
    trigger = ImuTrigger(dataclasses.replace(config.imu_trigger, refractory_s=0.0))
    obs = observations[rearm]
    trigger.update(obs.index, obs.t_ns, _imu_window(observations, rearm, config.imu_window_s))
    for k in range(rearm + 1, stop + 1):
        obs = observations[k]
        if trigger.update(obs.index, obs.t_ns, obs.imu)[1]:
            return k
    return None


def dagger_labels(observations: Sequence[FrameObservation], keyframes: np.ndarray, config: GeometricConfig
                  ) -> np.ndarray:
    """The teacher's labels given the student's ``keyframes`` (``(N,)`` bool); see the module docstring.

    Differences from the teacher's own labels when the student's key-frames are the teacher's (both criteria on):
    after a *visual* key-frame the teacher's IMU trigger is not disarmed, here it is; and where the trigger fires
    inside an open balance window the teacher drops the window and takes the IMU frame, whereas here the visual
    answer stands.

    Shape: ``(N,)`` float32 (frame 0 is 1: the first frame).
    """
    labels = np.zeros(len(observations), dtype=np.float32)
    labels[0] = 1.0
    for seg in segments(keyframes):
        key, stop = seg.start - 1, seg.stop - 1
        answers = [visual_answer(observations, key, stop, config) if config.ind else None,
                   imu_answer(observations, key, stop, config) if config.imu else None]
        answers = [a for a in answers if a is not None]
        if answers:
            labels[min(answers):seg.stop] = 1.0
    return labels


def keyframe_scores(predicted: np.ndarray, teacher: np.ndarray, tolerance: int = EvaluationConfig.tolerance
                    ) -> dict[str, float]:
    """F1, precision and recall of one-to-one matching within ``tolerance`` frames, the matched pairs and the
    key-frame counts; frame 0 (a key-frame for every selector) is left out."""
    pred, true = np.flatnonzero(predicted[1:]) + 1, np.flatnonzero(teacher[1:]) + 1
    score = keyframe_tolerance_match(pred.tolist(), true.tolist(), tolerance)
    return {"f1": score.f1, "precision": score.precision, "recall": score.recall, "matched": len(score.pairs),
            "keyframes": int(len(pred)), "teacher_keyframes": int(len(true))}
