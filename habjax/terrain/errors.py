"""The terrain input's error (jax-free, so that ``habjax terrain --help`` stays light)."""

from __future__ import annotations

from habjax.inputs import InputError

__all__ = ["TerrainError"]


class TerrainError(InputError):
    """A terrain file, directory or request that cannot be used; the message names it.
    An :class:`~habjax.inputs.InputError` of the ``terrain`` input (or ``field``:
    ``terrain_fallback``), so the CLI names ``--terrain`` and exits 2."""

    def __init__(self, problem: str, field: str = "terrain"):
        label = field.replace("_", " ")
        super().__init__(field, None, "a DEM file or directory", problem, label=label)
