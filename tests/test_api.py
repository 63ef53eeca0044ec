"""The package's top-level API: one call per main job, the same numbers as the lower-level calls it wraps."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import keyshot_torch
from conftest import PROJECT_ROOT, shared_path
from keyshot_torch.errors import InputError
from keyshot_torch.keyshot.config import KeyShotConfig
from keyshot_torch.keyshot.pipeline import run_keyshot
from keyshot_torch.selectors import make_selector, run_selector
from keyshot_torch.sources.euroc import EurocSequence
from keyshot_torch.tracking.frontend import stereo_observations


def test_the_api_loads_on_first_use_only():
    code = ("import sys, keyshot_torch; before = 'keyshot_torch.api' in sys.modules; keyshot_torch.keyshots; "
            "print(before, 'keyshot_torch.api' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=PROJECT_ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True"]
    with pytest.raises(AttributeError, match="no attribute 'keyshot_nonexistent'"):
        keyshot_torch.keyshot_nonexistent  # noqa: B018 - the attribute access is the test
    assert {"keyshots", "select", "run_odometry"} <= set(keyshot_torch.__all__)


def test_keyshots_of_a_video_equal_the_pipeline_run():
    video = shared_path("video", "cotracker_cat.mp4")
    result = keyshot_torch.keyshots(video)
    again = run_keyshot(video, KeyShotConfig(), progress=False)
    assert result.segments == again.segments and result.keyframes == again.keyframes
    assert np.array_equal(result.consistency, again.consistency)
    assert keyshot_torch.keyshots(video, {"delta_s": 2.0}).parameters["config"]["delta_s"] == 2.0


@pytest.mark.slow
def test_select_on_the_real_euroc_window_equals_the_selector_run():
    path = shared_path("euroc_micro_V1_01")
    selection = keyshot_torch.select(path, "vins")
    decisions, _ = run_selector(make_selector("vins", None),
                                stereo_observations(EurocSequence(path), poses="groundtruth"))
    assert selection.decisions == decisions and len(selection.decisions) == 95
    assert [d.index for d in selection.keyframes] == [0]  # the vehicle stands still in this window


def test_odometry_scores_the_real_euroc_window():
    path = shared_path("euroc_micro_V1_01")
    run = keyshot_torch.run_odometry(path, "orbslam3", mode="stereo", frames=30)
    assert run.result.frames == 30 and run.selector_params["sensor"] == "stereo"
    assert run.metrics["groundtruth"] and run.metrics["ate"]["rmse"] < 0.05  # a still vehicle: a few cm at most
    with pytest.raises(InputError, match="odometry mode 'mono'"):
        keyshot_torch.run_odometry(path, mode="mono")
    with pytest.raises(InputError, match="positive frame count"):
        keyshot_torch.run_odometry(path, frames=0)
    with pytest.raises(InputError, match="expected the config"):
        keyshot_torch.run_odometry(path, config=3)
