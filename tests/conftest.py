import pytest


@pytest.fixture(params=["calm", "turbulent"])
def preset(request) -> str:
    return request.param
