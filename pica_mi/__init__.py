"""pica-mi: neural face avatars fitted by differentiable rendering on Mitsuba 3 and Dr.Jit.

``import pica_mi`` is cheap and runs no kernel. :func:`set_variant` chooses the Mitsuba variant
(checking the LLVM that Dr.Jit found first) and registers the plugins of ``pica_mi.plugins``
under stable names, so that ``scenes/*.xml`` load with ``mi.load_file``. Where Mitsuba already
has a variant set when the package is imported, the plugins are registered right away.
:func:`device` is the torch device of the variant (the GPU Dr.Jit uses under ``cuda_*``
variants, else the CPU): where models and the tensors handed to Dr.Jit live.
"""
from __future__ import annotations

from pica_mi.variant import (LLVMVersionError, check_llvm, choose_variant, device,
                             prefer_system_llvm, set_threads, set_variant)

prefer_system_llvm()

__version__ = "0.1.0"
__all__ = ["set_variant", "set_threads", "choose_variant", "check_llvm", "device",
           "LLVMVersionError", "__version__"]


def _register_if_variant_set() -> None:
    import sys

    mi = sys.modules.get("mitsuba")
    if mi is None:
        return
    try:
        current = mi.variant()
    except Exception:
        return
    if current:
        from pica_mi.plugins import register_all

        register_all()


_register_if_variant_set()


def _on_variant_change(*_args) -> None:
    try:
        from pica_mi.plugins import register_all

        register_all()
    except Exception:  # a variant without our plugins' needs must not break mi.set_variant
        pass


try:
    import mitsuba as _mi

    _mi.detail.add_variant_callback(_on_variant_change)
except Exception:  # pragma: no cover - mitsuba missing or too old
    pass
