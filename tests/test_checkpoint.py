"""Checkpoints, resume and crash safety.

* a resumed run's frames equal an uninterrupted run's bit for bit (in-process, and after a real
  SIGKILL of a subprocess at a chosen step, and after a kill in the middle of a checkpoint);
* after the file is created, a run writes only raw bytes inside preallocated datasets (the
  property that makes a kill at any moment harmless), checked byte by byte;
* torn checkpoint slots and half-written frames are detected and skipped;
* SIGINT / SIGTERM: checkpoint, one line saying how to resume, exit 130 / 143;
* resume refuses a changed scene naming the key, is a no-op on a complete file, starts a run
  that does not exist yet; a blow-up keeps the last good checkpoint.
"""

from __future__ import annotations

import copy
import json
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from mfsim.cli import main
from mfsim.config import scene_from_dict
from mfsim.driver import RunInterrupted, resume_run, run_scene
from mfsim.driver.resume import scene_differences
from mfsim.errors import BlowUpError, InputError
from mfsim.io import open_run
from mfsim.io.checkpoint import CheckpointSlots


def _scene(base2d, order="sequential", steps=30):
    d = copy.deepcopy(base2d)
    d["simulation"].update(steps=steps, order=order, seed=5)
    d["fluids"][0]["viscosity"] = 0.3
    d["fluids"].append({"name": "oil", "rest_density": 2.0, "viscosity": 0.2})
    d["blocks"][0]["jitter"] = 0.1
    d["blocks"].append({"fluid": "oil", "min": [5.0, 1.0], "max": [7.0, 3.0]})
    d["ddr"]["interface_strength"] = 0.3
    d["output"].update(every=3, precision="float64", checkpoint_every=7)
    return d


def _open_scene(base2d, order="sequential", steps=30):
    """_scene with open sides that particles cross from step ~10 on."""
    d = _scene(base2d, order, steps)
    d["domain"]["open"] = ["x_max", "y_min"]
    for blk in d["blocks"]:
        blk["velocity"] = [0.2, -0.5]
    return d


def _frames(path):
    with open_run(path) as run:
        return [run.frame(k) for k in range(run.n_frames)], run.status


def _assert_same_frames(a, b):
    fa, sa = _frames(a)
    fb, sb = _frames(b)
    assert sa == sb == "complete"
    assert len(fa) == len(fb) > 3
    for x, y in zip(fa, fb):
        assert x.step == y.step and x.time == y.time
        assert np.array_equal(x.positions, y.positions), f"frame {x.index} positions"
        assert np.array_equal(x.velocities, y.velocities), f"frame {x.index} velocities"
        assert np.array_equal(x.labels, y.labels)
        assert np.array_equal(x.active, y.active), f"frame {x.index} active"


class _Die(Exception):
    pass


def _die_at(step):
    def hook(s):
        if s == step:
            raise _Die

    return hook


@pytest.mark.parametrize("open_sides", [False, True], ids=["closed", "open"])
@pytest.mark.parametrize("order", ["parallel", "sequential"])
def test_resume_is_bit_identical(tmp_path, base2d, order, open_sides):
    sc = scene_from_dict((_open_scene if open_sides else _scene)(base2d, order))
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    run_scene(sc, ref, progress=False)
    with pytest.raises(_Die):
        run_scene(sc, cut, progress=False, after_step=_die_at(25))
    with open_run(cut) as run:
        assert run.status == "running" and run.checkpoint_steps() == [21, 14]
        assert run.n_frames == 9  # steps 0, 3, ..., 24
        if open_sides:  # particles left before the checkpoint the run resumes from
            assert run.frame(7).n_active < run.attrs["n_particles"]
    res = resume_run(cut, progress=False)
    assert res.resumed_from == 21 and res.steps == 9
    _assert_same_frames(ref, cut)


def test_crash_safety_writes_touch_only_preallocated_data(tmp_path, base2d):
    """After the file appears, every byte a run (and a resume) changes lies inside the raw data
    of a preallocated dataset, or is the superblock's open-for-write flag: HDF5's structures
    are never rewritten, so a kill at any moment leaves them intact."""
    sc = scene_from_dict(_scene(base2d, steps=20))
    out = tmp_path / "o.h5"
    snap = {}

    def grab(s):
        if s == 1:
            snap["bytes"] = out.read_bytes()
        if s == 12:
            raise _Die

    with pytest.raises(_Die):
        run_scene(sc, out, progress=False, after_step=grab)
    resume_run(out, progress=False)
    after = out.read_bytes()
    before = snap["bytes"]
    assert len(after) == len(before)  # nothing was allocated after creation
    regions = []
    with h5py.File(out, "r") as f:

        def add(name, obj):
            if isinstance(obj, h5py.Dataset) and name != "fluids":
                off = obj.id.get_offset()
                assert off is not None, name  # allocated at creation
                regions.append((off, off + obj.id.get_storage_size()))

        f.visititems(add)
    changed = np.nonzero(np.frombuffer(before, np.uint8) != np.frombuffer(after, np.uint8))[0]
    assert changed.size > 1000
    inside = np.zeros(changed.size, bool)
    for lo, hi in regions:
        inside |= (changed >= lo) & (changed < hi)
    outside = changed[~inside]
    assert set(outside.tolist()) <= {20, 21, 22, 23}, outside[:20]  # superblock flags only


def test_torn_checkpoint_and_frame_are_skipped(tmp_path, base2d):
    sc = scene_from_dict(_scene(base2d, steps=20))
    out = tmp_path / "t.h5"
    with pytest.raises(_Die):
        run_scene(sc, out, progress=False, after_step=_die_at(15))
    with h5py.File(out, "r+") as f:
        slots = CheckpointSlots(f)
        assert slots.valid_steps() == [14, 7]
        newest = slots.slot
        f["checkpoint/data"][newest, 100] ^= 0xFF  # a torn data write: CRC mismatch
        assert CheckpointSlots(f).valid_steps() == [7]
        rec = bytes(f["checkpoint/meta"][1 - newest])
        f["checkpoint/meta"][1 - newest] = np.bytes_(rec[: len(rec) // 2])  # a torn record
        assert CheckpointSlots(f).valid_steps() == []
        f["checkpoint/meta"][1 - newest] = np.bytes_(rec)
        assert CheckpointSlots(f).latest()[0]["step"] == 7
        f["frames/step"][3] = -1  # frame 3 (step 9) half written
    with open_run(out) as run:
        assert run.n_frames == 3
    ref = tmp_path / "ref.h5"
    run_scene(sc, ref, progress=False)
    resume_run(out, progress=False)  # from step 7, rewriting frames 3..
    _assert_same_frames(ref, out)


_KILL_SCRIPT = """
import os, signal, sys
import mfsim.io.checkpoint as ck
from mfsim.config import scene_from_dict
from mfsim.driver import run_scene
import json
scene = scene_from_dict(json.loads(sys.argv[1]))
mode, when = sys.argv[3], int(sys.argv[4])
if mode == "step":
    hook = lambda s: os.kill(os.getpid(), signal.SIGKILL) if s == when else None
else:  # kill inside the checkpoint write, after its arrays, before its record
    hook, calls, real = None, [0], ck.fsync_file
    def fsync(f):
        calls[0] += 1
        if calls[0] == when:
            os.kill(os.getpid(), signal.SIGKILL)
        real(f)
    ck.fsync_file = fsync
run_scene(scene, sys.argv[2], progress=False, after_step=hook)
"""


@pytest.mark.parametrize(
    "mode,when,ck_step,open_sides",
    [("step", 19, 14, False), ("ckpt", 5, 7, False), ("step", 19, 14, True)],
    ids=[
        "sigkill-after-step-19",
        "sigkill-inside-checkpoint-of-step-14",
        "sigkill-after-step-19-open-sides",
    ],
)
def test_sigkill_subprocess_then_resume(tmp_path, base2d, mode, when, ck_step, open_sides):
    """A real SIGKILL; in the second case between the arrays and the record of the checkpoint
    of step 14 (fsync calls: 1-2 step 0, 3-4 step 7, 5 = step 14's arrays); in the third with
    open sides that particles have left through."""
    d = (_open_scene if open_sides else _scene)(base2d)
    sc = scene_from_dict(d)
    ref, out = tmp_path / "ref.h5", tmp_path / "k.h5"
    run_scene(sc, ref, progress=False)
    p = subprocess.run(
        [sys.executable, "-c", _KILL_SCRIPT, json.dumps(d), str(out), mode, str(when)],
        capture_output=True,
        text=True,
    )
    assert p.returncode == -signal.SIGKILL, p.stderr
    with h5py.File(out, "r") as f:  # plain h5py opens it
        n_ok = int(np.sum(f["frames/step"][()] >= 0))
        assert n_ok >= 5
    frames, status = _frames(out)
    ref_frames, _ = _frames(ref)
    assert status == "running"
    for a in frames:  # every completed frame is intact
        assert np.array_equal(a.positions, ref_frames[a.index].positions)
    with open_run(out) as run:
        assert run.checkpoint_steps()[0] == ck_step
    r = CliRunner().invoke(main, ["resume", str(out), "-q"])
    assert r.exit_code == 0, r.output
    _assert_same_frames(ref, out)


_SIGNAL_SCRIPT = """
import os, signal, sys
import mfsim.driver as drv
real = drv.run_scene
sig = getattr(signal, sys.argv[3])
def patched(*a, **k):
    k["after_step"] = lambda s: os.kill(os.getpid(), sig) if s == 17 else None
    return real(*a, **k)
drv.run_scene = patched
from mfsim.cli import main
sys.argv = ["mfsim", "run", sys.argv[1], "-o", sys.argv[2], "-q"]
main()
"""


@pytest.mark.parametrize("sig,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_sigint_sigterm_checkpoint_and_say_how_to_resume(tmp_path, base2d, sig, code, toml_text):
    d = _scene(base2d)
    scene = tmp_path / "s.toml"
    scene.write_text(toml_text(d))
    ref, out = tmp_path / "ref.h5", tmp_path / "i.h5"
    run_scene(scene_from_dict(d), ref, progress=False)
    p = subprocess.run(
        [sys.executable, "-c", _SIGNAL_SCRIPT, str(scene), str(out), sig],
        capture_output=True,
        text=True,
    )
    assert p.returncode == code, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert lines[0].startswith(f"interrupted by {sig} after step 17 of 30")
    assert f"resume with: mfsim resume {out}" in lines[0]
    with open_run(out) as run:
        assert run.status == f"interrupted: by {sig} after step 17"
        assert run.checkpoint_steps()[0] == 17  # written at the interruption
    r = CliRunner().invoke(main, ["run", str(scene), "-o", str(out), "--resume", "-q"])
    assert r.exit_code == 0, r.output
    _assert_same_frames(ref, out)


def test_resume_refuses_a_changed_scene_and_handles_edge_cases(tmp_path, base2d):
    d = _scene(base2d, steps=12)
    out = tmp_path / "c.h5"
    with pytest.raises(_Die):
        run_scene(scene_from_dict(d), out, progress=False, after_step=_die_at(9))
    changed = copy.deepcopy(d)
    changed["simulation"]["dt"] = 0.1
    changed["fluids"][1]["viscosity"] = 0.25
    with pytest.raises(InputError) as err:
        run_scene(scene_from_dict(changed), out, resume=True, progress=False, scene_path="s.toml")
    msg = str(err.value)
    assert "changed scene: fluids[1].viscosity: 0.2 in the file, 0.25 now (and 1 more)" in msg
    assert "\n" not in msg
    with pytest.raises(InputError, match="--resume or --overwrite, not both"):
        run_scene(scene_from_dict(d), out, resume=True, overwrite=True, progress=False)
    # output.path and checkpoint_every may change: they do not affect frames
    same = copy.deepcopy(d)
    same["output"].update(path="elsewhere.h5", checkpoint_every=2)
    res = run_scene(scene_from_dict(same), out, resume=True, progress=False)
    assert res.resumed_from == 7 and res.frames == 5
    again = run_scene(scene_from_dict(d), out, resume=True, progress=False)  # complete: no-op
    assert again.steps == 0 and again.frames == 5
    fresh = tmp_path / "new.h5"  # --resume of a run that never started starts it
    res = run_scene(scene_from_dict(d), fresh, resume=True, progress=False)
    assert res.resumed_from is None and res.frames == 5
    assert scene_differences({"a": [1, 2], "b": {"c": 1}}, {"a": [1, 3], "b": {}}) == [
        "a: [1, 2] in the file, [1, 3] now",
        "b.c: missing from the new scene",
    ]


def test_blow_up_keeps_frames_and_last_good_checkpoint(tmp_path, base2d):
    base2d["simulation"].update(dt=1.0, steps=50, gravity=[0.0, 0.0])
    base2d["ddr"].update(stiffness=50.0, near_stiffness=50.0)
    base2d["fluids"][0]["rest_density"] = 1.0
    base2d["blocks"][0].update(min=[4.0, 4.0], max=[6.0, 6.0], spacing=0.2)
    base2d["output"].update(every=1, checkpoint_every=1)
    base2d["simulation"]["order"] = "sequential"
    out = tmp_path / "boom.h5"
    with pytest.raises(BlowUpError) as err:
        run_scene(scene_from_dict(base2d), out, progress=False)
    step = err.value.step
    msg = str(err.value)
    assert msg.startswith(f"step {step}:") and "particle" in msg
    assert f"with the last good checkpoint (step {step - 1})" in msg
    with open_run(out) as run:
        assert run.status.startswith(f"failed: step {step}")
        assert run.n_frames == step and run.checkpoint_steps()[0] == step - 1
    with pytest.raises(BlowUpError) as again:  # resuming from it is possible (and deterministic)
        resume_run(out, progress=False)
    assert again.value.step == step


def test_version_1_files_are_still_read(tmp_path):
    p = tmp_path / "v1.h5"
    with h5py.File(p, "w") as f:
        f.attrs.update(
            format="mfsim-frames",
            format_version=1,
            dimensions=2,
            kernel_radius=1.0,
            domain_min=[0.0, 0.0],
            domain_max=[1.0, 1.0],
            status="complete",
            scene_json="{}",
        )
        t = np.zeros(1, dtype=[("name", h5py.string_dtype()), ("color", "f8", (3,))])
        t[0] = ("water", (0.1, 0.2, 0.3))
        f.create_dataset("fluids", data=t)
        for k in range(2):
            g = f.create_group(f"frames/{k:06d}")
            g.create_dataset("positions", data=np.full((3, 2), k, np.float32))
            g.create_dataset("labels", data=np.zeros(3, np.uint8))
            g.attrs["time"], g.attrs["step"] = 0.5 * k, 5 * k
    with open_run(p) as run:
        assert run.n_frames == 2 and run.status == "complete" and run.fluid_names == ["water"]
        fr = run.frame(1)
        assert fr.step == 5 and fr.positions[0, 0] == 1 and fr.velocities is None
        assert run.checkpoint_steps() == []
    with pytest.raises(InputError, match="format version 1 files have no checkpoints"):
        resume_run(p, progress=False)


def test_interrupt_exception_carries_exit_code():
    e = RunInterrupted("x", signal.SIGTERM, 3)
    assert e.exit_code == 143 and RunInterrupted("x", signal.SIGINT, 3).exit_code == 130


@pytest.mark.parametrize("open_sides", [False, True], ids=["closed", "open"])
def test_sph_resume_is_bit_identical(tmp_path, base2d, open_sides):
    """The SPH baseline checkpoints through the same state() / set_state() interface."""
    d = (_open_scene if open_sides else _scene)(base2d, "sequential")
    d["simulation"]["solver"] = "sph"
    d["simulation"]["dt"] = 0.01
    d["sph"] = {"stiffness": 20.0, "viscosity": 0.5}
    if open_sides:  # as fast per step as in _open_scene at dt = 0.2
        for blk in d["blocks"]:
            blk["velocity"] = [4.0, -10.0]
    sc = scene_from_dict(d)
    ref, cut = tmp_path / "ref.h5", tmp_path / "cut.h5"
    run_scene(sc, ref, progress=False)
    with pytest.raises(_Die):
        run_scene(sc, cut, progress=False, after_step=_die_at(25))
    res = resume_run(cut, progress=False)
    assert res.resumed_from == 21
    if open_sides:
        with open_run(cut) as run:
            assert run.frame(7).n_active < run.attrs["n_particles"]
    _assert_same_frames(ref, cut)
