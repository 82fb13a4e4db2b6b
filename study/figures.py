"""The report's figures as small PNGs (matplotlib, Agg), written atomically.

- ``trajectory_figure``: the paper's Figs. 5-6 — one panel per method, AUV paths over the
  current field, nodes by their final state;
- ``learning_curve_figure``: Fig. 4 — a learning curve per method, mean over seeds with the
  min-max band, against gradient steps;
- ``metric_bars_figure``: each method's IQM with its confidence interval, per metric and
  scenario.
- ``improvement_figure``: probabilities of improvement P(X > Y) with their intervals against
  the line at ½, one panel per scenario.

Figures are built on ``matplotlib.figure.Figure`` directly rather than through pyplot: no
global backend or figure registry is touched, so importing this module changes nothing for
other code and figures are freed as soon as they are written.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from PIL import Image

from study.display import NODE_STATE_COLORS, auv_color, current_grid, node_state_label
from study.world.config import ScenarioConfig
from study.world.io import atomic_file
from study.world.trace import EpisodeTrace, NodeState

if TYPE_CHECKING:
    import pandas as pd

DPI = 100
# Samples of the current per side: the speed image and the streamlines.
BACKGROUND_GRID = 80
NODE_MARKERS = {NodeState.HEALTHY: "o", NodeState.DAMAGED: "X",
                NodeState.UNDER_REPAIR: "D", NodeState.REPAIRED: "*"}
METHOD_COLORS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#56B4E9", "#E69F00",
                 "#F0E442", "#000000", "#999999")
BAR_COLUMNS = ("method", "scenario", "metric", "iqm", "low", "high")
BAR_PANELS_PER_ROW = 3
TRAJECTORY_PANELS_PER_ROW = 4  # a study has up to 7 policies: wrap into rows


def _rgb(color: tuple[int, int, int]) -> tuple[float, float, float]:
    return (color[0] / 255, color[1] / 255, color[2] / 255)


def _save(fig: Figure, path: Path) -> Path:
    """Render with Agg and write a 256-colour PNG: figures are flat colours and lines, so
    the palette loses nothing visible and keeps files at a third of their RGBA size."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    image = Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("RGB")
    palette = image.quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                             dither=Image.Dither.NONE)
    path = Path(path)
    with atomic_file(path, "wb") as handle:
        palette.save(handle, format="PNG", optimize=True)
    return path


# ------------------------------------------------------------------------ trajectories


def _draw_current(ax: Axes, config: ScenarioConfig) -> Any:
    """Speed as filled bands with streamlines on top; returns the bands (None in still
    water)."""
    xs, ys, velocity = current_grid(config, BACKGROUND_GRID)
    speed = np.hypot(velocity[..., 0], velocity[..., 1])
    if speed.max() <= 0:
        return None
    # Filled speed bands rather than a smooth image: as readable, and the PNG stays small.
    image = ax.contourf(xs, ys, speed, levels=MaxNLocator(10).tick_values(0.0, speed.max()),
                        cmap="Blues")
    ax.streamplot(xs, ys, velocity[..., 0], velocity[..., 1], density=0.9, color="white",
                  linewidth=0.6, arrowsize=0.6)
    return image


def _draw_nodes(ax: Axes, trace: EpisodeTrace) -> None:
    final = trace.node_state[-1]
    for state in NodeState:
        at = trace.node_position[final == state]
        if len(at):
            ax.scatter(at[:, 0], at[:, 1], marker=NODE_MARKERS[state], s=40 if
                       state == NodeState.REPAIRED else 24, color=_rgb(NODE_STATE_COLORS[state]),
                       edgecolors="black", linewidths=0.4, zorder=3)


def _draw_paths(ax: Axes, trace: EpisodeTrace) -> None:
    for j in range(trace.n_auvs):
        path, color = trace.auv_position[:, j], _rgb(auv_color(j))
        ax.plot(path[:, 0], path[:, 1], color=color, linewidth=1.2, zorder=4)
        ax.plot(*path[0], marker="o", markersize=6, color=color, markeredgecolor="black",
                zorder=5)
        ax.plot(*path[-1], marker="s", markersize=6, color=color, markeredgecolor="black",
                zorder=5)


def _trajectory_legend(n_auvs: int) -> list[Line2D]:
    handles = [Line2D([], [], color=_rgb(auv_color(j)), label=f"AUV {j}")
               for j in range(n_auvs)]
    handles += [Line2D([], [], linestyle="", marker="o", color="white", markeredgecolor="black",
                       label="start"),
                Line2D([], [], linestyle="", marker="s", color="white", markeredgecolor="black",
                       label="end")]
    handles += [Line2D([], [], linestyle="", marker=NODE_MARKERS[state],
                       color=_rgb(NODE_STATE_COLORS[state]), markeredgecolor="black",
                       label=f"node {node_state_label(state)}")
                for state in NodeState]
    return handles


def trajectory_figure(traces: Mapping[str, EpisodeTrace], config: ScenarioConfig, path: Path,
                      title: str = "") -> Path:
    """One panel per method (``traces``: method → its episode): the current field's speed and
    streamlines, each AUV's path from its start (circle) to its end (square), and the nodes
    by their state at the end of the episode (a star: repaired). Returns the path."""
    if not traces:
        raise ValueError("trajectory_figure needs at least one trace")
    n = len(traces)
    columns = min(n, TRAJECTORY_PANELS_PER_ROW)
    rows = -(-n // columns)
    fig = Figure(figsize=(3.6 * columns + 1.6, 3.9 * rows + 0.3), dpi=DPI, layout="constrained")
    grid = fig.subplots(rows, columns, squeeze=False).ravel()
    for unused in grid[n:]:
        unused.set_axis_off()
    axes = grid[:n]
    image = None
    for index, (ax, (method, trace)) in enumerate(zip(axes, traces.items(), strict=True)):
        image = _draw_current(ax, config)
        _draw_paths(ax, trace)
        _draw_nodes(ax, trace)
        m = trace.metrics
        ax.set_title(f"{method}\nrepair {m['repair_rate']:.0%} · {m['energy_kj']:.1f} kJ · "
                     f"{m['collisions']:g} collisions", fontsize=9)
        ax.set_xlim(0, config.width_m)
        ax.set_ylim(0, config.height_m)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        if index % columns == 0:
            ax.set_ylabel("y (m)", fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=list(axes), shrink=0.7, aspect=30,
                     label="current speed (m/s)")
    fig.legend(handles=_trajectory_legend(max(t.n_auvs for t in traces.values())),
               loc="outside right center", fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


# ------------------------------------------------------------------------ learning curves


def curve_band(runs: Sequence[Sequence[tuple[float, float]]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(steps, mean, min, max) over seeds of one method's curves, each run a sequence of
    (step, value). Runs evaluated at different steps are interpolated onto the steps of all
    runs, within the span every run covers (no extrapolation)."""
    arrays = [np.asarray(sorted(run), dtype=float).reshape(-1, 2) for run in runs if len(run)]
    if not arrays:
        raise ValueError("a learning curve needs at least one (step, value) point")
    first, last = max(a[0, 0] for a in arrays), min(a[-1, 0] for a in arrays)
    steps = np.unique(np.concatenate([a[:, 0] for a in arrays]))
    steps = steps[(steps >= first) & (steps <= last)]
    values = np.stack([np.interp(steps, a[:, 0], a[:, 1]) for a in arrays])
    return steps, values.mean(axis=0), values.min(axis=0), values.max(axis=0)


def learning_curve_figure(curves: Mapping[str, Sequence[Sequence[tuple[float, float]]]],
                          path: Path, ylabel: str, *, xlabel: str = "gradient steps",
                          title: str = "", references: Mapping[str, float] | None = None
                          ) -> Path:
    """Fig. 4: ``curves`` maps a method to its runs, one list of (step, value) per seed; each
    method is drawn as the mean over seeds with a shaded min-max band. ``references`` maps a
    name to a value drawn as a dashed horizontal line (e.g. the scripted controller's
    evaluation return), so that a reader sees how far each learner is from it."""
    fig = Figure(figsize=(6.0, 3.8), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    draw_learning_curves(ax, curves, references)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return _save(fig, path)


def draw_learning_curves(ax: Axes, curves: Mapping[str, Sequence[Sequence[tuple[float, float]]]],
                         references: Mapping[str, float] | None = None) -> None:
    """The curves and reference lines of ``learning_curve_figure`` on ``ax``."""
    for i, (method, runs) in enumerate(curves.items()):
        steps, mean, low, high = curve_band(runs)
        color = METHOD_COLORS[i % len(METHOD_COLORS)]
        label = f"{method} ({len(runs)} seeds)" if len(runs) > 1 else method
        ax.plot(steps, mean, color=color, linewidth=1.5, label=label)
        if len(runs) > 1:
            ax.fill_between(steps, low, high, color=color, alpha=0.2, linewidth=0)
    for k, (name, value) in enumerate((references or {}).items()):
        ax.axhline(value, color="0.35", linestyle=("--", ":", "-.")[k % 3], linewidth=1.0,
                   label=f"{name} (evaluation)")


# ------------------------------------------------------------------------ metric bars


def _bar_rows(table: pd.DataFrame | Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    rows = table.to_dict("records") if hasattr(table, "to_dict") else list(table)
    for row in rows:
        missing = [c for c in BAR_COLUMNS if c not in row]
        if missing:
            raise ValueError(f"metric_bars_figure: a row lacks column(s) {', '.join(missing)}")
    return rows


def metric_bars_figure(table: pd.DataFrame | Iterable[Mapping[str, Any]], path: Path,
                       title: str = "") -> Path:
    """One panel per metric; in each, a group of bars per scenario, one bar per method: its
    IQM, with the confidence interval [low, high] as the error bar. Returns the path.

    ``table``: a pandas DataFrame or an iterable of mappings with the columns method,
    scenario, metric (names), iqm, low, high (numbers). Metrics, scenarios and methods keep
    the order of their first appearance; a NaN IQM (a method that has no such value, e.g.
    the bound's collisions) leaves its bar out.
    """
    rows = _bar_rows(table)
    if not rows:
        raise ValueError("metric_bars_figure needs at least one row")

    def ordered(column: str) -> list[str]:
        return list(dict.fromkeys(str(r[column]) for r in rows))

    metrics, scenarios, methods = ordered("metric"), ordered("scenario"), ordered("method")
    by_key = {(str(r["metric"]), str(r["scenario"]), str(r["method"])): r for r in rows}
    width = 0.8 / len(methods)
    columns = min(len(metrics), BAR_PANELS_PER_ROW)
    rows_of_panels = math.ceil(len(metrics) / columns)
    panel_width = min(2.0 + 0.4 * len(methods) * len(scenarios) / 2, 4.0)
    fig = Figure(figsize=(panel_width * columns + 1.5, 2.6 * rows_of_panels), dpi=DPI,
                 layout="constrained")
    grid = fig.subplots(rows_of_panels, columns, squeeze=False).ravel()
    for ax in grid[len(metrics):]:
        ax.set_visible(False)
    for ax, metric in zip(grid, metrics, strict=False):
        for i, method in enumerate(methods):
            x, height, err = [], [], [[], []]
            for s, scenario in enumerate(scenarios):
                row = by_key.get((metric, scenario, method))
                if row is None or not math.isfinite(float(row["iqm"])):
                    continue
                iqm = float(row["iqm"])
                x.append(s - 0.4 + (i + 0.5) * width)
                height.append(iqm)
                err[0].append(max(iqm - float(row["low"]), 0.0))
                err[1].append(max(float(row["high"]) - iqm, 0.0))
            ax.bar(x, height, width * 0.9, yerr=err, capsize=2,
                   color=METHOD_COLORS[i % len(METHOD_COLORS)], label=method,
                   error_kw={"linewidth": 0.8})
        crowded = len(scenarios) > 4  # e.g. the ladder's six mixtures: slant the names
        ax.set_xticks(range(len(scenarios)), scenarios, fontsize=8,
                      rotation=20 if crowded else 0, ha="right" if crowded else "center")
        ax.set_title(metric, fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", alpha=0.3)
        ax.axhline(0.0, color="black", linewidth=0.6)
    fig.legend(handles=[Line2D([], [], color=METHOD_COLORS[i % len(METHOD_COLORS)],
                               linewidth=6, label=m) for i, m in enumerate(methods)],
               loc="outside right center", fontsize=7, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


# ------------------------------------------------------------- probability of improvement


TOLD_APART_COLOR = METHOD_COLORS[0]
UNDECIDED_COLOR = "0.55"


def improvement_figure(panels: Mapping[str, Sequence[tuple[str, float, float, float]]],
                       path: Path, title: str = "") -> Path:
    """One panel per key of ``panels`` (e.g. a scenario), one row per (label, P, low, high),
    top to bottom: the point and its interval against the dashed line at ½, in colour where
    the interval excludes ½ and grey where it does not. A NaN P leaves its row empty."""
    if not panels or not any(panels.values()):
        raise ValueError("improvement_figure needs at least one probability")
    labels = list(dict.fromkeys(row[0] for rows in panels.values() for row in rows))
    fig = Figure(figsize=(1.6 + 2.6 * len(panels), 0.9 + 0.28 * len(labels)), dpi=DPI,
                 layout="constrained")
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False).ravel()
    for ax, (name, rows) in zip(axes, panels.items(), strict=True):
        for label, point, low, high in rows:
            if not math.isfinite(point):
                continue
            y = labels.index(label)
            color = TOLD_APART_COLOR if low > 0.5 or high < 0.5 else UNDECIDED_COLOR
            ax.plot([low, high], [y, y], color=color, linewidth=3, solid_capstyle="butt")
            ax.plot([point], [y], marker="|", color="black", markersize=9)
        ax.axvline(0.5, color="black", linestyle="--", linewidth=0.8)
        ax.set_xlim(0.0, 1.0)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("P(X > Y)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(labels)), labels)
    axes[0].set_ylim(len(labels) - 0.5, -0.5)  # the first row on top
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)
