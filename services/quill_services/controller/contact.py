"""Pen-paper contact law in the paper frame (no physics engine).

Normal: with penetration δ = −z > 0 (tip below the sheet), f_n = max(k·δ − d·ż, 0), a stiff
spring-damper that can push but never pull. Tangential: regularized Coulomb friction
f_t = −μ·f_n · v_t / sqrt(|v_t|² + v_ε²), which is viscous below v_ε and Coulomb above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ContactParams:
    """Sheet on a table: ~0.1 mm of penetration at 2 N; ballpoint-on-paper friction."""

    stiffness: float = 2.0e4  # N/m
    damping: float = 60.0  # N·s/m
    friction: float = 0.15  # μ
    v_eps: float = 3.0e-3  # m/s, friction regularization


def contact_force(
    z: float, vx: float, vy: float, vz: float, p: ContactParams
) -> tuple[float, float, float]:
    """(f_x, f_y, f_n) on the pen tip in paper axes, for tip height z m and velocity m/s."""
    if z >= 0.0:
        return 0.0, 0.0, 0.0
    fn = p.stiffness * (-z) - p.damping * vz
    if fn <= 0.0:
        return 0.0, 0.0, 0.0
    scale = -p.friction * fn / math.sqrt(vx * vx + vy * vy + p.v_eps * p.v_eps)
    return scale * vx, scale * vy, fn
