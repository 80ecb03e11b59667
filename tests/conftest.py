import pytest

from twisttilt import load_vehicle


@pytest.fixture(scope="session")
def vehicle():
    return load_vehicle("twist-tilt-quad")
