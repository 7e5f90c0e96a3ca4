#!/usr/bin/env python
"""Write the shipped obstacle mesh, configs/meshes/torus.obj: a torus lying flat (y up), tube
radius 1 at 2.5 from its axis, 20 x 10 quads as 400 triangles, centred at the origin (a scene
places it with ``translate``).

    python scripts/make_meshes.py            # rewrites configs/meshes/torus.obj
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mfsim.scene.shapes import torus_mesh, write_obj

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "configs" / "meshes" / "torus.obj")
    args = ap.parse_args(argv)
    verts, tris = torus_mesh([0.0, 0.0, 0.0], 2.5, 1.0, n_major=20, n_minor=10)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_obj(
        args.output,
        verts,
        tris,
        "torus: major radius 2.5, minor radius 1, 20 x 10 segments (scripts/make_meshes.py)",
    )
    print(f"wrote {args.output}: {len(verts)} vertices, {len(tris)} triangles")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
