"""Choice of the Mitsuba variant, and the LLVM check that must run before any kernel.

Dr.Jit's LLVM backend needs libLLVM 17 or newer (Debian's ``libllvm19`` works). With an older
libLLVM the whole process aborts inside LLVM on the first kernel, so :func:`check_llvm` asks
``drjit.detail.llvm_version()`` (which is safe) first and raises :class:`LLVMVersionError`.
"""
from __future__ import annotations

import os
import shutil

ENV_VARIANT = "PICA_MI_VARIANT"
DEFAULT_VARIANT = "llvm_ad_rgb"
GPU_VARIANT = "cuda_ad_rgb"
MIN_LLVM = (17, 0, 0)


class LLVMVersionError(RuntimeError):
    """Dr.Jit found no libLLVM, or one too old for its LLVM backend."""


def llvm_install_hint() -> str:
    return (
        "Install LLVM 19 (Debian/Ubuntu: `sudo apt-get install libllvm19`) and, if Dr.Jit still "
        "picks another copy, point it there: `export DRJIT_LIBLLVM_PATH="
        "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1`. On a GPU machine you can instead use "
        f"`{ENV_VARIANT}={GPU_VARIANT}`."
    )


def check_llvm() -> tuple[int, int, int]:
    """Return the libLLVM version Dr.Jit loaded; raise LLVMVersionError if it is unusable."""
    import drjit as dr

    version = tuple(int(v) for v in dr.detail.llvm_version())
    if version == (0, 0, 0) or version[0] < 0:
        raise LLVMVersionError(
            "Dr.Jit's LLVM backend found no libLLVM shared library. " + llvm_install_hint()
        )
    if version < MIN_LLVM:
        found = ".".join(map(str, version))
        raise LLVMVersionError(
            f"Dr.Jit loaded libLLVM {found}, which aborts the process inside LLVM when kernels "
            f"compile (\"Cannot select ... fminimum\"); pica-mi needs libLLVM >= {MIN_LLVM[0]}. "
            + llvm_install_hint()
        )
    return version


def _gpu_present() -> bool:
    if shutil.which("nvidia-smi") is None and not os.path.exists("/dev/nvidia0"):
        return False
    try:
        import drjit as dr

        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


def choose_variant(requested: str | None = None) -> str:
    """The variant to use: argument, else ``$PICA_MI_VARIANT``, else CUDA when a GPU is there."""
    if requested:
        return requested
    env = os.environ.get(ENV_VARIANT)
    if env:
        return env
    return GPU_VARIANT if _gpu_present() else DEFAULT_VARIANT


def set_variant(requested: str | None = None) -> str:
    """Set the Mitsuba variant (checking LLVM first for LLVM variants) and register plugins.

    Returns the variant name. Calling it again with the same variant is cheap.
    """
    variant = choose_variant(requested)
    if variant.startswith("llvm_"):
        check_llvm()
    import mitsuba as mi

    if variant not in mi.variants():
        raise ValueError(
            f"Mitsuba variant '{variant}' is not available in this build; "
            f"choose one of {', '.join(mi.variants())}"
        )
    if mi.variant() != variant:
        mi.set_variant(variant)
    from pica_mi.plugins import register_all

    register_all()
    return variant
