"""Configuration of the key-shot method's stack, segments, scene models and pipeline (key-shot method, steps 3-5).

Durations are given in seconds and turned into frames at the analysed rate (the source's rate over
:meth:`KeyShotConfig.analysis_stride`) by :meth:`KeyShotConfig.frames` (``round(seconds * fps)``), so the method
behaves the same at any frame rate. The published values are at
10 fps: the stack window δ = 32 frames (3.2 s), a 6 x 6 scene grid of 16-bin histograms, the EMA factor
α = 0.95 per frame (a time constant of 2 s, kept at other rates by ``α_fps = α ** (alpha_fps / fps)``) and a
first key model after about 1 s. The other defaults are ours, chosen on synthetic hand-held investigations
(tests/test_keyshot_pipeline.py) and documented next to each field. Defaults live here and nowhere else.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ..config import Seed, require
from ..errors import InputError
from ..appearance.config import AppearanceConfig

DEFAULT_FPS = 10.0
"""Frame rate assumed when neither the config nor the source gives one."""


@dataclass(frozen=True)
class KeyShotConfig:
    """Steps 3-5 of the key-shot method and the streaming pipeline around them.

    Attributes:
        profile: ``"adaptive"`` (the default) or ``"published"``. ``published`` is the method as published and
            as first built here: boundaries by the fixed depths ``boundary_depth`` / ``boundary_depth_both``, no
            cut, blank or fade rule, key-shots by consistency alone. ``adaptive`` scales the boundary depths to
            the video's own curve (``boundary_prominence`` ...), labels cuts, blank stretches and fades
            (``blank_contrast`` ...) and prefers sharp key-frames (``sharp_window_s``, ``keyshot_sharpness``).
        appearance: steps 1-2 (working size, 32 x 24 grid, 16 bins, motion model).
        fps: the source's frame rate; None takes the source's own rate
            (:func:`~keyshot_torch.keyshot.pipeline.run_keyshot`) or 10 fps.
        analysis_rate_hz: the rate the method analyses at (its published values are at 10 fps). A faster
            source is analysed every ``k``-th frame, ``k = round(fps / analysis_rate_hz)`` (at least 1; see
            :meth:`analysis_stride`), and the seconds below turn into frames at ``fps / k``; the frames in between
            are decoded but not measured. None analyses every frame.
        delta_s: half-width δ of the space-time stack's window ``{t-δ..t+δ}`` (3.2 s = 32 frames at 10 fps);
            also the stack's look-ahead.
        sigma_fraction: the Gaussian weight's standard deviation as a fraction of δ. A quarter of δ (8 frames
            at 10 fps) keeps two view changes 2.5 s apart (the two turns of a short walk) as two minima; δ/2
            merges them. The window still reaches 4 σ, where the weight is below 0.04 %.
        mask_threshold: a warped-previous pixel counts in the cell histograms when its valid-mask value (the
            share of it that came from inside the previous frame) exceeds this.
        track_break: a track of the stack is lost (counts 0 from there on) at a frame whose motion could not be
            measured where its cell is less similar than this; a track is always lost when it leaves the view.
        boundary_smoothing_s: extra Gaussian smoothing (σ, seconds) of the consistency before looking for
            boundaries; 0 uses the stack's output as it is (it is already a Gaussian integral).
        boundary_window_s: a boundary is the lowest consistency within ± this; so boundaries (and segments)
            are at least this far apart. The boundary decision looks this far ahead, twice as far with
            ``boundary_floor`` set (the default).
        boundary_depth: a boundary's minimum must lie at least this far below the highest consistency on one
            side of it (the segment it closes, or the ``boundary_window_s`` after it) ...
        boundary_depth_both: ... and at least this far below both (None: ``boundary_depth``). In synthetic
            investigations the turns out of an item and into the next dip 0.3-0.7 below the item's side but
            only 0.15-0.3 below the walk between them, which is itself inconsistent; orbiting an item dips
            0.15-0.3 on both sides.
        boundary_prominence: (adaptive) the deeper side of a boundary's minimum must reach this fraction of the
            consistency's range (its 5th to 95th percentile over the last ``boundary_range_s`` of view frames, up
            to the look-ahead) ...
        boundary_prominence_both: ... and the shallower side this fraction plus ``boundary_view_slope`` times
            how far the similarity ``s`` of the views at the two sides' highest points (their scene histograms)
            exceeds ``boundary_view_knee``: ``0.1 + 1.6 max(0, s - 0.3)`` ranges. Measured on synthetic seeds
            0-2 (tuning, default world and the tests' short script): around true view changes s is 0.16-0.59
            with shallow sides of 0.34-1.4 ranges; around dips inside an orbit s is 0.55-0.71 with shallow
            sides of 0.3-0.57 ranges; the line leaves 0.13 or more to the nearest of either.
        boundary_view_slope, boundary_view_knee: see ``boundary_prominence_both``.
        boundary_noise: (adaptive) both sides must also reach this many times the curve's noise (the scaled
            median absolute step of the same values) ...
        boundary_min_depth: ... and this (a curve that moves by less has no structure to cut at).
        boundary_min_range: the range is taken as at least this: in its first seconds a video has not shown its
            range yet (0.45 on rendered worlds, 0.41 on the room walk's first 14 s).
        boundary_range_s: the span of recent frames the range and noise are taken over.
        boundary_floor: a minimum followed by at least half a ``boundary_window_s`` of frames within this of
            it (a whip pan: consistency near 0 for a second or more) has its "after" side measured past them
            (see ``segment.py``); None: off. It doubles the boundary look-ahead.
        peak_smoothing_s: Gaussian σ (seconds) of the smoothed consistency whose peaks are key-frames; 0 takes
            the consistency itself (already a Gaussian integral over the stack), which makes every key-shot
            the exact consistency maximum of its segment.
        peak_window_s: a key-frame peak is the highest smoothed consistency of its segment within ± this.
        max_gap_s: within a segment, a key-frame is drawn at random (seeded) between 0.5 and 1 times this after
            the previous key-frame (or the segment start) when no peak came first; None draws none.
        seed: seed of those draws.
        blank_contrast: (adaptive) a frame whose gray-level standard deviation (0..1, on the working image) is
            below this is blank: black, a covered lens, a fade's dark end (every real clip in
            ``../shared/data/video`` stays at 0.16 or more); None: no blank rule (nor fades).
        fade_s: a frame within this of a blank one ...
        fade_fraction: ... whose contrast is below this fraction of the highest contrast within ``fade_s`` on its
            other side is part of the fade (a fade scales the contrast with the picture).
        cut_similarity: (adaptive) a cut is a frame whose mean cell similarity to the previous one is at most this
            ...; None: no cut rule.
        cut_ratio: ... and at most this times the median similarity of the ``cut_context_s`` before and after it.
        cut_scene: ... and whose unwarped 6 x 6 scene histograms are at most this similar to the previous
            frame's (``keyshot/transitions.py`` gives the measured values).
        cut_context_s: the steady stretch looked at on each side of a cut (at least one frame).
        sharp_window_s: (adaptive) a key-frame is the sharpest analysed frame (variance of the Laplacian on the
            working image) within this of the consistency peak that makes it; None: the peak itself.
        keyshot_sharpness: (adaptive) a segment's key-shot is its most consistent key-frame among those at least
            this times as sharp as the segment's sharpest key-frame (0: consistency alone).
        scene_grid: ``(columns, rows)`` of the scene model's histogram grid (6 x 6).
        scene_bins: gray-value bins of the scene model's histograms (16).
        alpha: EMA factor of the scene model per frame at ``alpha_fps``: ``H_t = (1 - α) D_t + α H_{t-1}``.
        alpha_fps: the frame rate ``alpha`` is given at (10 fps).
        key_model_after_s: the scene model becomes the first key model this long after the first frame.
        key_model_threshold: a later model is stored as a key model when its similarity (mean cell histogram
            intersection) to the last key model drops below this.
        key_model_stability: a model is stored as a key model only when it has settled on the current view:
            its similarity to the frame's own histograms ``D_t`` is at least this (0 disables the rule). While
            the view changes fast the EMA is a blend of the old and new views, a poor key model whose frame
            says little about what it shows (median 0.65-0.7 in synthetic walks, 0.8 in orbits).
        revisit_threshold: a revisit is a similarity of the current model to an eligible key model at or above
            this (synthetic investigations: 0.90-0.96 at true revisits, at most 0.80 elsewhere).
        revisit_exclude_s: key models younger than this are never matched (they belong to the current run).
        revisit_leave_threshold: a key model is matched only after the scene model has been less similar
            than this to it at least once since it was stored (the camera left that scene).
        revisit_release: a revisit ends when the best eligible similarity drops ``revisit_release`` below
            ``revisit_threshold``; the next revisit can only be reported after that (one event per stretch).
    """

    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    fps: float | None = None
    analysis_rate_hz: float | None = 10.0
    delta_s: float = 3.2
    sigma_fraction: float = 0.25
    mask_threshold: float = 0.5
    track_break: float = 0.5
    boundary_smoothing_s: float = 0.0
    boundary_window_s: float = 1.0
    boundary_depth: float = 0.25
    boundary_depth_both: float | None = 0.2
    boundary_floor: float | None = 0.05
    profile: Literal["adaptive", "published"] = "adaptive"
    boundary_prominence: float = 0.4
    boundary_prominence_both: float = 0.1
    boundary_view_slope: float = 1.6
    boundary_view_knee: float = 0.3
    boundary_noise: float = 3.0
    boundary_min_depth: float = 0.05
    boundary_min_range: float = 0.3
    boundary_range_s: float = 60.0
    peak_smoothing_s: float = 0.0
    peak_window_s: float = 1.5
    max_gap_s: float | None = 5.0
    seed: Seed = 0
    blank_contrast: float | None = 0.03
    fade_s: float = 2.0
    fade_fraction: float = 0.7
    cut_similarity: float | None = 0.5
    cut_ratio: float = 0.6
    cut_scene: float = 0.5
    cut_context_s: float = 0.3
    sharp_window_s: float | None = 0.3
    keyshot_sharpness: float = 0.5
    scene_grid: tuple[int, int] = (6, 6)
    scene_bins: int = 16
    alpha: float = 0.95
    alpha_fps: float = 10.0
    key_model_after_s: float = 1.0
    key_model_threshold: float = 0.85
    key_model_stability: float = 0.75
    revisit_threshold: float = 0.85
    revisit_exclude_s: float = 15.0
    revisit_leave_threshold: float = 0.6
    revisit_release: float = 0.1

    def __post_init__(self):
        require(self, isinstance(self.appearance, AppearanceConfig), "appearance", "an AppearanceConfig")
        require(self, self.fps is None or (math.isfinite(self.fps) and self.fps > 0), "fps", "None or a rate > 0")
        require(self, self.analysis_rate_hz is None
                or (math.isfinite(self.analysis_rate_hz) and self.analysis_rate_hz > 0),
                "analysis_rate_hz", "None or a rate > 0")
        require(self, self.delta_s > 0, "delta_s", "a duration > 0")
        require(self, 0 < self.sigma_fraction <= 1, "sigma_fraction", "a value in (0, 1]")
        require(self, 0 <= self.mask_threshold < 1, "mask_threshold", "a value in [0, 1)")
        require(self, 0 <= self.track_break <= 1, "track_break", "a value in [0, 1]")
        require(self, self.boundary_smoothing_s >= 0, "boundary_smoothing_s", "a duration >= 0")
        require(self, self.boundary_window_s > 0, "boundary_window_s", "a duration > 0")
        require(self, 0 < self.boundary_depth <= 1, "boundary_depth", "a value in (0, 1]")
        require(self, self.boundary_depth_both is None or 0 < self.boundary_depth_both <= self.boundary_depth,
                "boundary_depth_both", "None or a value in (0, boundary_depth]")
        require(self, self.boundary_floor is None or 0 <= self.boundary_floor < 1, "boundary_floor",
                "None or a value in [0, 1)")
        require(self, self.profile in ("adaptive", "published"), "profile", "'adaptive' or 'published'")
        require(self, self.boundary_prominence > 0, "boundary_prominence", "a fraction > 0")
        require(self, self.boundary_prominence_both > 0, "boundary_prominence_both", "a fraction > 0")
        require(self, self.boundary_view_slope >= 0, "boundary_view_slope", "a factor >= 0")
        require(self, 0 <= self.boundary_view_knee <= 1, "boundary_view_knee", "a value in [0, 1]")
        require(self, self.boundary_noise >= 0, "boundary_noise", "a factor >= 0")
        require(self, 0 <= self.boundary_min_depth < 1, "boundary_min_depth", "a value in [0, 1)")
        require(self, 0 <= self.boundary_min_range <= 1, "boundary_min_range", "a value in [0, 1]")
        require(self, self.boundary_range_s > 0, "boundary_range_s", "a duration > 0")
        require(self, self.blank_contrast is None or 0 < self.blank_contrast < 1, "blank_contrast",
                "None or a value in (0, 1)")
        require(self, self.fade_s >= 0, "fade_s", "a duration >= 0")
        require(self, 0 < self.fade_fraction < 1, "fade_fraction", "a value in (0, 1)")
        require(self, self.cut_similarity is None or 0 < self.cut_similarity < 1, "cut_similarity",
                "None or a value in (0, 1)")
        require(self, 0 < self.cut_ratio < 1, "cut_ratio", "a value in (0, 1)")
        require(self, 0 < self.cut_scene <= 1, "cut_scene", "a value in (0, 1]")
        require(self, self.cut_context_s > 0, "cut_context_s", "a duration > 0")
        require(self, self.sharp_window_s is None or 0 <= self.sharp_window_s <= self.peak_window_s,
                "sharp_window_s", "None or a duration in [0, peak_window_s]")
        require(self, 0 <= self.keyshot_sharpness <= 1, "keyshot_sharpness", "a value in [0, 1]")
        require(self, self.peak_smoothing_s >= 0, "peak_smoothing_s", "a duration >= 0")
        require(self, self.peak_window_s > 0, "peak_window_s", "a duration > 0")
        require(self, self.max_gap_s is None or self.max_gap_s > 0, "max_gap_s", "None or a duration > 0")
        require(self, len(self.scene_grid) == 2 and min(self.scene_grid) > 0, "scene_grid", "(columns, rows) > 0")
        require(self, self.scene_grid[0] <= self.appearance.working_size[0]
                and self.scene_grid[1] <= self.appearance.working_size[1], "scene_grid",
                f"at most one cell per pixel of working_size {self.appearance.working_size}")
        require(self, self.scene_bins >= 2, "scene_bins", "an integer >= 2")
        require(self, 0 <= self.alpha < 1, "alpha", "a value in [0, 1)")
        require(self, self.alpha_fps > 0, "alpha_fps", "a rate > 0")
        require(self, self.key_model_after_s >= 0, "key_model_after_s", "a duration >= 0")
        require(self, 0 <= self.key_model_stability <= 1, "key_model_stability", "a value in [0, 1]")
        for name in ("key_model_threshold", "revisit_threshold", "revisit_leave_threshold"):
            require(self, 0 < getattr(self, name) <= 1, name, "a value in (0, 1]")
        require(self, self.revisit_exclude_s >= 0, "revisit_exclude_s", "a duration >= 0")
        require(self, 0 <= self.revisit_release < self.revisit_threshold, "revisit_release",
                "a value in [0, revisit_threshold)")

    def rate(self, fps: float | None = None) -> float:
        """The frame rate in use: ``fps`` if given, else ``self.fps``, else :data:`DEFAULT_FPS`."""
        rate = fps if fps is not None else self.fps if self.fps is not None else DEFAULT_FPS
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"frame rate: expected a rate > 0 frames per second, got {rate!r}")
        return float(rate)

    def analysis_stride(self, fps: float) -> int:
        """``k``: a source at ``fps`` is analysed every ``k``-th frame (``round(fps / analysis_rate_hz)``, halves
        rounded up, at least 1; 1 when ``analysis_rate_hz`` is None)."""
        if self.analysis_rate_hz is None:
            return 1
        return max(1, int(math.floor(fps / self.analysis_rate_hz + 0.5)))

    @staticmethod
    def frames(seconds: float, fps: float) -> int:
        """``round(seconds * fps)`` frames."""
        return int(round(seconds * fps))

    def delta_frames(self, fps: float) -> int:
        """δ in frames (at least 1)."""
        return max(1, self.frames(self.delta_s, fps))

    def sigma_frames(self, fps: float) -> float:
        """The stack's Gaussian σ in frames."""
        return self.sigma_fraction * self.delta_frames(fps)

    @property
    def adaptive(self) -> bool:
        """Whether the adaptive rules are on (``profile`` is not ``published``)."""
        return self.profile != "published"

    def alpha_at(self, fps: float) -> float:
        """The EMA factor per frame at ``fps`` with the time constant of ``alpha`` at ``alpha_fps``."""
        return self.alpha ** (self.alpha_fps / fps)
