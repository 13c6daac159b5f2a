"""Small, fast settings shared by the tests: a coarse cloth, short episodes, small images."""

import pytest

FAST = dict(cloth=(16, 10), horizon=6, image_size=(24, 32))


@pytest.fixture
def fast():
    return dict(FAST)
