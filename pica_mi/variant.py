"""Choice of the Mitsuba variant, the LLVM check that must run before any kernel, and the
torch device that goes with the variant (:func:`device`).

Dr.Jit 1.5's LLVM backend aborts the process with libLLVM 14-16 ("Cannot select ...
fminimum"); pica-mi requires 17 or newer and is tested with Debian's ``libllvm19``. With an older
libLLVM the whole process aborts inside LLVM on the first kernel, so :func:`check_llvm` asks
``drjit.detail.llvm_version()`` (which is safe) first and raises :class:`LLVMVersionError`.
"""
from __future__ import annotations

import glob
import os
import shutil
import sys

ENV_VARIANT = "PICA_MI_VARIANT"
DEFAULT_VARIANT = "llvm_ad_rgb"
GPU_VARIANT = "cuda_ad_rgb"
MIN_LLVM = (17, 0, 0)


class LLVMVersionError(RuntimeError):
    """Dr.Jit found no libLLVM, or one too old for its LLVM backend."""


_LLVM_SEARCH = (
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.{v}*",
    "/usr/lib/aarch64-linux-gnu/libLLVM.so.{v}*",
    "/usr/lib/x86_64-linux-gnu/libLLVM-{v}.so",
    "/usr/lib/aarch64-linux-gnu/libLLVM-{v}.so",
    "/usr/lib/llvm-{v}/lib/libLLVM*.so*",
)


def find_system_llvm() -> str | None:
    """Path of the newest libLLVM >= 17 in the usual system places, or None."""
    for v in range(22, MIN_LLVM[0] - 1, -1):
        for pattern in _LLVM_SEARCH:
            hits = sorted(glob.glob(pattern.format(v=v)))
            if hits:
                return hits[0]
    return None


def prefer_system_llvm() -> None:
    """Point Dr.Jit at a usable libLLVM (sets ``DRJIT_LIBLLVM_PATH`` unless the user did).

    Must run before Dr.Jit initializes its LLVM backend; ``import pica_mi`` calls it.
    """
    if os.environ.get("DRJIT_LIBLLVM_PATH"):
        return
    path = find_system_llvm()
    if path:
        os.environ["DRJIT_LIBLLVM_PATH"] = path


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
    where = os.environ.get("DRJIT_LIBLLVM_PATH")
    if version == (0, 0, 0) or version[0] < 0:
        found = f"could not use the libLLVM at DRJIT_LIBLLVM_PATH={where}" if where \
            else "found no usable libLLVM shared library"
        raise LLVMVersionError(f"Dr.Jit's LLVM backend {found}. " + llvm_install_hint())
    if version < MIN_LLVM:
        found = ".".join(map(str, version))
        where = f" (from DRJIT_LIBLLVM_PATH={where})" if where else ""
        raise LLVMVersionError(
            f"Dr.Jit loaded libLLVM {found}{where}, which aborts the process inside LLVM when kernels "
            f"compile (\"Cannot select ... fminimum\"); pica-mi needs libLLVM >= {MIN_LLVM[0]}. "
            + llvm_install_hint()
        )
    return version


def gpu_available() -> bool:
    """True when Dr.Jit's CUDA backend can run here (a GPU and its driver)."""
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
    return GPU_VARIANT if gpu_available() else DEFAULT_VARIANT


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
    if variant.startswith("cuda_") and not gpu_available():
        raise RuntimeError(f"Mitsuba variant '{variant}' needs a CUDA GPU and driver, and Dr.Jit "
                           f"found none; use {DEFAULT_VARIANT} (unset {ENV_VARIANT})")
    if mi.variant() != variant:
        mi.set_variant(variant)
    from pica_mi.plugins import register_all

    register_all()
    return variant


def set_threads(n: int | None) -> None:
    """Use ``n`` CPU threads in PyTorch and Dr.Jit (None or 0: leave both as they are)."""
    if n:
        import drjit as dr
        import torch

        torch.set_num_threads(n)
        dr.set_thread_count(n)


def device():
    """The ``torch.device`` where PyTorch tensors that meet Dr.Jit arrays must live.

    Under a ``cuda_*`` Mitsuba variant, Dr.Jit's arrays are on the GPU its CUDA backend runs on
    (device 0 unless Dr.Jit says otherwise): ``torch.device("cuda", index)``, so that
    ``dr.wrap`` hands tensors over without crossing devices. Under any other variant, or none
    yet, ``torch.device("cpu")``. Cheap: reads the variant and Dr.Jit's device id, launches no
    kernel.
    """
    import torch

    mi = sys.modules.get("mitsuba")
    variant = mi.variant() if mi is not None else None
    if not variant or not variant.startswith("cuda_"):
        return torch.device("cpu")
    try:
        index = int(mi.Float().__dlpack_device__()[1])
    except Exception:  # an older Dr.Jit without the DLPack device query
        index = 0
    return torch.device("cuda", index)
