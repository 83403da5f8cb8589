"""The method registry: one :class:`MethodSpec` per method; ``fit``, ``eval``, ``render`` and
``report`` look a method up here instead of branching on it.

A method package (``pica_mi/pica``, ``pica_mi/pva``, a third party's) exports a ``spec.py``
that builds its :class:`MethodSpec` and calls :func:`register`. The built-in methods are
registered by :func:`methods`; another package registers through the ``pica_mi.methods``
entry point group, whose entries name a ``MethodSpec`` (or a function returning one)::

    [project.entry-points."pica_mi.methods"]
    mymethod = "my_package.spec:SPEC"

What a spec says, and what the shared run layer here does with it:

* ``add_arguments(parser)`` adds the method's own ``fit`` options (usually derived from its
  configuration dataclass with :func:`config_options`); the options every fit has (``--out``,
  ``--config``, ``--iters``, ``--lr``, ``--batch``, ``--seed``, ``--threads``, checkpoints,
  logs, ``--resume``, ``--quiet``) are added once by :func:`add_fit_arguments`.
* ``new_config(args)`` the validated configuration of a new fit, before anything is written;
  ``create_run(args, out, cfg)`` writes the run folder and returns the trainable method;
  ``open_run(run_dir, data_dir, load_weights, progress)`` reopens one.
* ``eval_items(method, split, args)`` what one evaluation image is; ``predict(method, item)``
  its render: ``{"name", "rgb", "gt", "metric_mask", "grid_label", "fields", "extra"}``;
  :func:`evaluate` is the one loop over them.
* ``render(args, run_dir)`` and ``report(args)`` are the method's ``render`` / ``report``.
* ``example(folder)`` makes tiny data and returns the arguments that fit, evaluate, render
  and report it in seconds: ``{"data": DIR, "fit": [...], "eval": [...], "render": [...],
  "report": [...]}``. The test suite runs that chain for every registered method, so a new
  method is covered the day it registers.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

ENTRY_POINT_GROUP = "pica_mi.methods"
BUILTIN_SPECS = ("pica_mi.pica.spec", "pica_mi.pva.spec", "pica_mi.prior.spec",
                 "pica_mi.hfagp.spec")


@dataclass(frozen=True)
class MethodSpec:
    """Everything the command line and the shared run layer need to know of a method.

    ``name``: the ``fit`` subcommand (``pica``); ``run_file``: the JSON file that marks a run
    folder of this method (``pica.json``); ``data_option``: the ``fit`` option naming what is
    fitted (``capture``, ``corpus``); ``splits``: the evaluation splits the method offers
    (names of :data:`pica_mi.train.splits.SPLIT_VOCABULARY`); ``eval_options``: the ``eval``
    options it reads (``views``, ``samples``) beyond the common ones; ``use_masks_from(method,
    path)``: score against the masks of another capture or corpus (``eval --masks-from``)."""

    name: str
    help: str
    run_file: str
    data_option: str
    data_help: str
    splits: tuple[str, ...]
    add_arguments: Callable[[argparse.ArgumentParser], None]
    new_config: Callable
    create_run: Callable
    open_run: Callable
    trainer_options: Callable
    eval_items: Callable
    predict: Callable
    render: Callable | None = None
    report: Callable | None = None
    add_report_arguments: Callable | None = None
    eval_options: tuple[str, ...] = ()
    check_eval: Callable | None = None
    finish_summary: Callable | None = None
    summary: Callable | None = None
    grid_title: Callable | None = None
    example: Callable | None = None
    use_masks_from: Callable | None = None
    title: str = ""

    @property
    def display_name(self) -> str:
        """The method's name in messages (``PiCA``)."""
        return self.title or self.name

    def is_run(self, path) -> bool:
        return (Path(path) / self.run_file).is_file()


_REGISTRY: dict[str, MethodSpec] = {}
_loaded = False


def register(spec: MethodSpec) -> MethodSpec:
    """Add ``spec`` to the registry (the same spec twice is fine; another under a taken name
    or run file is an error)."""
    if not isinstance(spec, MethodSpec):
        raise TypeError(f"register() takes a MethodSpec, got {type(spec).__name__}")
    for other in _REGISTRY.values():
        if other is spec or other.name == spec.name and other == spec:
            return spec
        if other.name == spec.name or other.run_file == spec.run_file:
            raise ValueError(f"method {spec.name!r} ({spec.run_file}) clashes with the "
                             f"registered {other.name!r} ({other.run_file})")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Remove a method (tests register toy methods and take them away again)."""
    _REGISTRY.pop(name, None)


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    import importlib
    from importlib.metadata import entry_points

    for module in BUILTIN_SPECS:
        importlib.import_module(module)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            register(obj() if callable(obj) and not isinstance(obj, MethodSpec) else obj)
        except Exception as exc:  # a broken plug-in must not take the built-in methods down
            print(f"pica-mi: warning: method entry point {ep.name!r} ({ep.value}) could not "
                  f"be loaded: {exc}", file=sys.stderr)


def methods() -> dict[str, MethodSpec]:
    """Every registered method, by name (built-in ones first)."""
    _load()
    return dict(_REGISTRY)


def get(name: str) -> MethodSpec:
    known = methods()
    if name not in known:
        raise ValueError(f"unknown method {name!r}; registered: {', '.join(known)}")
    return known[name]


def spec_of_run(run_dir) -> MethodSpec:
    """The method whose run file ``run_dir`` holds; FileNotFoundError naming every run file
    looked for otherwise."""
    for spec in methods().values():
        if spec.is_run(run_dir):
            return spec
    files = " or ".join(s.run_file for s in methods().values())
    raise FileNotFoundError(f"{run_dir}: not a fitted run (no {files})")


def find_run_spec(path) -> MethodSpec | None:
    """The method of the run folder ``path``, or None when it is not a run."""
    for spec in methods().values():
        if spec.is_run(path):
            return spec
    return None


# ------------------------------------------------------------------ options from configs
@dataclass(frozen=True)
class ConfigOption:
    """A ``fit`` option that sets a field of the method's configuration.

    ``path`` is the dotted field name in the configuration (``volume.n_samples``); the flag,
    type, choices and default come from the field unless given. ``on_off`` makes a bool field
    an ``on|off`` choice; ``nargs`` a tuple field a list."""

    flag: str
    path: str
    help: str
    type: Callable | None = None
    choices: Sequence | None = None
    nargs: str | None = None
    on_off: bool = False
    metavar: str | None = None

    @property
    def dest(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")


def config_options(parser: argparse.ArgumentParser, config_type: type,
                   options: Sequence[ConfigOption]) -> None:
    """Add one argparse option per :class:`ConfigOption`, typed from ``config_type``'s
    dataclass fields (default None: the configuration's own value is kept)."""
    for opt in options:
        kind = opt.type or _field_type(config_type, opt.path)
        kwargs: dict = {"default": None, "help": opt.help, "dest": opt.dest}
        if opt.on_off:
            kwargs["choices"] = ["on", "off"]
        else:
            kwargs["type"] = kind
            if opt.choices is not None:
                kwargs["choices"] = list(opt.choices)
        if opt.nargs:
            kwargs["nargs"] = opt.nargs
        if opt.metavar:
            kwargs["metavar"] = opt.metavar
        parser.add_argument(opt.flag, **kwargs)


def apply_options(cfg, args, options: Sequence[ConfigOption]):
    """``cfg`` with every option given on the command line set, all at once
    (``dataclasses.replace`` per nested configuration, so each is validated once, with every
    change made)."""
    changes: dict = {}
    for opt in options:
        value = getattr(args, opt.dest, None)
        if value is None:
            continue
        if opt.on_off:
            value = value == "on"
        elif opt.nargs:
            value = tuple(value)
        *outer, last = opt.path.split(".")
        level = changes
        for part in outer:
            level = level.setdefault(part, {})
        level[last] = value
    return _replace_nested(cfg, changes)


def _field_type(config_type: type, path: str):
    import typing

    cls = config_type
    parts = path.split(".")
    for k, part in enumerate(parts):
        hints = typing.get_type_hints(cls)
        if part not in hints:
            raise AttributeError(f"{config_type.__name__} has no field {path!r}")
        hint = hints[part]
        if k < len(parts) - 1:
            cls = hint
    origin = typing.get_origin(hint)
    if hint in (int, float, str):
        return hint
    if origin is tuple or hint is tuple:
        args = typing.get_args(hint)
        return args[0] if args and args[0] in (int, float, str) else int
    return str


def _replace_nested(obj, changes: dict):
    if not changes:
        return obj
    return dataclasses.replace(obj, **{
        k: _replace_nested(getattr(obj, k), v) if isinstance(v, dict) else v
        for k, v in changes.items()})


# ------------------------------------------------------------------ the shared fit options
def add_fit_arguments(parser: argparse.ArgumentParser, spec: MethodSpec) -> None:
    """The options every ``fit`` has, then the method's own."""
    parser.add_argument(f"--{spec.data_option}", dest="data", metavar="DIR",
                        help=f"{spec.data_help} (required unless --resume)")
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--config", default="small", choices=["small", "paper"])
    parser.add_argument("--iters", type=int, default=None, help="total iterations")
    parser.add_argument("--batch", type=int, default=None, help="samples per step")
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads for PyTorch and Dr.Jit (default: all cores; 1 is "
                             "much faster when other jobs share the cores)")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="stop (with a checkpoint) after this long")
    parser.add_argument("--lr-schedule", choices=["steps", "time"], default="steps",
                        help="the learning-rate decay runs over the steps to --iters (default) "
                             "or over --max-minutes of fitting (ending within the time budget "
                             "on any machine)")
    parser.add_argument("--checkpoint-every", type=int, default=250)
    parser.add_argument("--keep-checkpoints", type=int, default=3,
                        help="how many of the newest checkpoints to keep")
    parser.add_argument("--log-every", type=int, default=25)
    parser.add_argument("--image-every", type=int, default=1000)
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument("--quiet", action="store_true")
    spec.add_arguments(parser)


def trainer_config(spec: MethodSpec, cfg, args):
    """The validated :class:`~pica_mi.train.TrainerConfig` of a fit (before any file is
    written, so that a bad flag leaves the run folder as it was)."""
    from pica_mi.train import TrainerConfig

    options = spec.trainer_options(cfg)
    return TrainerConfig(iters=args.iters if args.iters is not None else options["iters"],
                         lr=args.lr if args.lr is not None else options["lr"],
                         seed=args.seed, log_every=args.log_every,
                         checkpoint_every=args.checkpoint_every,
                         keep_checkpoints=args.keep_checkpoints,
                         image_every=args.image_every, max_minutes=args.max_minutes,
                         progress=not args.quiet, lr_final=options.get("lr_final", 1.0),
                         lr_schedule=args.lr_schedule, param_groups=options.get("param_groups"))


# ------------------------------------------------------------------ the one evaluation loop
def evaluate(spec: MethodSpec, method, split: str, args=None, max_images: int | None = None,
             grid_path=None, progress: bool = True, lpips: str | None = "alex"
             ) -> tuple[dict, list]:
    """Metrics of ``split`` (:class:`~pica_mi.metrics.MetricsAccumulator`: MSE on 0-255 images
    over each item's ``metric_mask``, PSNR, SSIM, LPIPS and the item's ``extra`` values) and
    the per-image list; an image grid of four evenly spaced items when ``grid_path`` is
    given."""
    from tqdm.auto import tqdm

    from pica_mi.metrics import MetricsAccumulator, evenly_spaced, image_grid

    if split not in spec.splits:
        raise ValueError(f"unknown split '{split}'; choose one of {', '.join(spec.splits)}")
    items = spec.eval_items(method, split, args)
    if not items:
        raise ValueError(f"split {split} has no images in this run")
    items = evenly_spaced(items, max_images)
    acc = MetricsAccumulator(lpips=lpips)
    rows, labels, masks = [], [], []
    pick = {int(k * len(items) / 4) for k in range(4)}
    for k, item in enumerate(tqdm(items, desc=f"eval {split}", disable=not progress)):
        p = spec.predict(method, item)
        acc.add(p["name"], p["rgb"], p["gt"], p.get("metric_mask"), **p.get("fields", {}),
                **p.get("extra", {}))
        if k in pick:
            rows.append((p["gt"], p["rgb"]))
            masks.append(p.get("metric_mask"))
            labels.append(p["grid_label"])
    if grid_path is not None:
        title = spec.grid_title(method, split, args) if spec.grid_title else \
            f"{spec.name}, {split}"
        image_grid(rows, grid_path, labels=labels,
                   masks=masks if any(m is not None for m in masks) else None, title=title)
    summary = acc.summary()
    return summary, acc.per_image()


def check_positive(name: str, value, minimum: int = 1) -> None:
    """ValueError ``--name must be >= minimum, got value`` (None passes)."""
    if value is not None and value < minimum:
        raise ValueError(f"--{name} must be >= {minimum}, got {value}")


__all__ = ["MethodSpec", "ConfigOption", "register", "unregister", "methods", "get",
           "spec_of_run", "find_run_spec", "config_options", "apply_options",
           "add_fit_arguments", "trainer_config", "evaluate", "check_positive",
           "ENTRY_POINT_GROUP"]
