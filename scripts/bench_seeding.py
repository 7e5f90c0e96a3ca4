"""Seconds to read, check and seed scenes of many blocks (2D tiles that touch their neighbours).

    python scripts/bench_seeding.py --blocks 500,1000,10000,160000

For each count it writes a TOML scene of that many blocks (into --folder, default a new
temporary folder), then times, in this process: reading and validating it (``load_scene``),
``mfsim validate``'s checks before seeding (``preflight`` without a lock), the seeding hints, and
the seeding itself (``seed_blocks``). Prints a table (CPU seconds of this process, and wall).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def scene_text(n_blocks: int) -> str:
    side = int(n_blocks**0.5 + 0.999)
    head = f"""[simulation]
dimensions = 2
dt = 0.1
steps = 10
kernel_radius = 0.5

[domain]
min = [0.0, 0.0]
max = [{side + 1.0}, {side + 1.0}]

[[fluids]]
name = "water"

[[fluids]]
name = "oil"
rest_density = 5.0

[output]
path = "out.h5"
"""
    blocks = []
    for b in range(n_blocks):
        i, j = b % side, b // side
        blocks.append(f"""
[[blocks]]
fluid = "{"water" if (i + j) % 2 else "oil"}"
min = [{i + 0.25}, {j + 0.25}]
max = [{i + 1.25}, {j + 1.25}]
spacing = 0.25
""")
    return head + "".join(blocks)


def timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--blocks",
        default="500,1000,10000,160000",
        help="comma list of block counts [default: %(default)s]",
    )
    ap.add_argument(
        "--folder", default=None, help="where the scene files go [default: a new temporary folder]"
    )
    args = ap.parse_args()

    from mfsim.config import load_scene
    from mfsim.driver import preflight
    from mfsim.driver.hints import seeding_hints
    from mfsim.scene.seeding import seed_blocks

    folder = Path(args.folder or tempfile.mkdtemp(prefix="mfsim-seeding-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(
        "| blocks | file MB | particles | load s | checks s | hints s | seeding s | "
        "total s (wall) |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in (int(x) for x in args.blocks.split(",")):
        path = folder / f"blocks_{n}.toml"
        path.write_text(scene_text(n))
        sc, t_load, w1 = timed(lambda: load_scene(path))
        _, t_pre, w2 = timed(
            lambda: preflight(sc, folder / f"b{n}.h5", scene_path=str(path), lock=False)
        )
        _, t_hint, w3 = timed(lambda: seeding_hints(sc))
        (pos, _, _), t_seed, w4 = timed(lambda: seed_blocks(sc))
        print(
            f"| {n} | {path.stat().st_size / 1e6:.1f} | {len(pos)} | {t_load:.2f} | "
            f"{t_pre:.2f} | {t_hint:.3f} | {t_seed:.2f} | "
            f"{t_load + t_pre + t_hint + t_seed:.2f} ({w1 + w2 + w3 + w4:.2f}) |"
        )


if __name__ == "__main__":
    main()
