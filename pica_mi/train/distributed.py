"""Data-parallel training with ``torch.distributed`` (gloo on the CPU, NCCL on CUDA).

Launch any fit with ``torchrun``::

    torchrun --nproc-per-node 2 -m pica_mi.cli.main fit pica --capture CAP --out RUN

The scheme keeps a data-parallel fit equal to a one-process fit of the same *global* batch:

* every process seeds the same generators, so every process draws the same global batch (view
  choices, latent noise, ray samples); a method then works on :func:`shard` of it, its own
  contiguous slice, and returns *means over that slice* (the slices have equal size);
* after ``backward`` the trainer averages the gradients of all trainable parameters over the
  processes (:func:`average_gradients`). Parameters whose values live in Dr.Jit during a render
  (the pixel decoder's weights and maps) are PyTorch tensors handed to Dr.Jit through
  ``dr.wrap``; their gradients arrive in ``.grad`` like any other and are averaged with them;
* logged scalars and a method's moving averages are averaged the same way
  (:func:`all_reduce_mean`), so every process holds identical parameters and buffers;
* only rank 0 writes the run folder (checkpoints, logs, TensorBoard, plots); all ranks resume
  from the checkpoint rank 0 chose.

Outside ``torchrun`` (no ``WORLD_SIZE`` in the environment) everything here is a no-op and
:func:`world_size` is 1.
"""
from __future__ import annotations

import datetime
import os
from collections.abc import Sequence

import torch

__all__ = ["init_from_env", "is_distributed", "rank", "world_size", "is_main", "shard",
           "all_reduce_mean", "average_gradients", "broadcast_module", "broadcast_object",
           "any_true", "barrier", "shutdown"]


def is_distributed() -> bool:
    return (torch.distributed.is_available() and torch.distributed.is_initialized()
            and torch.distributed.get_world_size() > 1)


def rank() -> int:
    return torch.distributed.get_rank() if is_distributed() else 0


def world_size() -> int:
    return torch.distributed.get_world_size() if is_distributed() else 1


def is_main() -> bool:
    return rank() == 0


def init_from_env(backend: str | None = None, timeout_s: float = 1800.0) -> bool:
    """Join the process group that ``torchrun`` describes in the environment (``RANK``,
    ``WORLD_SIZE``, ``MASTER_ADDR``, ``MASTER_PORT``). Returns True when running with more
    than one process. ``backend`` defaults to NCCL when CUDA is available, else gloo."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return False
    if not torch.distributed.is_available():
        raise RuntimeError("WORLD_SIZE > 1 but this PyTorch build has no torch.distributed")
    if torch.distributed.is_initialized():
        return True
    if backend is None:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    torch.distributed.init_process_group(backend,
                                         timeout=datetime.timedelta(seconds=timeout_s))
    return True


def shutdown() -> None:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def shard(items: Sequence, what: str = "batch"):
    """This process's contiguous slice of a global batch of ``len(items)`` (which must divide
    evenly over the processes, so that means over slices average to the global mean)."""
    n, w = len(items), world_size()
    if n % w:
        raise ValueError(f"a global {what} of {n} does not split evenly over {w} processes; "
                         f"choose a multiple of {w}")
    k = n // w
    return items[rank() * k:(rank() + 1) * k]


def _device_of(tensors: Sequence[torch.Tensor]) -> torch.device:
    if torch.distributed.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return tensors[0].device if tensors else torch.device("cpu")


def all_reduce_mean(tensors: Sequence[torch.Tensor]) -> None:
    """Replace each tensor (in place) by its mean over the processes; one flat all-reduce."""
    tensors = [t for t in tensors if t is not None]
    if not is_distributed() or not tensors:
        return
    dev = _device_of(tensors)
    flat = torch.cat([t.detach().reshape(-1).to(dev, torch.float64) for t in tensors])
    torch.distributed.all_reduce(flat)
    flat /= world_size()
    offset = 0
    for t in tensors:
        n = t.numel()
        t.copy_(flat[offset:offset + n].view_as(t).to(t.device, t.dtype))
        offset += n


def average_gradients(params: Sequence[torch.Tensor]) -> None:
    """Average ``p.grad`` over the processes for every parameter; a parameter without a
    gradient on this process counts as a zero gradient (and gets one if any process had one,
    so that all processes keep identical optimiser states)."""
    if not is_distributed():
        return
    params = list(params)
    has = torch.tensor([float(p.grad is not None) for p in params])
    all_reduce_mean([has])
    for p, h in zip(params, has.tolist()):
        if h > 0 and p.grad is None:
            p.grad = torch.zeros_like(p)
    all_reduce_mean([p.grad for p in params if p.grad is not None])


def any_true(flag: bool) -> bool:
    """True on every process when ``flag`` is true on any (for stop decisions)."""
    if not is_distributed():
        return bool(flag)
    t = torch.tensor([1.0 if flag else 0.0])
    all_reduce_mean([t])
    return bool(t.item() > 0)


def broadcast_module(module: torch.nn.Module) -> None:
    """Copy rank 0's parameters and buffers into every process's ``module``."""
    if not is_distributed():
        return
    tensors = list(module.state_dict().values())
    dev = _device_of(tensors)
    for t in tensors:
        if not torch.is_tensor(t):
            continue
        buf = t.detach().to(dev).contiguous()
        torch.distributed.broadcast(buf, src=0)
        t.copy_(buf.to(t.device))


def broadcast_object(obj):
    """Rank 0's ``obj`` (picklable) on every process."""
    if not is_distributed():
        return obj
    box = [obj]
    torch.distributed.broadcast_object_list(box, src=0)
    return box[0]


def barrier() -> None:
    if is_distributed():
        torch.distributed.barrier()
