"""Shared fixtures: the Mitsuba variant (``llvm_ad_rgb`` unless ``PICA_MI_VARIANT`` says
otherwise), Dr.Jit state cleared after every test that asks for ``variant`` and after every
test module, and paths to the shared assets.

``PICA_MI_VARIANT=cuda_ad_rgb`` runs the suite on the GPU; without a CUDA GPU every test that
needs the variant is skipped with that reason (the rest still runs)."""
from __future__ import annotations

import gc
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
ICT_DIR = SHARED / "assets" / "ict-facekit"


def _test_variant() -> str:
    return os.environ.get("PICA_MI_VARIANT", "llvm_ad_rgb")


@pytest.fixture(scope="session")
def variant_name() -> str:
    import pica_mi
    from pica_mi.variant import gpu_available

    name = _test_variant()
    if name.startswith("cuda_") and not gpu_available():
        pytest.skip(f"{name} requested but no CUDA GPU is available")
    return pica_mi.set_variant(name)


@pytest.fixture
def variant(variant_name):
    """Use in any test that runs Dr.Jit/Mitsuba code; clears Dr.Jit state afterwards."""
    import drjit as dr
    import mitsuba as mi

    if mi.variant() != variant_name:
        mi.set_variant(variant_name)
    yield variant_name
    gc.collect()
    gc.collect()
    dr.sync_thread()
    dr.flush_malloc_cache()
    dr.detail.clear_registry() if hasattr(dr.detail, "clear_registry") else None


@pytest.fixture
def serial_drjit(variant):
    """Dr.Jit on the calling thread only, for the test's duration: tests that compare two
    runs parameter for parameter (a resumed fit against an uninterrupted one). With worker
    threads, reverse-mode scatter-adds sum in whichever order the threads take the blocks,
    and Adam turns those last-bit differences in tiny gradients into ~1e-6 weight
    differences from run to run."""
    import drjit as dr

    threads = dr.thread_count()
    dr.set_thread_count(1)
    yield variant
    dr.sync_thread()
    dr.set_thread_count(threads)


@pytest.fixture(autouse=True, scope="module")
def _drjit_state_cleared_between_modules():
    """After each test module (a group of tests), what its Mitsuba objects left behind is
    collected, so no scene of one group takes part in the next group's renders."""
    yield
    import sys

    if "drjit" in sys.modules:
        import drjit as dr

        gc.collect()
        gc.collect()
        dr.sync_thread()
        dr.flush_malloc_cache()


@pytest.fixture(scope="session")
def ict_dir() -> Path:
    if not (ICT_DIR / "ict_facekit.npz").exists():
        pytest.skip(f"ICT-FaceKit assets not found at {ICT_DIR}")
    return ICT_DIR


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(1234)
