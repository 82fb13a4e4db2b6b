"""The study suite's bottom and top layers (docs/design.md, "Layers").

- ``study.world``: the simulated world every contestant plays in (scenario config, ocean,
  nodes, energy, rewards, the environments, metrics, the method registry). It imports nothing
  from the rest of ``study`` nor from the contestants.
- ``solvers`` and ``rl`` (top-level packages): the contestants; they import only the world.
- ``study`` itself (cli, pipeline, report, ...): the experiment, on top.

``nox -s lint`` checks this direction (import-linter contracts in pyproject.toml).
"""
