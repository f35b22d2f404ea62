"""Collision models: a short-range repulsion that keeps particles from clustering
(equations.md section 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import operators
from ..neighbors import NeighborList
from ..registry import SPACING_UNIT, Component, Registry, option

COLLISION_MODELS: Registry[CollisionModel] = Registry("collision model", "numerics.collision")


class CollisionModel(Component):
    """A collision model: :meth:`apply` changes the velocities of colliding pairs."""

    def radius(self) -> float:
        """Reach of the model (m)."""
        raise NotImplementedError

    def apply(self, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
              nlist: NeighborList, dt: float) -> int:
        """Update ``velocity`` (and ``position``) of colliding pairs in place; return the
        number of collisions."""
        raise NotImplementedError


@COLLISION_MODELS.register
@dataclass(frozen=True)
class MPSBasicCollision(CollisionModel):
    """MPS-Basic's collision model (section 3): for each fluid particle i and fluid or wall
    neighbour j closer than the collision distance and approaching, u_i -= (1 + e)/2
    [(u_i - u_j).e_ij] e_ij, and r_i moves by that change times dt. Every pair sees the
    velocities from before the model, so the result does not depend on particle order."""

    name = "mps-basic"
    description = "inelastic collision of approaching pairs closer than collision_distance"
    citation = "MPS-Basic (github.com/MPS-Basic/MPS-Basic), mps.c; equations.md section 3"
    distance: float = option("collision_distance", 0.5, "collision distance", SPACING_UNIT,
                             gt=0, lt=1)
    restitution: float = option("restitution", 0.2, "collision restitution coefficient", "-",
                                ge=0, le=1)

    def radius(self) -> float:
        return self.distance

    def apply(self, position: np.ndarray, velocity: np.ndarray, kind: np.ndarray,
              nlist: NeighborList, dt: float) -> int:
        return int(operators.collision(position, velocity, kind, *nlist.pairs(self.distance),
                                       self.distance, self.restitution, dt))
