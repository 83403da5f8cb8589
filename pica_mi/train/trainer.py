"""The training loop shared by every method: Adam, checkpoints, resume, logs, progress.

A run folder holds::

    trainer.json            the TrainerConfig of the latest fit
    checkpoints/step_*.pt   the newest ``keep_checkpoints`` states (see checkpoint.py)
    metrics.jsonl           one record per logged step (see logging.py)
    tensorboard/            TensorBoard scalars and images
    images/                 PNG snapshots of method.log_images
    loss.png                the logged scalars, plotted at the end of a fit
    .lock                   held while a fit runs (a second trainer on the folder fails)

Step ``s`` (1-based): ``losses = method.training_step(s, rng)``, ``losses["loss"].backward()``,
optional gradient clipping, ``optimizer.step()``, ``optimizer.zero_grad(set_to_none=True)``,
``method.after_step(s)`` under ``torch.no_grad``. A checkpoint "of step s" is the state after
all of that. Logged scalars are means over the steps since the previous log (the partial sums
are checkpointed, so a resumed run logs the same values as an uninterrupted one).

The learning rate of a parameter group at step ``s`` is ``lr(s) * param_groups[prefix] *
method.lr_scales(s)[prefix]``: the decay, the group's fixed multiplier, and the method's
stage multiplier where the method has ``lr_scales`` (a group it does not name keeps 1;
HFA-GP's ``generator.`` group is 0 in its first stage).

Under ``torchrun`` (see :mod:`pica_mi.train.distributed`) gradients and logged scalars are
averaged over the processes after ``backward``, stop decisions (``max_minutes``, SIGINT) are
shared, and only rank 0 writes the run folder.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from pica_mi.io import atomic_write_text
from pica_mi.train import distributed as dist
from pica_mi.train.checkpoint import (CheckpointDir, CheckpointError, load_checkpoint,
                                      set_rng_state, set_torch_rng_states, torch_rng_states)
from pica_mi.train.config import TrainerConfig
from pica_mi.train.logging import RunLogger, plot_losses, read_metrics
from pica_mi.train.method import Method, check_method

log = logging.getLogger("pica_mi.train")

# names the trainer adds to each record; a method may not return them
_TRAINER_KEYS = ("step", "time", "samples_per_s", "grad_norm")


class _RunLock:
    """An exclusive ``flock`` on ``run_dir/.lock`` (released by the kernel if the process
    dies); a no-op where ``fcntl`` is missing."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / ".lock"
        self._f = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:
            return self
        self._f = open(self.path, "a")
        try:
            fcntl.flock(self._f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._f.close()
            self._f = None
            raise ValueError(f"{self.path.parent}: another trainer is running in this folder "
                             f"(lock {self.path})") from None
        return self

    def __exit__(self, *exc):
        if self._f is not None:
            self._f.close()
            self._f = None


class Trainer:
    """Fits ``method.model`` with Adam, checkpointing to and logging in ``run_dir``.

    Args:
        run_dir: the run folder (created on ``fit``).
        method: a :class:`~pica_mi.train.Method`.
        config: settings; default ``TrainerConfig()``.

    Attributes after ``fit``: ``optimizer``, ``rng`` (the numpy generator), ``step`` (last
    completed step), ``checkpoints`` (:class:`CheckpointDir`).
    """

    def __init__(self, run_dir: str | os.PathLike, method: Method,
                 config: TrainerConfig | None = None):
        check_method(method)
        self.run_dir = Path(run_dir)
        self.method = method
        self.config = config if config is not None else TrainerConfig()
        self.checkpoints = CheckpointDir(self.run_dir / "checkpoints",
                                         keep=self.config.keep_checkpoints)
        self.optimizer: torch.optim.Optimizer | None = None
        self.rng: np.random.Generator | None = None
        self.step = 0
        self._group_names: list[list[str]] = []
        self._group_mults: list[float] = []
        self._interrupt = False
        self._t_fit: float | None = None
        self._fit_seconds_before = 0.0

    # ------------------------------------------------------------------------ optimiser
    def build_optimizer(self) -> torch.optim.Adam:
        """Adam over the trainable parameters of ``method.model``: one group of the
        parameters matching no prefix of ``config.param_groups`` (lr ``config.lr``), then one
        group per prefix (sorted; lr ``config.lr * multiplier``; longest prefix wins)."""
        cfg = self.config
        prefixes = sorted((cfg.param_groups or {}).items())
        named = [(n, p) for n, p in self.method.model.named_parameters() if p.requires_grad]
        buckets: dict[str | None, list[tuple[str, torch.nn.Parameter]]] = {None: []}
        buckets.update({pre: [] for pre, _ in prefixes})
        for n, p in named:
            match = [pre for pre, _ in prefixes if n.startswith(pre)]
            buckets[max(match, key=len) if match else None].append((n, p))
        unused = [pre for pre, _ in prefixes if not buckets[pre]]
        if unused:
            examples = ", ".join(n for n, _ in named[:5])
            raise ValueError(f"TrainerConfig.param_groups: prefixes {unused} match no trainable "
                             f"parameter (names look like: {examples}, ...)")
        groups, self._group_names, self._group_mults = [], [], []
        for pre, mult in [(None, 1.0)] + prefixes:
            if not buckets[pre]:
                continue
            groups.append({"params": [p for _, p in buckets[pre]], "lr": cfg.lr * mult,
                           "group": pre if pre is not None else ""})
            self._group_names.append([n for n, _ in buckets[pre]])
            self._group_mults.append(mult)
        return torch.optim.Adam(groups, lr=cfg.lr, betas=cfg.betas,
                                weight_decay=cfg.weight_decay)

    def _lr_at(self, step: int, fit_seconds: float = 0.0) -> float:
        """The learning rate of ``step``, ``fit_seconds`` into the run's fitting."""
        cfg = self.config
        frac = (step - 1) / max(cfg.iters - 1, 1)
        if cfg.lr_schedule == "time":
            frac = max(frac, fit_seconds / (60.0 * cfg.max_minutes))
        return cfg.lr * cfg.lr_final ** min(max(frac, 0.0), 1.0)

    def fit_seconds(self) -> float:
        """Seconds this run has spent fitting: earlier calls to ``fit`` (from the checkpoint
        resumed) and this one so far."""
        running = time.monotonic() - self._t_fit if self._t_fit is not None else 0.0
        return self._fit_seconds_before + running

    def _set_lr(self, step: int) -> None:
        seconds = self.fit_seconds()
        if self.config.lr_schedule == "time" and dist.is_distributed():
            # every process steps with the same learning rate: the mean of their clocks
            shared = torch.tensor([seconds], dtype=torch.float64)
            dist.all_reduce_mean([shared])
            seconds = float(shared)
        lr = self._lr_at(step, seconds)
        scales = self._stage_scales(step)
        for g, mult in zip(self.optimizer.param_groups, self._group_mults):
            g["lr"] = lr * mult * scales.get(g["group"], 1.0)

    def _stage_scales(self, step: int) -> dict[str, float]:
        """The method's per-group multipliers of ``step`` (``method.lr_scales``), checked."""
        hook = getattr(self.method, "lr_scales", None)
        if not callable(hook):
            return {}
        scales = {str(k): float(v) for k, v in hook(step).items()}
        unknown = sorted(set(scales) - {g["group"] for g in self.optimizer.param_groups})
        if unknown or any(not math.isfinite(v) or v < 0 for v in scales.values()):
            raise ValueError(f"{type(self.method).__name__}.lr_scales({step}) must map "
                             f"optimiser groups ({[g['group'] for g in self.optimizer.param_groups]}"
                             f") to multipliers >= 0, got {scales}")
        return scales

    def _apply_config_hyperparameters(self) -> None:
        for g, mult in zip(self.optimizer.param_groups, self._group_mults):
            g["lr"] = self.config.lr * mult
            g["betas"] = self.config.betas
            g["weight_decay"] = self.config.weight_decay

    # ------------------------------------------------------------------------ state
    def _trainer_extra(self, sums: dict[str, list]) -> dict:
        return {"trainer": {"log_sums": {k: list(v) for k, v in sums.items()},
                            "fit_seconds": self.fit_seconds(),
                            "param_group_names": self._group_names,
                            "config": json.loads(self.config.to_json())}}

    def _restore(self, path: Path, state: dict) -> dict:
        """Load ``state`` into model, optimiser and generators; returns the trainer extra."""
        if state.get("weights_only"):
            raise CheckpointError(path, "a weights-only checkpoint (no optimiser state): it "
                                        "evaluates and renders, but a fit cannot resume from it")
        model = self.method.model
        try:
            model.load_state_dict(state["model"])
        except (RuntimeError, ValueError) as exc:
            raise CheckpointError(path, f"does not fit {type(model).__name__}: "
                                        f"{' '.join(str(exc).split())}") from None
        extra = state["extra"].get("trainer", {})
        saved_groups = extra.get("param_group_names")
        if saved_groups is not None and saved_groups != self._group_names:
            raise CheckpointError(path, "its optimiser parameter groups differ from those of "
                                        "this config/model (param_groups or the model changed)")
        try:
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(path, f"optimiser state does not fit: {exc}") from None
        self._apply_config_hyperparameters()
        np_state = state["rng"]["numpy"]
        bitgen = getattr(np.random, str(np_state.get("bit_generator")), None)
        if bitgen is None:
            raise CheckpointError(path, f"unknown numpy bit generator "
                                        f"{np_state.get('bit_generator')!r}")
        self.rng = np.random.Generator(bitgen())
        set_rng_state(self.rng, np_state)
        set_torch_rng_states(state["rng"])
        self.step = state["step"]
        return extra

    def _save(self, sums: dict[str, list]) -> Path:
        if not dist.is_main():
            return self.checkpoints.path_for(self.step)
        return self.checkpoints.save(self.step, self.method.model, self.optimizer, self.rng,
                                     self._trainer_extra(sums))

    # ------------------------------------------------------------------------ one step
    def _scalars(self, step: int, losses) -> tuple[torch.Tensor, dict[str, float]]:
        name = type(self.method).__name__
        if not isinstance(losses, dict) or "loss" not in losses:
            raise ValueError(f"{name}.training_step (step {step}) must return a dict with a "
                             f"'loss' entry, got {type(losses).__name__}"
                             + (f" with keys {sorted(losses)}" if isinstance(losses, dict) else ""))
        loss = losses["loss"]
        if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
            raise ValueError(f"{name}.training_step (step {step}): 'loss' must be a scalar "
                             f"tensor, got {type(loss).__name__} "
                             f"{tuple(loss.shape) if isinstance(loss, torch.Tensor) else ''}")
        if not loss.requires_grad:
            raise ValueError(f"{name}.training_step (step {step}): 'loss' does not require grad "
                             "(computed without the model's parameters or under no_grad)")
        values: dict[str, float] = {}
        for k, v in losses.items():
            if k in _TRAINER_KEYS:
                raise ValueError(f"{name}.training_step: {k!r} is a name the trainer logs itself; "
                                 "rename it")
            if isinstance(v, torch.Tensor):
                if v.numel() != 1:
                    raise ValueError(f"{name}.training_step (step {step}): {k!r} must be a "
                                     f"scalar, got shape {tuple(v.shape)}")
                values[k] = float(v.detach())
            elif isinstance(v, (int, float, np.number)) and not isinstance(v, bool):
                values[k] = float(v)
            else:
                raise ValueError(f"{name}.training_step (step {step}): {k!r} must be a tensor "
                                 f"or a number, got {type(v).__name__}")
        return loss, values

    def _grad_norm(self, params: list[torch.Tensor]) -> float:
        if self.config.grad_clip is not None:
            return float(torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip))
        grads = [p.grad for p in params if p.grad is not None]
        if not grads:
            return 0.0
        dev = grads[0].device
        norms = torch.stack([torch.linalg.vector_norm(g.detach()).to(dev) for g in grads])
        return float(torch.linalg.vector_norm(norms))

    def _log_images(self, logger: RunLogger, step: int) -> None:
        fn = getattr(self.method, "log_images", None)
        if fn is None:
            return
        devices = (list(range(torch.cuda.device_count()))
                   if torch.cuda.is_available() and torch.cuda.is_initialized() else [])
        with torch.random.fork_rng(devices=devices), torch.no_grad():
            images = fn(step) or {}
        if images:
            logger.log_images(step, images)

    # ------------------------------------------------------------------------ SIGINT
    def _on_sigint(self, signum, frame):
        if self._interrupt:
            raise KeyboardInterrupt
        self._interrupt = True
        os.write(2, b"\ninterrupt: stopping after this step and checkpointing "
                    b"(interrupt again to stop at once)\n")

    def _install_sigint(self):
        if threading.current_thread() is not threading.main_thread():
            return None
        previous = signal.getsignal(signal.SIGINT)
        if previous is not signal.default_int_handler:
            return None
        signal.signal(signal.SIGINT, self._on_sigint)
        return previous

    # ------------------------------------------------------------------------ the loop
    def fit(self, resume: bool = False) -> dict:
        """Train to ``config.iters``; returns the last logged record (``{"step", "time",
        "samples_per_s", "loss", ...}``; ``{}`` when nothing was ever logged).

        ``resume=False`` refuses (``ValueError``) a run folder that has checkpoints;
        ``resume=True`` continues from the newest readable checkpoint (from scratch, with a
        warning, when there is none at all). Raises ``FloatingPointError`` on a non-finite
        loss or gradient norm (the last good state is checkpointed first) and re-raises
        ``KeyboardInterrupt`` after checkpointing the last completed step.
        """
        existing = self.checkpoints.list()
        if existing and not resume:
            raise ValueError(f"{self.run_dir}: a run with {len(existing)} checkpoint(s) (newest "
                             f"{existing[-1][1].name}) exists; use --resume or another --out")
        if not dist.is_main():
            return self._fit(resume, existing)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with _RunLock(self.run_dir):
            return self._fit(resume, existing)

    def _latest_good(self) -> tuple[Path, dict] | None:
        """Rank 0 picks the newest readable checkpoint (setting corrupt ones aside); the other
        processes load the one it picked."""
        found = self.checkpoints.latest_good() if dist.is_main() else None
        step = dist.broadcast_object(found[1]["step"] if found is not None else None)
        if found is None and step is not None:
            path = self.checkpoints.path_for(step)
            found = (path, load_checkpoint(path))
        return found

    def _fit(self, resume: bool, existing) -> dict:
        cfg = self.config
        method = self.method
        self.optimizer = self.build_optimizer()
        extra: dict = {}
        found = self._latest_good() if resume else None
        if found is not None:
            path, state = found
            extra = self._restore(path, state)
            log.info("resuming %s from step %d (%s)", self.run_dir, self.step, path.name)
        elif resume and existing:
            raise ValueError(f"{self.run_dir}: no readable checkpoint (the corrupt ones are "
                             f"kept as {self.checkpoints.root}/*.corrupt)")
        else:
            if resume:
                log.warning("%s: no checkpoint to resume from; starting from scratch",
                            self.run_dir)
            self.step = 0
            self.rng = np.random.default_rng(cfg.seed)
            torch.manual_seed(cfg.seed)
        dist.broadcast_module(self.method.model)
        main = dist.is_main()

        had_logs = (self.run_dir / "metrics.jsonl").exists() or \
            (self.run_dir / "tensorboard").exists()
        logger = None
        if main:
            logger = RunLogger(self.run_dir,
                               purge_step=self.step + 1 if (had_logs or self.step) else None)
            logger.truncate_after(self.step)
            self._write_config()
        dist.barrier()  # the other ranks read the metrics only after rank 0 truncated them
        previous = [r for r in read_metrics(self.run_dir) if r["step"] <= self.step]
        last_record: dict = previous[-1] if previous else {}

        # name -> [sum, count] of the values since the last log (a method may return a
        # name only on some steps)
        sums: dict[str, list] = {k: list(v) for k, v in extra.get("log_sums", {}).items()}
        params = [p for g in self.optimizer.param_groups for p in g["params"]]
        last_saved = self.step if found is not None else -1
        self._fit_seconds_before = float(extra.get("fit_seconds", 0.0))
        t_fit = self._t_fit = time.monotonic()
        busy_s, busy_steps = 0.0, 0
        phase, snapshot = "done", None
        self._interrupt = False
        previous_handler = self._install_sigint()
        by_time = cfg.lr_schedule == "time"  # the bar shows the time budget, not the steps
        bar = tqdm(total=round(60 * cfg.max_minutes) if by_time else cfg.iters,
                   initial=0 if by_time else min(self.step, cfg.iters),
                   disable=not (cfg.progress and main), desc=type(method).__name__,
                   dynamic_ncols=True, unit="s" if by_time else "step")

        def save_if_new() -> Path | None:
            nonlocal last_saved
            if self.step > 0 and self.step != last_saved:
                last_saved = self.step
                return self._save(sums)
            return self.checkpoints.path_for(self.step) if self.step == last_saved else None

        def fail(s: int, what: str, values: dict[str, float]):
            set_rng_state(self.rng, snapshot[0])
            set_torch_rng_states(snapshot[1])
            self.optimizer.zero_grad(set_to_none=True)
            path = save_if_new()
            terms = ", ".join(f"{k}={v:.6g}" for k, v in values.items())
            where = (f"last good state (step {self.step}) saved in {path}" if path is not None
                     else "nothing saved (first step)")
            raise FloatingPointError(f"non-finite {what} at step {s} ({terms}); {where}")

        try:
            while self.step < cfg.iters:
                s = self.step + 1
                snapshot = (self.rng.bit_generator.state, torch_rng_states())
                phase = "compute"
                t0 = time.perf_counter()
                loss, values = self._scalars(s, method.training_step(s, self.rng))
                values = self._mean_over_processes(values)
                if not math.isfinite(values["loss"]):
                    fail(s, "loss", values)
                loss.backward()
                dist.average_gradients(params)
                grad_norm = self._grad_norm(params)
                if not math.isfinite(grad_norm):
                    fail(s, "gradient norm", {**values, "grad_norm": grad_norm})
                phase = "update"
                if self.config.lr_final != 1.0 or callable(getattr(method, "lr_scales", None)):
                    self._set_lr(s)
                self.optimizer.step()
                self.optimizer.zero_grad(set_to_none=True)
                after = getattr(method, "after_step", None)
                if after is not None:
                    with torch.no_grad():
                        after(s)
                self.step, phase = s, "done"
                del loss
                busy_s += time.perf_counter() - t0
                busy_steps += 1
                values["grad_norm"] = grad_norm
                for k, v in values.items():
                    acc = sums.setdefault(k, [0.0, 0])
                    acc[0] += v
                    acc[1] += 1
                if by_time:
                    bar.update(min(round(time.monotonic() - t_fit), bar.total) - bar.n)
                else:
                    bar.update(1)

                last = s == cfg.iters
                out_of_time = dist.any_true(cfg.max_minutes is not None and
                                            time.monotonic() - t_fit > 60.0 * cfg.max_minutes)
                self._interrupt = dist.any_true(self._interrupt)
                if s % cfg.log_every == 0 or last or out_of_time:
                    sps = (method.samples_per_step * busy_steps / busy_s
                           if busy_s > 0 else None)
                    means = {k: t / n for k, (t, n) in sums.items()}
                    last_record = (logger.log(s, means, sps) if logger is not None
                                   else {"step": s, "samples_per_s": sps, **means})
                    sums, busy_s, busy_steps = {}, 0.0, 0
                    bar.set_postfix(**({"step": s} if by_time else {}),
                                    loss=f"{last_record['loss']:.4g}"
                                    if last_record.get("loss") is not None else "nan",
                                    samples_per_s=f"{sps:.4g}" if sps else "-", refresh=False)
                if s % cfg.checkpoint_every == 0 or last or out_of_time or self._interrupt:
                    save_if_new()
                if logger is not None and cfg.image_every and (s % cfg.image_every == 0 or last):
                    self._log_images(logger, s)
                if self._interrupt:
                    raise KeyboardInterrupt(f"interrupted after step {s}; checkpoint saved")
                if out_of_time:
                    log.warning("%s: stopping at step %d after max_minutes=%g; resume to "
                                "continue", self.run_dir, s, cfg.max_minutes)
                    break
        except KeyboardInterrupt:
            if phase == "compute":
                set_rng_state(self.rng, snapshot[0])
                set_torch_rng_states(snapshot[1])
                self.optimizer.zero_grad(set_to_none=True)
                phase = "done"
            if phase == "done":
                path = save_if_new()
                log.warning("%s: interrupted; last completed step %d%s", self.run_dir,
                            self.step, f", checkpoint {path}" if path else "")
            else:
                log.error("%s: interrupted during the parameter update of step %d; that state "
                          "is not saved (newest checkpoint: step %d)", self.run_dir,
                          self.step + 1, max(last_saved, 0))
            raise
        finally:
            bar.close()
            if previous_handler is not None:
                signal.signal(signal.SIGINT, previous_handler)
            if logger is not None:
                logger.close()
                try:
                    plot_losses(self.run_dir)
                except Exception as exc:  # a plot must never hide the real outcome of the fit
                    log.warning("%s: could not plot the losses (%s)", self.run_dir, exc)
        dist.barrier()
        return last_record

    @staticmethod
    def _mean_over_processes(values: dict[str, float]) -> dict[str, float]:
        if not dist.is_distributed():
            return values
        keys = sorted(values)
        # a checksum of the names first (one number, whatever the names): its mean equals this
        # rank's only if every rank returned the same names
        names = float(zlib.crc32("\0".join(keys).encode()))
        check = torch.tensor([names], dtype=torch.float64)
        dist.all_reduce_mean([check])
        if check.item() != names:
            raise ValueError(f"rank {dist.rank()}: training_step returned the scalars {keys}, "
                             "unlike another rank's; every process must return the same names")
        t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
        dist.all_reduce_mean([t])
        return dict(zip(keys, t.tolist()))

    def _write_config(self) -> None:
        path = self.run_dir / "trainer.json"
        text = self.config.to_json()
        if path.exists():
            try:
                old = dataclasses.asdict(TrainerConfig.from_json(path.read_text()))
                new = dataclasses.asdict(self.config)
                changed = {k: (old[k], new[k]) for k in new if old[k] != new[k]}
                if changed:
                    log.info("%s: config changed since the last fit: %s", path, changed)
            except (ValueError, OSError) as exc:
                log.warning("%s: previous trainer.json unreadable (%s); replacing it", path, exc)
        atomic_write_text(path, text)
