"""The generative head prior (HFA-GP's 3D-aware generator, trained here on pica-mi's own
corpus): the :class:`~pica_mi.prior.generator.Generator` interface, its registry, and the
tri-plane, refined tri-plane and global-code generators (:mod:`pica_mi.prior.generator`); the
synthesis network (:mod:`pica_mi.prior.networks`)."""
from __future__ import annotations

from pica_mi.prior.generator import (GENERATORS, GlobalCodeGenerator, GlobalCodeGeneratorConfig,
                                     Generator, RefinedTriplaneGenerator,
                                     RefinedTriplaneGeneratorConfig, TriplaneGenerator,
                                     TriplaneGeneratorConfig, generator_class,
                                     register_generator)

__all__ = ["Generator", "GENERATORS", "register_generator", "generator_class",
           "TriplaneGenerator", "TriplaneGeneratorConfig", "RefinedTriplaneGenerator",
           "RefinedTriplaneGeneratorConfig", "GlobalCodeGenerator",
           "GlobalCodeGeneratorConfig"]
