"""The paper's protocol and the equal-budget comparison over constructed ablation rows (known answers)."""
from __future__ import annotations

import numpy as np
import pytest

from keyshot_torch.errors import InputError
from keyshot_torch.evaluation.ablation_config import VariantSpec, ablation_config_from_dict
from keyshot_torch.evaluation.budget_curves import (compare_curves, curve_members, interpolate_at, matched_counts,
                                                    seed_curves)
from keyshot_torch.evaluation.protocol import ate_cdf, paired_wilcoxon, plot_ate_cdf, protocol_table

from conftest import PROJECT_ROOT


def test_interpolation_is_exact_at_the_points_linear_on_a_line_and_never_extrapolates():
    counts, ates = np.array([30.0, 10.0, 20.0]), np.array([0.02, 0.06, 0.04])  # unsorted: a line
    assert interpolate_at(counts, ates, [10, 15, 20, 25, 30]) == pytest.approx([0.06, 0.05, 0.04, 0.03, 0.02])
    assert np.isnan(interpolate_at(counts, ates, [5, 31])).all()
    # duplicates of one count are averaged; the monotone cubic stays inside the data between two points
    values = interpolate_at([10, 10, 20, 40], [0.05, 0.07, 0.02, 0.019], np.linspace(10, 40, 31))
    assert values[0] == pytest.approx(0.06)
    assert np.all(np.diff(values) <= 1e-12) and values.min() >= 0.019 - 1e-12
    with pytest.raises(InputError, match="one length"):
        interpolate_at([1, 2], [0.1], [1])
    with pytest.raises(InputError, match="finite"):
        interpolate_at([1, np.nan], [0.1, 0.2], [1])


def test_matched_counts_lie_in_every_seeds_overlap():
    a = {0: (np.array([10.0, 40.0]), np.array([0.1, 0.05])), 1: (np.array([12.0, 50.0]), np.array([0.1, 0.05]))}
    b = {0: (np.array([20.0, 60.0]), np.array([0.1, 0.05])), 1: (np.array([15.0, 45.0]), np.array([0.1, 0.05]))}
    assert matched_counts(a, b, 3) == pytest.approx([20.0, 30.0, 40.0])
    assert len(matched_counts(a, {0: (np.array([41.0, 50.0]), np.array([0.1, 0.1]))})) == 0
    assert len(matched_counts(a, {5: b[0]})) == 0
    single = {**b, 1: (np.array([30.0]), np.array([0.07]))}  # seed 1 has its default point only: left out
    assert matched_counts(a, single, 3) == pytest.approx([20.0, 30.0, 40.0])


def test_wilcoxon_finds_a_known_shift_and_not_noise():
    rng = np.random.default_rng(0)
    base = rng.uniform(0.02, 0.05, 12)
    shifted = base - 0.005 + rng.normal(0.0, 0.001, 12)  # every pair lower by about 5 mm
    result = paired_wilcoxon(shifted, base)
    assert result["n"] == 12 and result["p"] < 0.01 and result["median_difference"] == pytest.approx(-0.005, abs=0.001)
    assert result["statistic"] == 0.0  # no positive difference at all
    noise = paired_wilcoxon(base + rng.normal(0.0, 0.001, 12), base)
    assert noise["p"] > 0.05
    # three pairs can never reach p < 0.05: the exact two-sided minimum is 2 / 2**3
    assert paired_wilcoxon([1.0, 2.0, 3.0], [2.0, 3.0, 4.0])["p"] == pytest.approx(0.25)
    assert paired_wilcoxon([1.0, 2.0], [1.0, 2.0])["p"] is None
    with pytest.raises(InputError, match="paired_wilcoxon"):
        paired_wilcoxon([1.0, 2.0], [1.0])


def test_cumulative_distribution():
    x, y = ate_cdf([0.3, 0.1, np.nan, 0.2])
    assert x.tolist() == [0.1, 0.2, 0.3] and y == pytest.approx([1 / 3, 2 / 3, 1.0])


def _row(variant, seed, ate, inserted, alive, sequence="mh01", mode="stereo-inertial", ms=50.0):
    return {"status": "ok", "variant": variant, "selector": variant.split("-")[0], "sequence": sequence, "mode": mode,
            "seed": seed, "ate_sim3_rmse_m": ate, "keyframes_inserted": inserted, "keyframes_alive": alive,
            "total_ms_per_frame": ms, "wall_s": ms * 0.4}


def test_protocol_table_pairs_the_seeds_and_puts_the_paper_beside(tmp_path):
    rows = [_row("orbslam3", s, 0.04 + 0.001 * s, 100, 60, ms=50.0) for s in range(4)]
    rows += [_row("geometric", s, 0.03 + 0.001 * s, 70, 50, ms=55.0) for s in range(3)]  # seed 3 failed
    rows.append({**_row("geometric", 3, 0.01, 1, 1), "status": "error"})
    (entry,) = protocol_table(rows, "orbslam3", "geometric")
    assert entry["runs"] == 3
    assert entry["baseline_ate_m"] == pytest.approx(0.041) and entry["method_ate_m"] == pytest.approx(0.031)
    assert entry["ratio"] == pytest.approx(0.031 / 0.041) and entry["time_ratio"] == pytest.approx(1.1)
    assert (entry["paper_baseline_ate_m"], entry["paper_method_ate_m"]) == (0.0366, 0.0310)
    assert entry["wilcoxon"]["p"] == pytest.approx(0.25)
    (written,) = plot_ate_cdf(rows, ["orbslam3", "geometric"], tmp_path / "cdf.png")
    assert written.name == "cdf_stereo-inertial.png" and written.stat().st_size > 1000


def test_budget_curves_compare_at_matched_counts():
    variants = [VariantSpec("orbslam3", "orbslam3"), VariantSpec("geometric", "geometric"),
                VariantSpec("orbslam3-ref-0.5", "orbslam3", {"ref_ratio": 0.5}, "orbslam3-ref", "ref_ratio", 0.5),
                VariantSpec("geometric-scale-2", "geometric", {"threshold_scale": 2.0}, "geometric-scale",
                            "threshold_scale", 2.0)]
    members = curve_members(variants)
    assert members == {"orbslam3-ref": ["orbslam3", "orbslam3-ref-0.5"],
                       "geometric-scale": ["geometric", "geometric-scale-2"]}
    # ORB-SLAM3: ATE = 0.08 - 0.0004 * alive; geometric 10 % lower at every count, on every seed
    rows = []
    for seed in range(6):
        for variant, alive in (("orbslam3", 100 + seed), ("orbslam3-ref-0.5", 40 + seed)):
            rows.append(_row(variant, seed, 0.08 - 0.0004 * alive, alive + 20, alive))
        for variant, alive in (("geometric", 90 - seed), ("geometric-scale-2", 50 - seed)):
            rows.append(_row(variant, seed, 0.9 * (0.08 - 0.0004 * alive), alive + 10, alive))
    ref = seed_curves(rows, members["orbslam3-ref"], "mh01", "stereo-inertial", "keyframes_alive")
    geo = seed_curves(rows, members["geometric-scale"], "mh01", "stereo-inertial", "keyframes_alive")
    comparison = compare_curves(geo, ref, points=3)
    # overlap of every seed: max(45, 50) .. min(100, 85)
    assert [c["count"] for c in comparison] == pytest.approx([50.0, 67.5, 85.0])
    for c in comparison:
        assert c["ate_a_m"] == pytest.approx(0.9 * c["ate_b_m"]) and c["ate_b_m"] == pytest.approx(
            0.08 - 0.0004 * c["count"])
        assert c["wilcoxon"]["statistic"] == 0.0 and c["wilcoxon"]["p"] == pytest.approx(2 / 2**6)
    with pytest.raises(InputError, match="count_key"):
        seed_curves(rows, ["orbslam3"], "mh01", "stereo-inertial", "keyframes")


def test_the_protocol_config_lists_modes_by_name_and_refuses_unknown_ones():
    base = {"kind": "slam", "sequences": [str(PROJECT_ROOT / "configs/synth/euroc_mh01.yaml")],
            "selectors": ["orbslam3", "geometric"], "seeds": [0, 1], "world_seed": 7,
            "sweeps": [{"name": "orb-ref", "selector": "orbslam3", "param": "ref_ratio", "values": [0.5, 0.9]}]}
    config = ablation_config_from_dict({**base, "modes": ["stereo-inertial"]})
    assert config.world_seed == 7
    swept = [v for v in config.variants if v.sweep]
    assert [v.name for v in swept] == ["orb-ref-0.5", "orb-ref-0.9"] and swept[0].params == {"ref_ratio": 0.5}
    with pytest.raises(InputError, match="'warp-drive' is not a mode of this odometry"):
        ablation_config_from_dict({**base, "modes": ["stereo-inertial", "warp-drive"]})
    with pytest.raises(InputError, match="values"):
        ablation_config_from_dict({**base, "sweeps": [{"name": "x", "selector": "vins", "param": "min_parallax_px",
                                                      "values": []}]})
    with pytest.raises(InputError, match="ref_ratio"):
        ablation_config_from_dict({**base, "sweeps": [{"name": "x", "selector": "orbslam3", "param": "ref_ratio",
                                                      "values": [1.5]}]})


def test_budget_markdown_compares_each_sweep_with_orbslam3s():
    from keyshot_torch.evaluation.budget_curves import budget_markdown

    variants = [VariantSpec("orbslam3", "orbslam3"), VariantSpec("geometric", "geometric"),
                VariantSpec("orb-c3-1", "orbslam3", {"inertial_interval_s": 1.0}, "orb-c3", "inertial_interval_s", 1.0),
                VariantSpec("geo-imu-2", "geometric", {"imu_threshold_m_s2": 2.0}, "geo-imu", "imu_threshold_m_s2",
                            2.0)]
    rows = []
    for seed in range(3):
        rows += [_row("orbslam3", seed, 0.040, 30, 30), _row("orb-c3-1", seed, 0.060, 10, 10),
                 _row("geometric", seed, 0.030, 20, 20), _row("geo-imu-2", seed, 0.040, 12, 12)]
    text = budget_markdown(rows, variants)
    # at 20 key-frames alive: ORB-SLAM3's line through (10, 0.06) and (30, 0.04) gives 0.05, geometric 0.03
    assert "| mh01 | stereo-inertial | keyframes_alive | geo-imu | orb-c3 | 20 | 0.0300 | 0.0500 | 0.600 | 0.250 | 3 |" \
        in text
    assert budget_markdown(rows, variants[1:2]) == ""
