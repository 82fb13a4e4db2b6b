import pytest


@pytest.fixture(params=["calm", "turbulent"])
def preset(request) -> str:
    return request.param


@pytest.fixture(autouse=True)
def _cpu_flags_unknown(monkeypatch) -> None:
    """Tests do not depend on this machine's CPU: with its flags unknown, bf16 on the CPU warns
    of nothing (tests/rl/test_device.py sets flags where it tests the warning)."""
    import rl.networks

    monkeypatch.setattr(rl.networks, "cpu_flags", lambda: frozenset())
