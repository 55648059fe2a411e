"""Shared fixtures for the fusion tests: built-in objects and seeded synthetic scenes."""

from __future__ import annotations

import numpy as np
import pytest

from kosnet.objects import load_object


@pytest.fixture(scope="session")
def mug():
    return load_object("mug")


@pytest.fixture(scope="session")
def can():
    return load_object("can")


@pytest.fixture()
def rng():
    return np.random.default_rng(12345)
