"""The report's figures of every method (drawn by ``study.figures``): every metric by method and
scenario, the learning curves (the paper's Fig. 4), the first test episode's trajectories (Figs.
5 and 6); and the Rerun recordings of those episodes, copied beside the report."""

from __future__ import annotations

import shutil
from pathlib import Path

from study.document import Block, Bullets, Heading, Image, Paragraph
from study.report.inputs import (
    OFFLINE_LEARNERS,
    ONLINE_LEARNERS,
    SCRIPTED_REFERENCES,
    ReportInputs,
    methods_in_order,
)
from study.results import slug
from study.study_runs import StudyRuns, _read_csv
from study.world.config import load_scenario
from study.world.io import copy_file_atomic


def metrics_figure_section(report: ReportInputs) -> list[Block]:
    """One figure of every metric by method and scenario."""
    from study.figures import metric_bars_figure

    bars = [{"method": m, "scenario": s, "metric": metric, "iqm": v[0], "low": v[1],
             "high": v[2]} for (m, s, metric), v in report.table.items()]
    metric_bars_figure(bars, report.figures / "metrics.png")
    return [Image("figures/metrics.png", "Every metric by method and scenario (IQM, 95% "
                  "bootstrap interval).")]


def learning_curves_section(report: ReportInputs) -> list[Block]:
    """Fig. 4: the online and the offline learners' curves, per scenario."""
    curves = [b for s in report.scenarios
              for b in _learning_curves(report.runs, s, report.figures, report.table)]
    return [Heading(2, "Fig. 4: learning curves"), *curves] if curves else []


def trajectories_section(report: ReportInputs) -> list[Block]:
    """Figs. 5 and 6: every method's paths in the first test episode, per scenario."""
    blocks: list[Block] = []
    for number, scenario in enumerate(report.scenarios, start=5):  # the paper's Figs. 5 and 6
        pictures = _trajectories(report.runs, scenario, report.out_dir, f"fig{number}")
        if pictures:
            blocks += [Heading(2, f"Fig. {number}: trajectories, `{scenario}`"), *pictures]
    return blocks


def recordings_section(report: ReportInputs) -> list[Block]:
    """The Rerun recordings, copied beside the report, and how to open them."""
    recordings = _copy_recordings(report.runs, report.out_dir)
    if not recordings:
        return []
    config = report.config
    return [
        Heading(2, "Rerun recordings"),
        Paragraph(f"The first evaluation episode of seed {config['seeds'][0]} of every method "
                  "and scenario: `python -m study inspect "
                  f"reports/{config['name']}/recordings` opens them (or `rerun FILE.rrd`)."),
        Bullets(tuple(f"`{r}`" for r in recordings)),
    ]


def _learning_curves(runs: StudyRuns, scenario: str, figures: Path, table) -> list[Block]:
    from study.figures import learning_curve_figure

    # The scripted controller's and the plan's evaluation returns (IQM), as reference lines.
    references = {method: table[(method, scenario, "cumulative_reward")][0]
                  for method in SCRIPTED_REFERENCES
                  if (method, scenario, "cumulative_reward") in table}
    blocks: list[Block] = []
    for title, learners, x_key, y_key, what in (
        ("online", ONLINE_LEARNERS, "env_steps", "episode_return",
         "training-episode return against environment steps"),
        ("offline", OFFLINE_LEARNERS, "gradient_step", "return",
         "evaluation return of the deterministic policy against gradient steps"),
    ):
        curves: dict[str, list[list[tuple[float, float]]]] = {}
        for method, stage in learners.items():
            per_seed = []
            for seed in runs.config["seeds"]:
                folder = runs.stage_dirs.get((stage, scenario, seed))
                rows = _read_csv(folder / "curve.csv") if folder else []
                if rows:
                    per_seed.append([(r[x_key], r[y_key]) for r in rows])
            if per_seed:
                curves[method] = per_seed
        if curves:
            name = f"fig4_{title}_{scenario}.png"
            learning_curve_figure(curves, figures / name, ylabel="return",
                                  xlabel=x_key.replace("_", " "),
                                  title=f"{scenario}: {title} learners", references=references)
            lines = (f"; dashed: the evaluation return of the {' and the '.join(references)}"
                     if references else "")
            blocks.append(Image(f"figures/{name}", f"Fig. 4 ({scenario}, {title} learners): "
                                f"{what}; mean over seeds, band min–max{lines}."))
    return blocks


def _trajectories(runs: StudyRuns, scenario: str, out_dir: Path, label: str) -> list[Block]:
    from study.figures import trajectory_figure
    from study.world.trace import load_trace

    seed = runs.config["seeds"][0]
    traces = {}
    for method in methods_in_order(runs):
        folder = runs.evaluate_dirs.get((method, scenario, seed))
        if folder is not None and (folder / "trace0.npz").exists():
            traces[method] = load_trace(folder / "trace0.npz")
    if not traces:
        return []
    config = load_scenario(out_dir / "scenarios" / f"{scenario}.toml")  # as the study ran it
    name = f"{label}_trajectories_{scenario}.png"
    trajectory_figure(traces, config, out_dir / "figures" / name,
                      title=f"{scenario}: first evaluation episode, seed {seed}")
    return [Image(f"figures/{name}", f"{label.capitalize()} ({scenario}): AUV paths of each "
                  "method over the current field (colour: current speed), nodes by final state.")]


def _copy_recordings(runs: StudyRuns, out_dir: Path) -> list[str]:
    target = out_dir / "recordings"
    shutil.rmtree(target, ignore_errors=True)
    copied = []
    for (method, scenario, _seed), folder in sorted(runs.evaluate_dirs.items()):
        for rrd in sorted(folder.glob("episode*.rrd")):
            name = f"{slug(method)}_{scenario}_{rrd.stem}.rrd"
            target.mkdir(parents=True, exist_ok=True)
            copy_file_atomic(rrd, target / name)
            copied.append(f"recordings/{name}")
    return copied
