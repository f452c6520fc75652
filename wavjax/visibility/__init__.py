"""Visibility: the fraction of an emitter visible from receiver points.

Backends share two functions (see ``ray``):
``area_fraction(points, emitters, occluders, samples=16)`` and
``point_fraction(points, light, occluders)``. ``culling`` decides which
occluders can lie between two patches, so most pairs need no query at all.
``backends`` is the one registry the config and the solver read (``ray``, ``gl``,
``exact``, ``none`` and whatever else calls ``register``); ``exact`` computes the
visible part of a polygonal emitter exactly (backprojection and Lambert's formula).
"""

from .backends import VisibilityBackend, get_backend, names, register

__all__ = ["VisibilityBackend", "get_backend", "names", "register"]
