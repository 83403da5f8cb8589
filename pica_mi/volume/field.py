"""The field interface: what the volume integrator (``pica_volume``) evaluates at a point.

A field maps points X of the volume ([-1, 1]^3, see :class:`pica_mi.volume.config.VolumeConfig`)
and unit view directions d (volume frame) to a density sigma >= 0 (per unit of volume
length) and a linear RGB colour c. It owns its conditioning (pixel-aligned feature maps and
cameras, a global code, a triplane, ...) and its weights, exposes the differentiable ones to
``mi.traverse`` through :meth:`Field.traverse`, and never launches kernels inside
:meth:`Field.eval` (the integrator calls it inside symbolic loops).

The integrator does ray marching, compositing, backgrounds and the adjoint. Its backward
pass replays the march front to back and needs, per sample, the gradient of the loss with
respect to that sample's sigma and c; it hands them to the field in one of two ways:

- **generic** (every field): ``eval`` is differentiable with Dr.Jit's AD, and the integrator
  calls ``dr.backward_from(dL/dsigma * sigma + dL/dc . c)`` on each sample's evaluation inside
  the loop; Dr.Jit's AD accumulates the parameter gradients.
- **fused** (optional, :meth:`Field.adjoint` returns a :class:`FieldAdjoint`): the field
  evaluates a sample keeping its intermediates in registers, and back-propagates it by hand,
  adding its weight gradients to per-lane accumulators that the loop carries; the
  accumulators are reduced once after the loop. Gradients of spatially varying conditioning
  (feature maps, triplanes) are scattered directly.

Both paths must give the same gradients; tests compare them.

A **field kind** (:class:`FieldKind`) is registered next to its class with
:func:`register_field_kind` and looked up by name with :func:`field_kind`: its configuration
type, the torch module holding its trainable weights, the Dr.Jit field, and the function that
turns weights and conditioning into the renderer's inputs.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass


class Field(ABC):
    """A radiance field evaluated by the volume integrator."""

    def traverse(self, callback) -> None:
        """Expose parameters like a Mitsuba object (``callback.put(name, value, flags)``);
        the integrator prefixes them with ``field.``."""

    def parameters_changed(self, keys) -> None:
        """Called after ``SceneParameters.update()`` touched this field's parameters."""

    @abstractmethod
    def eval(self, x, d, active=True):
        """Density and colour at points ``x`` (mi.Point3f) seen along unit directions ``d``
        (mi.Vector3f), both in the volume frame. Returns ``(sigma: mi.Float, rgb:
        mi.Color3f)``, differentiable with Dr.Jit's AD w.r.t. the field's parameters."""

    def eval_primal(self, x, d, active=True):
        """Same values as :meth:`eval` without AD (the forward march). Fields with a faster
        detached evaluation override it."""
        import drjit as dr

        with dr.suspend_grad():
            return self.eval(x, d, active)

    def adjoint(self) -> FieldAdjoint | None:
        """The fused backward of this field's current state, or None for the generic path."""
        return None


class FieldAdjoint(ABC):
    """Fused per-sample backward of a field, used inside the integrator's replay loop.

    Protocol, for a wavefront of ``n`` lanes (rays)::

        acc = adj.begin(n)                       # before the loop: per-lane accumulators
        # in the loop body, per sample:
        sigma, rgb, saved = adj.eval_saved(x, d, active)
        ...                                      # the integrator computes dL/dsigma, dL/dc
        acc = adj.backward(saved, d_sigma, d_rgb, acc, active)
        adj.end(acc)                             # after the loop: reduce, accumulate grads
    """

    @abstractmethod
    def begin(self, n: int) -> list:
        """Loop state: a list of per-lane accumulators (width-n Floats)."""

    @abstractmethod
    def eval_saved(self, x, d, active):
        """``(sigma, rgb, saved)``: the same values as ``Field.eval`` plus whatever the
        backward needs (kept in registers within one loop iteration)."""

    @abstractmethod
    def backward(self, saved, d_sigma, d_rgb, acc: list, active) -> list:
        """Back-propagate one sample: scatter spatially varying gradients, add the rest to
        ``acc``; returns the new accumulators."""

    @abstractmethod
    def end(self, acc: list) -> None:
        """Reduce the accumulators over lanes and add them to the parameters' gradients."""


# ------------------------------------------------------------- the density / colour head
def output_activations(raw: list, density_activation: str, density_bias: float,
                       density_scale: float = 1.0):
    """(sigma, [r, g, b]) from the network's 4 raw outputs."""
    import drjit as dr

    rgb = [dr.rcp(1.0 + dr.exp(-r)) for r in raw[:3]]
    a = raw[3] + density_bias
    if density_activation == "relu":
        sigma = dr.maximum(a, 0.0)
    else:
        # softplus, linear above 20 like torch's; no abs/max kink, so that Dr.Jit's AD gives
        # the right derivative (1/2) at a == 0, which dead ReLUs and a zero bias produce
        sigma = dr.select(a > 20.0, a, dr.log(1.0 + dr.exp(dr.minimum(a, 20.0))))
    return sigma * density_scale if density_scale != 1.0 else sigma, rgb


def output_adjoint(raw: list, rgb: list, d_sigma, d_rgb: list, density_activation: str,
                   density_bias: float, density_scale: float = 1.0) -> list:
    """dL/d(raw outputs) from dL/dsigma and dL/drgb."""
    import drjit as dr

    if density_scale != 1.0:
        d_sigma = d_sigma * density_scale
    delta = [g * c * (1.0 - c) for g, c in zip(d_rgb, rgb)]
    a = raw[3] + density_bias
    if density_activation == "relu":
        delta.append(dr.select(a > 0.0, d_sigma, 0.0))
    else:
        delta.append(d_sigma * dr.rcp(1.0 + dr.exp(-a)))
    return delta


# ------------------------------------------------------------------------- field kinds
@dataclass(frozen=True)
class FieldKind:
    """A kind of field the volume renderer can march.

    ``params(cfg)``: torch module with the trainable weights (``flat_weights()`` gives the
    ``weights`` input); ``field(cfg)``: the Dr.Jit :class:`Field` of one renderer slot;
    ``inputs(params, ...)``: ``(differentiable torch inputs, constant numpy inputs)`` for
    :meth:`~pica_mi.volume.renderer.VolumeRenderer.render` (its arguments are the kind's
    conditioning, documented on the function)."""

    name: str
    config: type
    params: Callable
    field: Callable
    inputs: Callable
    description: str = ""


FIELD_KINDS: dict[str, FieldKind] = {}


def register_field_kind(kind: FieldKind) -> FieldKind:
    """Add ``kind`` under ``kind.name`` (registering the same name twice is an error)."""
    known = FIELD_KINDS.get(kind.name)
    if known is not None and known != kind:
        raise ValueError(f"field kind {kind.name!r} is registered already")
    FIELD_KINDS[kind.name] = kind
    return kind


def field_kind(name: str) -> FieldKind:
    """The registered field kind ``name``; ValueError listing the known ones otherwise."""
    import pica_mi.volume  # noqa: F401  (registers the built-in kinds)

    try:
        return FIELD_KINDS[name]
    except KeyError:
        raise ValueError(f"unknown field kind {name!r}; registered: "
                         f"{', '.join(sorted(FIELD_KINDS))}") from None

