"""Scene models: the EMA, key models, revisits on toy texture sequences, de-duplication."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from keyshot_torch.appearance.histogram import grid_hard_histogram
from keyshot_torch.errors import ShapeError
from keyshot_torch.keyshot.scene_model import SceneModels, ema_update, model_similarity

HEIGHT, WIDTH = 96, 128
FRAMES_PER_SCENE = 40  # 4 s at 10 fps


def scene_models(**overrides) -> SceneModels:
    """The defaults of KeyShotConfig at 10 fps, with an 8 s exclusion for these short toy sequences."""
    settings = dict(alpha=0.95, key_after=10, key_threshold=0.85, revisit_threshold=0.85, exclude_recent=80,
                    leave_threshold=0.6, release=0.1, stability=0.75)
    settings.update(overrides)
    return SceneModels(**settings)


def texture(seed: int) -> np.ndarray:
    """A scene: random brightness blobs on a fine noise texture, gray values in [0, 1]."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(0.1, 0.9, (4, 5))
    coarse = np.kron(levels, np.ones((HEIGHT // 4 + 1, WIDTH // 5 + 1)))[:HEIGHT, :WIDTH]
    return np.clip(coarse + rng.normal(0, 0.06, (HEIGHT, WIDTH)), 0, 1)


def frames_of(scenes: list[int], seed: int = 0):
    """Hand-held views of each scene in turn: a jittering shift of a few pixels and sensor noise."""
    rng = np.random.default_rng(seed)
    for scene in scenes:
        base = texture(scene)
        for _ in range(FRAMES_PER_SCENE):
            dy, dx = rng.integers(-3, 4, 2)
            yield np.clip(np.roll(base, (dy, dx), (0, 1)) + rng.normal(0, 0.01, base.shape), 0, 1)


ROWS = np.arange(HEIGHT) * 6 // HEIGHT
COLUMNS = np.arange(WIDTH) * 6 // WIDTH


def histograms(image: np.ndarray) -> np.ndarray:
    """6 x 6 cells of 16-bin hard histograms (numpy; the same numbers as grid_hard_histogram)."""
    bins = np.minimum((image * 16).astype(np.int64), 15)
    index = ((ROWS[:, None] * 6 + COLUMNS[None, :]) * 16 + bins).ravel()
    counts = np.bincount(index, minlength=6 * 6 * 16).reshape(6, 6, 16).astype(np.float64)
    return counts / counts.sum(-1, keepdims=True)


def test_numpy_histograms_match_the_torch_layer():
    image = texture(5).astype(np.float32)
    expected = grid_hard_histogram(torch.from_numpy(image)[None, None], (6, 6), 16)[0].numpy()
    assert np.allclose(histograms(image), expected, atol=1e-6)


def run(scenes: list[int], models: SceneModels | None = None) -> SceneModels:
    models = models or scene_models()
    for t, image in enumerate(frames_of(scenes)):
        models.update(t, histograms(image))
    return models


def test_ema_of_a_constant_converges_to_it():
    a, b = np.zeros((6, 6, 16)), np.zeros((6, 6, 16))
    a[..., 0], b[..., 5] = 1.0, 1.0
    model = ema_update(None, a, 0.95)
    assert np.array_equal(model, a)  # the first observation starts the model
    for t in range(1, 200):
        model = ema_update(model, b, 0.95)
        assert np.allclose(np.abs(model - b).max(), 0.95 ** t)  # geometric convergence at rate alpha
    assert np.allclose(model, b, atol=1e-4)
    assert np.allclose(model.sum(-1), 1.0)  # stays a histogram
    with pytest.raises(ShapeError):
        ema_update(model, np.zeros((5, 6, 16)), 0.95)


def test_model_similarity_is_mean_cell_intersection():
    h = np.full((2, 2, 4), 0.25)
    other = h.copy()
    other[0, 0] = [1.0, 0.0, 0.0, 0.0]
    assert np.allclose(model_similarity(np.stack([h, other]), h), [1.0, (0.25 + 3 * 1.0) / 4])


def test_first_key_model_after_a_second_then_on_change():
    models = run([0, 1])
    frames = models.key_model_frames
    assert frames[0] == 10  # key_after frames after the first frame
    assert all(f < FRAMES_PER_SCENE or f >= FRAMES_PER_SCENE for f in frames)
    assert len([f for f in frames if f < FRAMES_PER_SCENE]) == 1  # one steady scene: one key model
    assert any(FRAMES_PER_SCENE <= f < FRAMES_PER_SCENE + 25 for f in frames)  # the change stores a new one
    similarity = models.scene_similarity()
    assert similarity.shape == (2 * FRAMES_PER_SCENE, len(frames))
    assert np.isnan(similarity[:10]).all() and np.isclose(similarity[10, 0], 1.0)
    assert np.isnan(similarity[10, 1:]).all()


def test_revisit_is_found_on_a_b_c_a():
    models = run([0, 1, 2, 0])
    assert len(models.loop_closures) == 1
    closure = models.loop_closures[0]
    assert 3 * FRAMES_PER_SCENE <= closure.frame < 4 * FRAMES_PER_SCENE
    assert 0 <= closure.matched_frame < FRAMES_PER_SCENE
    assert closure.similarity >= 0.85


def test_no_revisit_on_a_b_c_d():
    models = run([0, 1, 2, 3])
    assert models.loop_closures == []
    assert len(models.key_model_frames) >= 4


def test_one_event_per_revisited_stretch():
    assert len(run([0, 1, 2, 0, 0, 0]).loop_closures) == 1  # a long revisit: one event
    # going round the known scenes again (A B C A B C A) stays in known territory: one stretch, one event
    assert len(run([0, 1, 2, 0, 1, 2, 0]).loop_closures) == 1
    # new scenes in between end the stretch: A B C A D E F A gives two revisits of A
    closures = run([0, 1, 2, 0, 3, 4, 5, 0]).loop_closures
    assert len(closures) == 2
    a_frames = lambda f: f < FRAMES_PER_SCENE or 3 * FRAMES_PER_SCENE <= f < 4 * FRAMES_PER_SCENE  # noqa: E731
    assert 3 * FRAMES_PER_SCENE <= closures[0].frame < 4 * FRAMES_PER_SCENE
    assert 7 * FRAMES_PER_SCENE <= closures[1].frame
    assert all(a_frames(c.matched_frame) for c in closures)


def test_recent_key_models_are_not_matched():
    # A B A with 4 s per scene: A's key model (frame 10) is at most 11 s old by the end, inside a 12 s exclusion
    assert run([0, 1, 0], scene_models(exclude_recent=120)).loop_closures == []
    assert len(run([0, 1, 0], scene_models(exclude_recent=60)).loop_closures) == 1
