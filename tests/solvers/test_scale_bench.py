"""The scaling benchmark's arithmetic and outputs (``benchmarks/scale.py``), on made-up costs:
what it fits, prints and draws. No timing is asserted (speed lives in the benchmark)."""

from __future__ import annotations

import csv

import pytest

from benchmarks.scale import Cost, figure, growth_exponents, table, write_csv


def _power_law(a: float, b: float) -> dict[tuple[int, int], float]:
    return {(n, m): 3e-6 * n**a * m**b for n in (2, 4, 8, 16) for m in (30, 100, 300)}


@pytest.mark.parametrize(("a", "b"), [(1.0, 1.0), (2.0, 0.5), (0.0, 1.0), (1.3, 0.0)])
def test_growth_exponents_recover_a_power_law(a, b):
    fitted_a, fitted_b = growth_exponents(_power_law(a, b))
    assert fitted_a == pytest.approx(a, abs=1e-9)
    assert fitted_b == pytest.approx(b, abs=1e-9)


def test_a_cost_of_n_alone_has_no_m_exponent_and_missing_cells_are_left_out():
    assert growth_exponents({(n, 0): 0.01 * n for n in (2, 4, 8, 16)}) == pytest.approx(
        (1.0, None))
    values = _power_law(1.0, 2.0)
    values[(16, 300)] = None  # the LP too large for the bound
    assert growth_exponents(values) == pytest.approx((1.0, 2.0))


def test_table_figure_and_csv_name_every_cost_and_size(tmp_path):
    gap = _power_law(0.0, 0.0)
    gap[(16, 300)] = None
    costs = [Cost("batched core (B = 8)", "agent-steps/s", _power_law(0.1, -0.9), True),
             Cost("plan gap to LP bound", "%", gap, fitted=False),
             Cost("MAICQL gradient step (2×256)", "s/step",
                  {(n, 0): 0.05 * n for n in (2, 4, 8, 16)})]
    text = table(costs)
    assert "a =  0.10   b = -0.90" in text
    fitted = [line for line in text.splitlines() if line.strip().startswith("MAICQL")]
    assert fitted[-1].endswith("a =  1.00")  # no b: the learners' cost depends on N alone
    assert "—" in text  # the missing gap
    assert "plan gap to LP bound " not in text.split("growth fitted")[1]  # not a cost
    figure(costs, tmp_path / "scale.png", "test")
    assert (tmp_path / "scale.png").stat().st_size > 0
    write_csv(costs, tmp_path / "scale.csv")
    with (tmp_path / "scale.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 12 + 12 + 4
    assert {r["value"] for r in rows if r["n_nodes"] == "300" and r["n_auvs"] == "16"
            and r["cost"] == "plan gap to LP bound"} == {""}
