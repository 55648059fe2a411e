"""Fixtures of the renderer tests: small cameras, meshes and a plain lighting setup."""

from __future__ import annotations

import pytest
import trimesh

from kosnet.geometry.camera import CameraIntrinsics


@pytest.fixture(scope="session")
def camera() -> CameraIntrinsics:
    # A principal point off the pixel grid and unequal focal lengths catch half-pixel and axis errors.
    return CameraIntrinsics(150.0, 155.0, 61.3, 66.8, 128, 128)


@pytest.fixture(scope="session")
def torus() -> trimesh.Trimesh:
    """A real (non-convex) mesh of 10,000 triangles."""
    return trimesh.creation.torus(0.1, 0.03, major_sections=100, minor_sections=50)


@pytest.fixture(scope="session")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=0.1)
