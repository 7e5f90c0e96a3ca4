"""``mfsim extract`` output stays bit-identical to the serial implementation it replaced.

Fixed, exactly reproducible frames (lattices with integer-hash jitter, piecewise-linear
layers: no random generator, no transcendental function, so every platform builds the same
particles) go through the command line (``--threshold`` given, so no automatic rule enters),
in 2D and 3D, three fluids and empty space, with and without ``--smooth``. The OBJ vertex and
face lines and the VTU arrays (points, connectivity, cell types, ``kind``, ``label_a``,
``label_b``, read back through meshio) are hashed file by file. ``REFERENCE`` holds the digests
of the serial code (density and labels in parallel, everything else on one thread, the
writers through ``np.unique`` and meshio) at commit 5b4a5aa, printed by

    NUMBA_NUM_THREADS=1 python tests/test_extract_identical.py

on that commit. The same run must give the same digests on one thread and on all threads.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import meshio
import numba
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.io.hdf5 import FrameWriter

#: digest of every file's mesh content, per case (see the module docstring)
REFERENCE = {
    "2d": {
        "0000_heavy-air.obj": "32e96e9c6c4b81450abb76c62c0011cc0bbb510f67b69a8b07761e595e4b03f0",
        "0000_heavy-air.vtu": "af2ce0266ec6cd6bf8f23de3ad997ae8f4eb293518aca15993ed7fe396a9c55e",
        "0000_heavy-light.obj": "fc34c864e3c848af08230b67f89b3a7af5bde12e130c800c36f2b6f735202979",
        "0000_heavy-light.vtu": "ceb8f54198fa45cf9cc42460917ae3e9906582dab8c3511d60980486a55cce89",
        "0000_heavy-mid.obj": "0194b252af65b4d8ea3456971c2468eed76f42bbb5fe5d9a4c9e08cb5dcea6be",
        "0000_heavy-mid.vtu": "460607455bea0f740661bd7461d1ed01a487c0830f512e6973772718a5a89971",
        "0000_light-air.obj": "c7a70513eb884410195f6f77a1da1f4437e7f4257499b7e7a61a64494f58ab60",
        "0000_light-air.vtu": "4e918cab61ee02b664e1389dc50db1c4de578eaf04e631e789141a9e8a3ddd8c",
        "0000_mid-air.obj": "37b9145330edbea8b97384a0607e6f9129c9d29dafc62113eca4fd0799a6f9fb",
        "0000_mid-air.vtu": "3d6f32306be2b115dc262a5fdc23d26094603d4d6df00664101c66f77f32e5c2",
        "0000_mid-light.obj": "8bffccecd1ea01ef0347948463b7a59b503adec26ac821307be9628365d60ae9",
        "0000_mid-light.vtu": "d05a9f41df29832fe807f51d18da5688cf82af45cd00a7ce12db562e08d0b0db",
    },
    "2d-smooth": {
        "0000_heavy-air.obj": "62aaad685d89659a02b2339035ba30726e6d4097bf245604a0dde32da3879c38",
        "0000_heavy-air.vtu": "1f7494c73b4ae93d80f3d0653076d9c497f80f161ea0bb8bcd10f4ed83c78436",
        "0000_heavy-light.obj": "411b5da8abb596745b040f3ffc93c140bccaa3665346760b803555a595ddcdeb",
        "0000_heavy-light.vtu": "3a534e892e9048c4ade8be38b039b46b1f4c6992306e9e1a048b109f347af97a",
        "0000_heavy-mid.obj": "348996c88b70b62166b884c23ed09528d9e191f6f8a0bb148e5856031dacad19",
        "0000_heavy-mid.vtu": "2f18f24800c41f91ba134ffae3840f01bbb3939db3891a17e9699918c368f009",
        "0000_light-air.obj": "0be317badab60f4bea653ce073718eb444698a7c4856d4da47448f50a272246f",
        "0000_light-air.vtu": "c38190ecd952c37c111b7521286353d14001e5aefe7ccc160af9044d51a99a83",
        "0000_mid-air.obj": "b8ad4e7d8bf358667cc7aef4c2a868db59f57c1a46549cce30c0ad0617ea81ab",
        "0000_mid-air.vtu": "bb0698533e1acd1aa93b6541567401a2c470871333a7ead2fb7db170adba916f",
        "0000_mid-light.obj": "39231d508c535903221ec66c3d34740a55a492ea77a8a9a5181f6bfe10e38608",
        "0000_mid-light.vtu": "2546a45750a7ee2ea1dba769769f83f84d259a4c3542af0d2e25876171ef5578",
    },
    "3d": {
        "0000_heavy-air.obj": "dc3e2bc285d9e7c64958b7d2c8278ac11ab6c7828749090ea64e77a0919242c1",
        "0000_heavy-air.vtu": "a5f609bb64a205f5ed62596f1f2b44fb84ae6a67e76e949270dbcb9860f6181c",
        "0000_heavy-light.obj": "3ae18cb86f10729586f00d24c3803770c801efc52fa4e4f8f9510b9060389197",
        "0000_heavy-light.vtu": "e3441dbf92182689245cfce68a3ad0f526db2855da428f9405320283d3f0ea66",
        "0000_heavy-mid.obj": "a8244749639a34ba154f34196df1286c5936c572b400abf04f27fc8852fecab7",
        "0000_heavy-mid.vtu": "ba8eeed2b229c9d83c24045a5bae1b993940d868433203cf5c8c0bf3e89993d3",
        "0000_light-air.obj": "f203e5f1bf901f5677bf66edcf42f77c6350f212ed0bf828e838254e1151f156",
        "0000_light-air.vtu": "3e7e5c073f22bcf50c38edfe8c0e737175354eccdfff7e6428d65511e0bfbf33",
        "0000_mid-air.obj": "3a37b88e5bb88ab2b4fbdccbc76bebb4db98cd7e0b3c3e704c800e022aaaa437",
        "0000_mid-air.vtu": "b20a555b042226cae74dc344aed493a19ca881de90b70a707d501f15e22e175a",
        "0000_mid-light.obj": "e01c5a1994873e7a36334135f3d52f578bed4672b9c058bb72a5e351b179679f",
        "0000_mid-light.vtu": "af16335b733d5825dc0747efbe8841a91de0b64ce778878979c6ba792f8ac30e",
    },
    "3d-smooth": {
        "0000_heavy-air.obj": "9a7b39abb4b37aa8311dea8cbe7d110ecd27ddcd9338290fddf20effbdadff6c",
        "0000_heavy-air.vtu": "1f19cf9437169718acd1580da2d0cc1205bf10e84ca4dc13465b3f63374e54e6",
        "0000_heavy-light.obj": "324d7505a2b6efefa1c46a5a188abf004b2e25c0e947a8d0691810b5341e1dee",
        "0000_heavy-light.vtu": "5b2c0aeffedf2842f6e97d3631ede298ed083e9c6d2c096e3258d588f5f5153d",
        "0000_heavy-mid.obj": "7a8145da05c8da6d6622ed9ede8a94c4d90a1c5bf627fc1f8f514b02aa36bedd",
        "0000_heavy-mid.vtu": "1a47413c685bd3291b1ef8dd7a134dfd342c7e27c57d051bf69050c25400e0dd",
        "0000_light-air.obj": "b56612e6ede021a1693d36593e8a4b33d0a33f3932ab2533acc06361e5d06032",
        "0000_light-air.vtu": "1b7b95e615873dca61b79f333b5e7519799736d11dee45956f72e20315680bdb",
        "0000_mid-air.obj": "5288ea131df241c677d93998c5704c99439bf746427822eea746c0bec88575dc",
        "0000_mid-air.vtu": "017e363996ea5120bc21b55703fcca84507c45a32277e0c3fef82c9c3d9f205b",
        "0000_mid-light.obj": "d063d278f689b9799410d8b28f47cda2fce27b45d19558f6fb93629984a7f456",
        "0000_mid-light.vtu": "44259b35e22c77ccc49dd5e0e06e6760715f9d9dee4f8c88976b43e11daffc84",
    },
}

CASES = {
    "3d": (3, ["--smooth", "0"]),
    "3d-smooth": (3, ["--smooth", "2"]),
    "2d": (2, ["--smooth", "0"]),
    "2d-smooth": (2, ["--smooth", "2"]),
}


def _jitter(idx: np.ndarray, salt: int) -> np.ndarray:
    """Exact pseudo-random offsets in [-0.5, 0.5) from an integer hash of the particle index."""
    k = (idx.astype(np.int64) * 2654435761 + salt * 40503) % 4294967296
    return ((k >> 8) % 1000).astype(np.float64) / 1000.0 - 0.5


def fixed_frame(dims: int):
    """Positions (n, dims) and 0-based labels (n,): three layers (heavy, mid, light) with
    tilted, kinked interfaces and a tilted free surface, a drop of light fluid in the heavy
    layer, a bubble of heavy fluid in the mid layer, a drop above the surface and two
    touching caps (heavy, mid) astride the surface; box [0, 4]^dims, particle spacing 0.5,
    kernel radius 1."""
    ax = np.arange(0.25, 4.0, 0.5)
    x = np.stack(np.meshgrid(*([ax] * dims), indexing="ij"), axis=-1).reshape(-1, dims)
    idx = np.arange(x.shape[0])
    for c in range(dims):
        x[:, c] += 0.1 * _jitter(idx, c + 1)
    u = x[:, 0] if dims == 2 else 0.6 * x[:, 0] + 0.4 * x[:, 1]
    up = x[:, -1]
    z1 = 1.1 + 0.15 * np.abs(u - 2.0)  # heavy | mid, a kink in the middle
    z2 = 2.0 + 0.1 * u  # mid | light, tilted
    top = 3.0 - 0.08 * u  # free surface
    lab = np.where(up < z1, 0, np.where(up < z2, 1, 2))
    centre = np.full(dims, 2.0)
    drop = centre.copy()
    drop[-1] = 0.7
    lab[np.sum((x - drop) ** 2, axis=1) < 0.5**2] = 2
    bubble = centre.copy()
    bubble[0] = 1.2
    bubble[-1] = 1.6
    lab[np.sum((x - bubble) ** 2, axis=1) < 0.55**2] = 0
    above = centre.copy()
    above[-1] = 3.6
    flying = np.sum((x - above) ** 2, axis=1) < 0.4**2
    lab[flying] = 1
    keep = (up < top) | flying
    for fluid, side in ((0, 1.55), (1, 2.45)):  # two touching caps astride the free surface:
        cap = centre.copy()  # heavy, mid, light and empty meet there
        cap[0] = side
        cap[-1] = 2.85
        inside = np.sum((x - cap) ** 2, axis=1) < 0.5**2
        lab[inside] = fluid
        keep |= inside
    return x[keep], lab[keep].astype(np.uint8)


def write_fixed_run(path: Path, dims: int) -> None:
    pos, lab = fixed_frame(dims)
    names = ["heavy", "mid", "light"]
    fluids = dict(
        names=names,
        rest_density=[3.0, 2.0, 1.0],
        tension=[1.0] * 3,
        viscosity=[0.1] * 3,
        quadratic_viscosity=[0.0] * 3,
        colors=[[0, 0, 1], [1, 1, 0], [1, 0, 0]],
    )
    meta = dict(
        dimensions=dims,
        kernel_radius=1.0,
        domain_min=np.zeros(dims),
        domain_max=np.full(dims, 4.0),
        scene_json="{}",
    )
    with FrameWriter.create(
        path, meta, fluids, n_particles=pos.shape[0], dimensions=dims, frames=1
    ) as w:
        w.write_frame(0, 0.0, pos, None, lab)
        w.publish()


def mesh_digest(path: Path) -> str:
    """sha256 of a file's mesh content: OBJ 'v'/'f'/'l' lines as text; VTU arrays."""
    h = hashlib.sha256()
    if path.suffix == ".obj":
        for line in path.read_bytes().splitlines():
            if line[:2] in (b"v ", b"f ", b"l "):
                h.update(line + b"\n")
        return h.hexdigest()
    m = meshio.read(path)
    h.update(np.ascontiguousarray(m.points, np.float32).tobytes())
    for block in m.cells:
        h.update(block.type.encode())
        h.update(np.ascontiguousarray(block.data, np.int64).tobytes())
    h.update(np.ascontiguousarray(m.point_data["kind"], np.int32).tobytes())
    for name in ("label_a", "label_b"):
        h.update(np.ascontiguousarray(np.concatenate(m.cell_data[name]), np.int32).tobytes())
    return h.hexdigest()


def extract_digests(run: Path, out: Path, args: list[str]) -> dict[str, str]:
    r = CliRunner().invoke(
        main,
        [
            "extract",
            str(run),
            "-o",
            str(out),
            "--spacing",
            "0.25",
            "--threshold",
            "0.9",
            "--format",
            "obj,vtu",
            "--check",
            "-q",
            *args,
        ],
        catch_exceptions=False,
    )
    assert r.exit_code == 0, r.output
    return {p.name: mesh_digest(p) for p in sorted(out.iterdir()) if p.suffix in (".obj", ".vtu")}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("fixed")
    out = {}
    for dims in (2, 3):
        out[dims] = base / f"fixed{dims}d.h5"
        write_fixed_run(out[dims], dims)
    return out


def test_fixed_frame_exercises_every_point_kind(runs, tmp_path):
    """The 3D frame has junction curves and four-label points, so the digests cover them."""
    extract_digests(runs[3], tmp_path, ["--smooth", "0"])
    kinds = np.concatenate([meshio.read(p).point_data["kind"] for p in tmp_path.glob("*.vtu")])
    assert {2, 3, 4} <= set(kinds.tolist())
    assert len(list(tmp_path.glob("*.obj"))) >= 6  # 3 fluid-fluid and 3 free-surface meshes


@pytest.mark.parametrize("case", sorted(CASES))
def test_output_identical_to_serial_reference(runs, tmp_path, case):
    dims, args = CASES[case]
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = extract_digests(runs[dims], tmp_path / "one", args)
    finally:
        numba.set_num_threads(threads)
    many = extract_digests(runs[dims], tmp_path / "many", args)
    assert one == many, f"{threads} threads differ from one thread"
    assert one == REFERENCE[case]


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("REFERENCE = {")
        for case in sorted(CASES):
            dims, args = CASES[case]
            run = tmp / f"fixed{dims}d.h5"
            if not run.exists():
                write_fixed_run(run, dims)
            d = extract_digests(run, tmp / case, args)
            print(f"    {case!r}: {{")
            for name, digest in d.items():
                print(f"        {name!r}: {digest!r},")
            print("    },")
        print("}")
        sys.stdout.flush()
