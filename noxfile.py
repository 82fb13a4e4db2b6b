"""Project sessions: ``nox -s tests``, ``nox -s lint``, ``nox -s study``, ``nox -s bench -- SUITE``.

Heavy installs happen once per session venv; ``nox -R`` reuses them locally. torch is installed
as ``torch==2.13.0`` *before* the project, so that no bare ``torch`` requirement pulls a
multi-GB CUDA build.
"""

from __future__ import annotations

import nox

nox.options.sessions = ["lint", "tests"]
nox.options.reuse_existing_virtualenvs = True
nox.options.default_venv_backend = "venv"

PYTHON = "3.11"


TORCH = "torch==2.13.0"  # a local CPU wheel; a bare "torch" may pull a multi-GB CUDA build


def _install(session: nox.Session, *extras: str) -> None:
    session.install(TORCH)
    target = f".[{','.join(extras)}]" if extras else "."
    session.install("-e", target)


@nox.session(python=PYTHON)
def tests(session: nox.Session) -> None:
    """The test suite (the README's test command)."""
    _install(session, "test")
    session.run("pytest", *(session.posargs or ["-q"]))


@nox.session(python=PYTHON)
def lint(session: nox.Session) -> None:
    """Ruff over the project."""
    session.install("ruff>=0.6")
    session.run("ruff", "check", ".")


@nox.session(python=PYTHON)
def study(session: nox.Session) -> None:
    """The main job: evaluate every method on both scenarios and write reports/<study>/."""
    _install(session)
    args = session.posargs or ["--name", "baselines"]
    session.run("python", "-m", "study", "study", *args)


@nox.session(python=PYTHON)
def bench(session: nox.Session) -> None:
    """Benchmarks: ``nox -s bench -- env | solvers | expert`` (``--quick`` for short runs)."""
    _install(session, "bench")
    session.run("python", "-m", "benchmarks", *(session.posargs or ["env"]))
