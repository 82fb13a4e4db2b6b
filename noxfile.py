"""Project sessions: ``nox -s tests``, ``nox -s lint``, ``nox -s study``, ``nox -s bench -- SUITE``,
``nox -s mutants``.

Heavy installs happen once per session venv; ``nox -R`` reuses them locally. torch is installed
as ``torch==2.13.0`` *before* the project, so that no bare ``torch`` requirement pulls a
multi-GB CUDA build.
"""

from __future__ import annotations

from pathlib import Path

import nox

nox.options.sessions = ["lint", "tests"]
nox.options.reuse_existing_virtualenvs = True
nox.options.default_venv_backend = "venv"

PYTHON = "3.11"


TORCH = "torch==2.13.0"  # a local CPU wheel; a bare "torch" may pull a multi-GB CUDA build


# What the tests last passed with (pip freeze of a venv with every extra): a fresh machine
# installs these versions, not next year's. Refresh: the one-line command in the README.
CONSTRAINTS = ("-c", "constraints.txt")


def _install(session: nox.Session, *extras: str) -> None:
    session.install(TORCH, *CONSTRAINTS)
    target = f".[{','.join(extras)}]" if extras else "."
    session.install("-e", target, *CONSTRAINTS)


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The test suite (the README's test command)."""
    _install(session, "test")
    session.run("pytest", *(session.posargs or ["-q"]))


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """Ruff over the project, and the import direction of the layers (import-linter's contracts
    in pyproject.toml: the world at the bottom, the contestants, the experiment on top)."""
    session.install("ruff>=0.6", "import-linter==2.17", *CONSTRAINTS)
    session.run("ruff", "check", ".")
    session.run("lint-imports")


@nox.session(python=PYTHON)
def study(session: nox.Session) -> None:
    """The main job: train, plan and evaluate every method, write reports/<study>/.

    ``nox -s study`` runs the ``quick`` preset; ``nox -s study -- --preset paper --executor ray``
    passes anything to ``python -m study study``. Ray is installed only when asked for."""
    if "ray" in session.posargs:
        _install(session, "ray")
    else:
        _install(session)
    session.run("python", "-m", "study", "study", *(session.posargs or ["--preset", "quick"]))


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Benchmarks: ``nox -s bench -- env | solvers | expert | offline | scale`` (``--quick``
    for short runs)."""
    _install(session, "bench")
    env = {}
    if "offline" in session.posargs:
        # The peer, d3rlpy 2.8.1, pins gymnasium 1.0.0: it gets a virtualenv of its own.
        peer = Path(session.virtualenv.location).parent / "d3rlpy-peer"
        python = peer / "bin" / "python"
        if not python.exists():
            session.run("python", "-m", "venv", str(peer))
        session.run(str(python), "-m", "pip", "install", "-q", TORCH, "d3rlpy==2.8.1",
                    external=True)
        env["D3RLPY_PYTHON"] = str(python)
    session.run("python", "-m", "benchmarks", *(session.posargs or ["env"]), env=env)


@nox.session(python=PYTHON)
def mutants(session: nox.Session) -> None:
    """Mutation testing (mutmut 3): each module of tools/mutants.py's table against the tests
    that cover it; prints each module's kill rate and every mutant not killed. ``nox -s mutants
    -- study/world/metrics.py`` runs one module (``--resume`` keeps the work folders). Not part
    of ``nox -s tests``: the whole table is meant to fit an hour on 2 cores."""
    _install(session, "test", "mutants")
    session.run("python", "tools/mutants.py", *session.posargs)
