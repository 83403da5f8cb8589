"""Fixtures shared by the head-model tests (built once per session: they are deterministic)."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def proc_head():
    from pica_mi.head import procedural_head

    return procedural_head()


@pytest.fixture(scope="session")
def small_head():
    from pica_mi.head import procedural_head

    return procedural_head(24)


@pytest.fixture(scope="session")
def ict_head(ict_dir):
    from pica_mi.head import load_ict_npz

    return load_ict_npz(ict_dir)


@pytest.fixture(scope="session")
def ict_coarse(ict_head):
    from pica_mi.head import coarse_mesh

    return coarse_mesh(ict_head, target_vertices=3000)
