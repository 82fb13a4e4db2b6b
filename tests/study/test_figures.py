"""Report figures: small valid PNGs from real traces, deterministic, written atomically."""

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from study.figures import (
    DPI,
    curve_band,
    draw_learning_curves,
    improvement_figure,
    learning_curve_figure,
    metric_bars_figure,
    trajectory_figure,
)
from study.stats import bootstrap_iqm
from study.world.config import ScenarioConfig, load_scenario
from study.world.evaluate import evaluate
from study.world.policies import GreedyController, RandomPolicy
from study.world.registry import get_method
from study.world.seeding import episode_seeds
from study.world.trace import EpisodeTrace, trace_episode

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def small(preset: str) -> ScenarioConfig:
    return load_scenario(preset, max_steps=150, n_nodes=10)


@pytest.fixture(scope="module", params=["calm", "turbulent"])
def traces(request) -> tuple[dict[str, EpisodeTrace], ScenarioConfig]:
    config = small(request.param)
    return {"greedy controller": trace_episode(config, GreedyController(config), 2),
            "random": trace_episode(config, RandomPolicy(0), 2)}, config


def assert_small_png(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert 5_000 < len(data) < 200_000
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        return image.size


def test_trajectory_figure_has_one_panel_per_method(traces, tmp_path):
    by_method, config = traces
    one = trajectory_figure({"greedy controller": by_method["greedy controller"]}, config,
                            tmp_path / "one" / "trajectories.png", "one method")
    two = trajectory_figure(by_method, config, tmp_path / "two" / "trajectories.png",
                            f"{config.name}: trajectories")
    width_one, height = assert_small_png(one)
    width_two, height_two = assert_small_png(two)
    assert height == height_two and width_two > width_one + 2 * DPI  # a second panel


def test_figures_are_deterministic(traces, tmp_path):
    by_method, config = traces
    first = trajectory_figure(by_method, config, tmp_path / "a.png").read_bytes()
    second = trajectory_figure(by_method, config, tmp_path / "b.png").read_bytes()
    assert first == second


def test_trajectory_figure_needs_a_trace(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        trajectory_figure({}, small("calm"), tmp_path / "none.png")


def test_curve_band_is_mean_min_max_over_seeds():
    runs = [[(0, 1.0), (10, 3.0), (20, 5.0)], [(0, 3.0), (10, 1.0), (20, 9.0)]]
    steps, mean, low, high = curve_band(runs)
    np.testing.assert_array_equal(steps, [0, 10, 20])
    np.testing.assert_array_equal(mean, [2.0, 2.0, 7.0])
    np.testing.assert_array_equal(low, [1.0, 1.0, 5.0])
    np.testing.assert_array_equal(high, [3.0, 3.0, 9.0])


def test_curve_band_interpolates_within_the_common_span():
    # Seed 1 was evaluated every 5 steps and stopped at 15: the band covers 0-15 only.
    runs = [[(20, 4.0), (0, 0.0), (10, 2.0)], [(0, 1.0), (5, 1.0), (10, 1.0), (15, 1.0)]]
    steps, mean, low, high = curve_band(runs)
    np.testing.assert_array_equal(steps, [0, 5, 10, 15])
    np.testing.assert_allclose(mean, [0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(low, [0.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(high, [1.0, 1.0, 2.0, 3.0])


def test_learning_curve_figure_from_real_returns(tmp_path):
    # Per-step returns of real episodes, accumulated: one "curve" per seed.
    config = small("turbulent")
    curves = {}
    for name, make in (("greedy", lambda: GreedyController(config)),
                       ("random", lambda: RandomPolicy(0))):
        runs = []
        for seed in (1, 2, 3):
            returns = trace_episode(config, make(), seed).rewards.mean(axis=1).cumsum()
            runs.append([(10 * t, float(v)) for t, v in enumerate(returns[::10])])
        curves[name] = runs
    assert_small_png(learning_curve_figure(curves, tmp_path / "curve.png", "return so far",
                                           xlabel="step", title="Fig. 4 style",
                                           references={"greedy controller": 40.0}))


def test_learning_curves_draw_each_reference_as_a_labelled_horizontal_line():
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    draw_learning_curves(ax, {"MAISAC": [[(0, 1.0), (10, 2.0)], [(0, 3.0), (10, 4.0)]]},
                         {"greedy controller": 95.0, "LNS plan": 99.0})
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) == {"MAISAC (2 seeds)", "greedy controller (evaluation)",
                          "LNS plan (evaluation)"}
    np.testing.assert_array_equal(lines["MAISAC (2 seeds)"].get_ydata(), [2.0, 3.0])
    for name, value in (("greedy controller", 95.0), ("LNS plan", 99.0)):
        assert list(lines[f"{name} (evaluation)"].get_ydata()) == [value, value]


def bar_rows() -> list[dict]:
    rows = []
    for m, method in enumerate(("random", "greedy controller", "bound")):
        for s, scenario in enumerate(("calm", "turbulent")):
            for k, metric in enumerate(("repair_rate", "energy_kj", "collisions", "net_profit")):
                iqm = math.nan if method == "bound" and metric == "collisions" else m + s + k
                rows.append({"method": method, "scenario": scenario, "metric": metric,
                             "iqm": iqm, "low": iqm - 0.5, "high": iqm + 0.25})
    return rows


def test_metric_bars_figure_takes_rows_or_a_dataframe(tmp_path):
    pd = pytest.importorskip("pandas")
    from_rows = metric_bars_figure(bar_rows(), tmp_path / "rows" / "bars.png", "IQM, 95% CI")
    from_frame = metric_bars_figure(pd.DataFrame(bar_rows()), tmp_path / "frame" / "bars.png",
                                    "IQM, 95% CI")
    assert_small_png(from_rows)
    assert from_rows.read_bytes() == from_frame.read_bytes()


def test_metric_bars_figure_from_evaluated_episodes(tmp_path):
    rows = []
    for scenario in ("calm", "turbulent"):
        config = small(scenario)
        for method in ("greedy controller", "random"):
            # [seeds, episodes] per metric, as the study aggregates them.
            make_policy = get_method(method).make_policy
            runs = [evaluate(config, make_policy(config, seed), episode_seeds(seed, 4, "test"))
                    for seed in (0, 1)]
            for metric in ("repair_rate", "energy_kj", "net_profit"):
                scores = np.array([[e[metric] for e in run] for run in runs])
                point, low, high = bootstrap_iqm([scores], replicates=200)
                rows.append({"method": method, "scenario": scenario, "metric": metric,
                             "iqm": point, "low": low, "high": high})
    assert_small_png(metric_bars_figure(rows, tmp_path / "bars.png", "IQM, 95% CI"))


def test_metric_bars_figure_names_a_missing_column(tmp_path):
    rows = [{k: v for k, v in row.items() if k != "low"} for row in bar_rows()]
    with pytest.raises(ValueError, match="low"):
        metric_bars_figure(rows, tmp_path / "bars.png")
    assert not (tmp_path / "bars.png").exists()


def improvement_panels(shift: float = 0.0) -> dict[str, list[tuple[str, float, float, float]]]:
    """Ten pairs of five methods, as a study's learners make; one NaN, one shifted interval."""
    pairs = [f"{x} > {y}" for i, x in enumerate("ABCDE") for y in "ABCDE"[i + 1:]]
    calm = [(label, 0.5 + k / 25, 0.3 + k / 25, 0.7 + k / 25) for k, label in enumerate(pairs)]
    calm[0] = ("A > B", 0.8, 0.6 + shift, 0.9)
    turbulent = [(label, 0.4, 0.2, 0.45) for label in pairs]
    turbulent[1] = ("A > C", math.nan, math.nan, math.nan)
    return {"calm": calm, "turbulent": turbulent}


def test_improvement_figure_is_a_deterministic_png_with_a_panel_per_key(tmp_path):
    first = improvement_figure(improvement_panels(), tmp_path / "a" / "p.png", "P(X > Y)")
    again = improvement_figure(improvement_panels(), tmp_path / "b" / "p.png", "P(X > Y)")
    width, _ = assert_small_png(first)
    assert first.read_bytes() == again.read_bytes()
    moved = improvement_figure(improvement_panels(0.05), tmp_path / "c" / "p.png", "P(X > Y)")
    assert moved.read_bytes() != first.read_bytes()  # the interval is drawn
    one = improvement_figure({"calm": improvement_panels()["calm"]}, tmp_path / "d" / "p.png")
    assert width > assert_small_png(one)[0] + 2 * DPI  # a second panel


def test_improvement_figure_needs_a_probability(tmp_path):
    with pytest.raises(ValueError, match="at least one"):
        improvement_figure({"calm": []}, tmp_path / "none.png")
