r"""The reference for a sheet (:mod:`gnnmpc_lite.sim.sheet_family`): the centre disc along a path in the sheet's plane.

The sheet's tracked node is its centre disc (node ``M - 1``). Its reference lies in the horizontal plane of the
sheet, around its rest position, with no lift (the links are linear and isotropic and the pulls act in the plane,
so the centre moves in the plane), and its size :math:`R` is :data:`~gnnmpc_lite.control.member.RADIUS_FRACTION`
of the sheet's reach (:func:`~gnnmpc_lite.sim.sheet_family.sheet_reach`). The controller is the local trunk family's
(:func:`~gnnmpc_lite.control.member.member_controller`: its tuning is scaled to :math:`R` and boxes node ``M - 1``),
which is right for any plant whose tracked node is the last.
"""

from __future__ import annotations

import numpy as np

from .member import RADIUS_FRACTION
from .tracking import make_reference

__all__ = ["sheet_radius", "sheet_reference"]


def sheet_radius(plant, fraction: float = RADIUS_FRACTION) -> float:
    """The reference's size (m) on the sheet ``plant``: ``fraction`` of its reach (its ``sheet_shape`` and
    ``family_params``, :func:`~gnnmpc_lite.sim.sheet_family.sheet_reach`)."""
    from ..sim.sheet_family import sheet_reach

    if not (np.isfinite(fraction) and 0 < fraction <= 1):
        raise ValueError(f"the radius fraction of the reach must be in (0, 1], got {fraction}")
    return fraction * sheet_reach(*plant.sheet_shape, plant.family_params)


def sheet_reference(shape: str, plant, radius: float, period: float, seconds: float):
    """The ``shape`` (``"circle"``, ``"figure8"`` or ``"step"``,
    :func:`~gnnmpc_lite.control.tracking.make_reference`) of size ``radius`` (m) around the rest position of the
    sheet's centre, in the sheet's plane (the base frame above the centre)."""
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"`radius` must be a finite number of metres > 0, got {radius}")
    return make_reference(shape, 1e3 * radius, period, seconds, plant.rest_state(), plant.dt, arc=False,
                          base=plant.base_position, orientation=plant.base_orientation)
