"""Scene rules beyond single values and lengths: what validates but cannot run as meant.

Called from :class:`mfsim.config.schema.Scene` after its own consistency rules, so every entry
point (``mfsim run``, ``mfsim validate``, the Python API) refuses the same scenes. Each rule
raises ``ValueError`` whose message starts with the key path to fix.
"""

from __future__ import annotations

import itertools
import math


def _corners(lo, hi):
    return itertools.product(*zip(lo, hi))


def _inside_obstacle(obs, lo, hi, center=None, radius=None) -> bool:
    """Whether the box [lo, hi] (or the ball centre/radius, when given) lies entirely inside
    the solid of ``obs`` (an :class:`~mfsim.config.schema.Obstacle`). A mesh's solid is not
    known before its file is read: never."""
    if obs.shape == "mesh":
        return False
    if obs.shape == "box":
        return all(a >= b for a, b in zip(lo, obs.min)) and all(
            a <= b for a, b in zip(hi, obs.max)
        )
    if obs.shape == "sphere":
        if center is not None:
            return math.dist(center, obs.center) + radius <= obs.radius
        return all(math.dist(c, obs.center) <= obs.radius for c in _corners(lo, hi))
    norm = math.sqrt(sum(c * c for c in obs.normal))
    n = [c / norm for c in obs.normal]

    def side(x):  # signed distance from the plane, positive on the fluid side

        return sum((a - b) * c for a, b, c in zip(x, obs.point, n))

    if center is not None:
        return side(center) + radius <= 0.0
    return all(side(c) <= 0.0 for c in _corners(lo, hi))


def check_scene(scene) -> None:
    """Refuse (ValueError naming the key) a valid-looking scene that cannot run as meant."""
    sim, d = scene.simulation, scene.simulation.dimensions
    if sim.steps == 0:
        raise ValueError(
            "simulation.steps: 0 steps would store only the initial frame; give at least 1"
        )
    if sim.end_time is not None and sim.n_steps == 0:
        raise ValueError(
            f"simulation.end_time: {sim.end_time:g} is less than one step "
            f"(dt = {sim.dt:g}); give at least {sim.dt:g}"
        )
    lo, hi = scene.domain.min, scene.domain.max
    ext = [b - a for a, b in zip(lo, hi)]
    a = min(range(d), key=lambda i: ext[i])
    if sim.kernel_radius > ext[a]:
        raise ValueError(
            f"simulation.kernel_radius: {sim.kernel_radius:g} is larger than the "
            f"domain ({ext[a]:g} along axis {a}); every particle would interact "
            "with every other"
        )
    path = scene.output.path
    if path.endswith(("/", "\\")) or path.rstrip("/\\").split("/")[-1] in (".", ".."):
        raise ValueError(
            f'output.path: "{path}" is a directory; give a file name such as '
            f'"{path.rstrip("/")}/out.h5"'
        )
    for k, obs in enumerate(scene.obstacles):
        if _inside_obstacle(obs, lo, hi):
            raise ValueError(
                f"obstacles[{k}]: the {obs.shape} covers the whole domain; no particle could move"
            )
    for b, blk in enumerate(scene.blocks):
        if blk.shape == "box":
            bl, bh, c, r = blk.min, blk.max, None, None
        else:
            c, r = blk.center, blk.radius
            bl, bh = [x - r for x in c], [x + r for x in c]
        for k, obs in enumerate(scene.obstacles):
            if _inside_obstacle(obs, bl, bh, c, r):
                raise ValueError(
                    f"blocks[{b}]: lies entirely inside obstacles[{k}] (a "
                    f"{obs.shape}); its particles would all be pushed out of it "
                    "at the first step"
                )
