"""Benchmarks, run with ``nox -s bench -- SUITE`` (or ``python -m benchmarks SUITE``)."""
