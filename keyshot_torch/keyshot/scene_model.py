"""Scene models, key models and revisits / loop closures (key-shot method, step 5).

Every frame gives ``D_t``: a grid (6 x 6 by default) of gray-value histograms (16 bins, each cell normalised
to sum 1) of the whole, unwarped frame. The scene model is its exponential moving average, bin by bin,
``H_t = (1 - α) D_t + α H_{t-1}``, started at ``H_0 = D_0``. Two models are compared by their similarity,
the mean over the cells of the histogram intersection (1 for equal models, 0 for disjoint ones).

* **Key models.** The model becomes the first key model ``key_after`` frames after the first frame (about
  1 s); after that the model is stored as a new key model whenever its similarity to the last key model
  drops below ``key_threshold``. Either happens only once the model has settled on the current view (its
  similarity to the frame's own ``D_t`` is at least ``stability``): during a fast change the EMA is a blend
  of two views, whose frame number would point at neither.
* **Revisits.** A key model is *eligible* once it is at least ``exclude_recent`` frames old and the camera
  has left its scene: the model was less similar to it than ``leave_threshold`` at some frame since it was
  stored. A revisit (loop closure) is reported when the best similarity of the current model to an eligible
  key model reaches ``revisit_threshold``: frame t, the key model's frame, and the similarity. The revisit
  lasts until that best similarity drops below ``revisit_threshold - release``; no other revisit is reported
  while it lasts, so a revisited stretch gives one event. A stretch is known territory as a whole: going on
  from one revisited scene into another one seen before (A B C A B C) stays one stretch; a new scene ends it.

Memory: the key models and, per frame, the similarities to the key models that exist (the ``(N, M)``
``scene_similarity`` of :class:`~keyshot_torch.keyshot.result.KeyShotResult`), in ``rows``: a list, or any
sequence with ``append``, ``len`` and iteration (:class:`~keyshot_torch.keyshot.spill.SceneRows` keeps them
in a file).
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError, ShapeError
from .result import LoopClosure


def ema_update(model: np.ndarray | None, observation: np.ndarray, alpha: float) -> np.ndarray:
    """``(1 - α) D + α H``; the first observation (``model`` None) starts the model.

    Shape: model, observation ``(rows, columns, bins)`` -> ``(rows, columns, bins)``.
    """
    observation = np.asarray(observation, dtype=np.float64)
    if model is None:
        return observation.copy()
    if model.shape != observation.shape:
        raise ShapeError(f"ema_update: observation: expected the model's shape {model.shape}, "
                         f"got {observation.shape}")
    return (1.0 - alpha) * observation + alpha * model


def model_similarity(models: np.ndarray, model: np.ndarray) -> np.ndarray:
    """Mean cell histogram intersection of each of ``models`` with ``model``.

    Shape: models ``(M, rows, columns, bins)``, model ``(rows, columns, bins)`` -> ``(M,)``.
    """
    return np.minimum(models, model[None]).sum(-1).mean(axis=(-2, -1))


class SceneModels:
    """Streaming scene model, key models and revisit detection (see the module docstring).

    Args:
        alpha: EMA factor per frame.
        key_after: frames after the first frame at which the first key model is stored.
        key_threshold: similarity to the last key model below which a new key model is stored.
        stability: the least similarity of the model to the current frame's histograms for a key model to be
            stored (0: always).
        revisit_threshold, exclude_recent, leave_threshold, release: the revisit rule.
        rows: where each frame's similarity row goes (default: a list).

    Attributes:
        key_model_frames: the frame of every key model, in order.
        loop_closures: every reported revisit.
    """

    def __init__(self, alpha: float, key_after: int, key_threshold: float, revisit_threshold: float,
                 exclude_recent: int, leave_threshold: float, release: float, stability: float = 0.0,
                 rows=None):
        if not 0 <= alpha < 1:
            raise InputError(f"SceneModels.alpha: expected a value in [0, 1), got {alpha}")
        if key_after < 0 or exclude_recent < 0:
            raise InputError("SceneModels: key_after and exclude_recent must be >= 0 frames")
        self.alpha = float(alpha)
        self.key_after = int(key_after)
        self.key_threshold = float(key_threshold)
        self.revisit_threshold = float(revisit_threshold)
        self.exclude_recent = int(exclude_recent)
        self.leave_threshold = float(leave_threshold)
        self.release = float(release)
        self.stability = float(stability)
        self.model: np.ndarray | None = None
        self.key_model_frames: list[int] = []
        self.loop_closures: list[LoopClosure] = []
        self._keys = np.zeros((0,))
        self._left = np.zeros(0, bool)
        self._rows = [] if rows is None else rows
        self._first_frame: int | None = None
        self._in_revisit = False

    @property
    def key_models(self) -> np.ndarray:
        """Shape: ``(M, rows, columns, bins)``."""
        return self._keys[:len(self.key_model_frames)]

    def update(self, frame: int, histograms: np.ndarray) -> LoopClosure | None:
        """Take frame ``frame``'s grid histograms ``D_t``; return a revisit if one starts here.

        Shape: histograms ``(rows, columns, bins)``.
        """
        histograms = np.asarray(histograms, dtype=np.float64)
        if histograms.ndim != 3:
            raise ShapeError(f"SceneModels.update: histograms: expected (rows, columns, bins), got {histograms.shape}")
        if self._first_frame is None:
            self._first_frame = frame
            self._keys = np.zeros((0,) + histograms.shape)
        self.model = ema_update(self.model, histograms, self.alpha)
        similarity = model_similarity(self.key_models, self.model)
        settled = model_similarity(self.model[None], histograms)[0] >= self.stability
        if settled and self._stores_key(frame, similarity):
            self._store(frame)
            similarity = np.append(similarity, 1.0)
        self._left |= similarity < self.leave_threshold
        self._rows.append(similarity.astype(np.float32))
        return self._revisit(frame, similarity)

    def _stores_key(self, frame: int, similarity: np.ndarray) -> bool:
        if not self.key_model_frames:
            return frame - self._first_frame >= self.key_after
        return bool(similarity[-1] < self.key_threshold)

    def _store(self, frame: int) -> None:
        count = len(self.key_model_frames)
        if count == len(self._keys):  # grow by doubling
            grown = np.zeros((max(8, 2 * count),) + self.model.shape)
            grown[:count] = self._keys[:count]
            self._keys = grown
        self._keys[count] = self.model
        self.key_model_frames.append(frame)
        self._left = np.append(self._left, False)

    def _revisit(self, frame: int, similarity: np.ndarray) -> LoopClosure | None:
        age = frame - np.asarray(self.key_model_frames, dtype=np.int64)
        eligible = self._left & (age >= self.exclude_recent)
        best = int(np.argmax(np.where(eligible, similarity, -1.0))) if eligible.any() else None
        best_similarity = similarity[best] if best is not None else -1.0
        if self._in_revisit:
            if best_similarity < self.revisit_threshold - self.release:
                self._in_revisit = False
            return None
        if best_similarity < self.revisit_threshold:
            return None
        self._in_revisit = True
        closure = LoopClosure(frame, self.key_model_frames[best], float(best_similarity))
        self.loop_closures.append(closure)
        return closure

    def scene_similarity(self) -> np.ndarray:
        """Every frame's similarity to every key model, NaN before the key model existed.

        Shape: ``(N, M)`` float32.
        """
        out = np.full((len(self._rows), len(self.key_model_frames)), np.nan, np.float32)
        for t, row in enumerate(self._rows):
            out[t, :len(row)] = row
        return out
