"""The thread count of the steps: the governor's choices, and frames that do not depend on them."""

import numba
import numpy as np
import pytest

from mfsim import Simulation
from mfsim.config import scene_from_dict
from mfsim.threads import ThreadGovernor, resolve_threads


class Clock:
    """A clock the test moves by hand (seconds)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def feed(gov, clock, speed, steps):
    """Run ``steps`` steps through the governor; ``speed(threads)`` gives (wall, cpu) of a
    step at that many threads. Returns the thread count of every step."""
    used = []
    for _ in range(steps):
        t = gov.threads_for_step()
        wall, cpu = speed(t)
        clock.t += wall
        gov.after_step(wall, cpu)
        used.append(t)
    return used


@pytest.fixture
def two_threads():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two threads")
    old = numba.get_num_threads()
    numba.set_num_threads(2)
    yield
    numba.set_num_threads(old)


def quiet(t):
    """Two free cores: two threads step in 0.55 of one thread's time, each with its core."""
    wall = 0.1 if t == 1 else 0.055
    return wall, wall * t


def loaded(t):
    """One busy process beside: two threads get 1.2 cores and wait at every barrier (5x
    slower); one thread has its core."""
    wall = 0.1 if t == 1 else 0.5
    return wall, wall * (1.0 if t == 1 else 1.2)


def test_free_cores_keep_all_threads(two_threads):
    clock = Clock()
    gov = ThreadGovernor(clock=clock, runnable=lambda: None, cores=2)
    used = feed(gov, clock, quiet, 400)
    assert set(used) == {2} and gov.switches == 0  # never even probed: CPU share was full


def test_a_busy_core_drops_to_one_thread_and_the_threads_come_back_when_it_leaves(two_threads):
    clock, lines = Clock(), []
    gov = ThreadGovernor(lines.append, clock=clock, runnable=lambda: None, cores=2)
    used = feed(gov, clock, loaded, 300)
    # two steps show 1.2 of 2 cores; three probe steps on 1 thread are faster: kept
    assert used[:5] == [2, 2, 1, 1, 1] and used.count(1) > 0.9 * len(used)
    assert gov.current == 1 and gov.history[0] == (5, 1)
    probes_up = sum(1 for a, b in zip(used, used[1:]) if a == 1 and b == 2)
    # probes of two threads come ever less often (2 s, 4 s, ... up to 20 s of stepping)
    assert 1 <= probes_up <= 6
    assert len(lines) == 1 and "stepping on 1" in lines[0]
    used = feed(gov, clock, quiet, 400)  # the load leaves: the next probe of 2 threads wins
    assert gov.current == 2 and used[-1] == 2
    assert len(lines) == 2 and "free again" in lines[1]


def test_probes_of_more_threads_wait_while_the_kernel_counts_the_cores_busy(two_threads):
    """With one other thread runnable on two cores (/proc/loadavg's count), two threads are
    probed only every 20 s of stepping; with none, as soon as the back-off allows."""
    clock = Clock()
    busy = ThreadGovernor(clock=clock, runnable=lambda: 2, cores=2)  # this thread + one other
    used = feed(busy, clock, loaded, 600)  # 60 s at one thread
    ups = sum(1 for a, b in zip(used, used[1:]) if a == 1 and b == 2)
    assert busy.current == 1 and ups == 3  # at 20, 40 and 60 s
    clock = Clock()
    free = ThreadGovernor(clock=clock, runnable=lambda: None, cores=2)
    used = feed(free, clock, loaded, 600)
    ups_free = sum(1 for a, b in zip(used, used[1:]) if a == 1 and b == 2)
    assert ups_free > ups  # 2, 4, 8, 16, 20, 20 s apart


def test_a_low_cpu_share_that_one_thread_does_not_beat_keeps_two(two_threads):
    """The CPU share asks for a probe, but one thread is slower still: two stay, and the next
    probe waits (ever longer) instead of every window."""
    clock = Clock()
    gov = ThreadGovernor(clock=clock, runnable=lambda: None, cores=2)
    used = feed(gov, clock, lambda t: (0.1, 0.1) if t == 2 else (0.2, 0.2), 300)
    assert gov.current == 2 and gov.switches == 0
    # each losing probe stops after its first (slower) step; 2, 4, 8, 16, 20 s apart
    assert 2 <= used.count(1) <= 6


@pytest.mark.parametrize(
    "others, one, kept",
    [(1, 0.099, 1), (1, 0.1, 1), (1, 0.105, 2), (0, 0.1, 2), (0, 0.095, 2), (0, 0.085, 1)],
)
def test_a_starved_pair_of_threads_gives_way_to_one_that_is_not_slower(
    two_threads, others, one, kept
):
    """Two threads get 1 core of their 2. With another process runnable (the kernel's count),
    the probe of one thread wins at the same speed (it frees a core for it) and loses when 5 %
    slower; with none (the low share is the step's serial part), one thread must be 10 %
    faster to win."""
    clock = Clock()
    gov = ThreadGovernor(clock=clock, runnable=lambda: 1 + others, cores=2)
    feed(gov, clock, lambda t: (0.1, 0.1) if t == 2 else (one, one), 8)
    assert gov.current == kept and gov.switches == (1 if kept == 1 else 0)


def test_the_ceiling_is_numbas_count_at_each_step(two_threads):
    clock = Clock()
    gov = ThreadGovernor(clock=clock, runnable=lambda: None, cores=2)
    feed(gov, clock, loaded, 20)
    assert gov.current == 1
    numba.set_num_threads(1)  # the caller asks for one thread: nothing to govern
    assert feed(gov, clock, quiet, 50) == [1] * 50


def test_resolve_threads():
    assert resolve_threads("auto") is None and resolve_threads(None) is None
    assert resolve_threads(3) == 3


class Scripted:
    """A governor whose thread counts are given in advance (one per step, then the last)."""

    def __init__(self, counts):
        self.counts, self.k = list(counts), 0

    def threads_for_step(self):
        t = self.counts[min(self.k, len(self.counts) - 1)]
        self.k += 1
        return t

    def after_step(self, wall, cpu):
        pass


def frames(sim, steps):
    out = []
    for _ in sim.iter_steps(steps):
        x, v, _ = sim.frame()
        out.append(np.concatenate([x.ravel(), v.ravel()]))
    return out


def test_threads_switched_mid_run_give_the_frames_of_fixed_threads(two_threads, two_fluid_scene):
    """1 and 2 threads alternating in runs of a few steps, between and across list rebuilds
    (the slabs spread again over the new count: Simulation reschedules them), give the frames
    of a run on 1 thread and of one on 2, bit for bit."""
    data = two_fluid_scene(3).model_dump(mode="json")
    data["domain"]["max"] = [24.0, 6.0, 3.0]  # 8+ slabs: both threads get work
    data["blocks"][0]["max"] = [24.0, 3.0, 3.0]
    scene = scene_from_dict(data, "threads")
    steps = 40
    fixed = {t: frames(Simulation(scene, threads=t), steps) for t in (1, 2)}
    sim = Simulation(scene, threads="auto", log=None)
    counts = [2, 2, 1, 1, 1, 2, 1, 2, 2, 2, 1] * 4
    sim.governor = Scripted(counts)
    lanes = []
    switched = []
    for _ in sim.iter_steps(steps):
        x, v, _ = sim.frame()
        switched.append(np.concatenate([x.ravel(), v.ravel()]))
        lanes.append(int(sim.solver.neighbours.tasks.shape[1]))
    assert set(lanes) == {1, 2}  # the slab schedule followed the count
    assert numba.get_num_threads() == 2  # the caller's count, restored after every step
    for k in range(steps):
        assert np.array_equal(fixed[1][k], fixed[2][k]), f"step {k + 1}"
        assert np.array_equal(switched[k], fixed[2][k]), f"step {k + 1}"


def test_a_real_governor_under_a_starved_cpu_share_gives_the_same_frames(
    two_threads, two_fluid_scene, monkeypatch
):
    """The governor itself, told that the process gets a tenth of a core (process CPU time
    stands still): it probes one thread, and whatever it keeps, the frames are those of a
    fixed two-thread run."""
    import mfsim.simulation as S

    data = two_fluid_scene(3).model_dump(mode="json")
    scene = scene_from_dict(data, "threads")
    fixed = frames(Simulation(scene, threads=2), 30)
    monkeypatch.setattr(S.time, "process_time", lambda: 0.0)
    sim = Simulation(scene, log=None)
    got = frames(sim, 30)
    assert sim.governor is not None and sim.governor.steps == 30 and sim.governor.probes >= 1
    assert all(np.array_equal(a, b) for a, b in zip(got, fixed))


@pytest.mark.parametrize("value", ["auto", 1, 3])
def test_the_threads_key_takes_auto_or_a_count(base2d, value):
    base2d["simulation"]["threads"] = value
    assert scene_from_dict(base2d, "s").simulation.threads == value


@pytest.mark.parametrize("value", [0, "two", 1.5])
def test_a_bad_threads_key_is_one_line_naming_it(base2d, value):
    from mfsim.errors import InputError

    base2d["simulation"]["threads"] = value
    with pytest.raises(InputError) as exc:
        scene_from_dict(base2d, "s.toml")
    msg = str(exc.value)
    assert "simulation.threads" in msg and "\n" not in msg


def test_a_run_resumes_with_another_thread_setting(base2d):
    """The thread count changes no frame, so a resumed run may change it."""
    from mfsim.driver.resume import scene_differences

    stored = dict(base2d, simulation=dict(base2d["simulation"], threads="auto"))
    current = dict(base2d, simulation=dict(base2d["simulation"], threads=1))
    assert scene_differences(stored, current) == []
    current["simulation"]["steps"] = 7
    assert scene_differences(stored, current) != []


def test_a_fixed_count_past_numbas_runs_on_numbas(two_fluid_scene):
    """A scene written for a bigger machine: threads = 64 runs on numba's count, and the
    caller's count is left as it was."""
    before = numba.get_num_threads()
    sim = Simulation(two_fluid_scene(2), threads=64)
    assert sim.governor is None and sim.threads == 64
    seen = []
    sim.solver.plan.insert(
        0, type(sim.solver.plan[0])("probe", "", lambda: seen.append(numba.get_num_threads()))
    )
    sim.step(2)
    assert seen == [numba.config.NUMBA_NUM_THREADS] * 2
    assert numba.get_num_threads() == before


def test_the_sequential_order_has_no_governor(two_fluid_scene):
    assert Simulation(two_fluid_scene(2, order="sequential")).governor is None
    assert Simulation(two_fluid_scene(2)).governor is not None


def test_mfsim_run_says_a_change_of_threads_in_its_log(tmp_path, base2d, monkeypatch):
    """run_scene hands its log to the governor: a change is one status line."""
    import mfsim.simulation as S
    from mfsim.config import scene_from_dict
    from mfsim.driver import run_scene

    class Says(Scripted):
        def __init__(self, log):
            super().__init__([numba.get_num_threads()])
            self.log = log

        def threads_for_step(self):
            if self.k == 2:
                self.log("threads: stepping on 1")
            return super().threads_for_step()

    monkeypatch.setattr(S, "ThreadGovernor", Says)
    base2d["simulation"]["steps"] = 4
    lines = []
    run_scene(scene_from_dict(base2d, "s"), tmp_path / "o.h5", progress=True, log=lines.append)
    assert lines.count("threads: stepping on 1") == 1


_START = """
import json, os, sys
import numpy as np
from numba.np.ufunc import parallel

seen = []
launch = parallel._launch_threads


def record():  # the wait variables libgomp reads as the pool starts
    if not parallel._is_initialized:
        seen.append([os.environ.get(v) for v in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")])
    launch()


parallel._launch_threads = record
import mfsim.extract.mesh, mfsim.solvers.ddr_kernels  # noqa: E401 (kernels defined)

started_at_import = parallel._is_initialized
what = sys.argv[1]
if what == "extract":
    from mfsim.extract import extract_frame, make_grid

    pos = np.random.default_rng(0).uniform(0.2, 0.8, (200, 3))
    extract_frame(pos, np.arange(200) % 2, 2, 0.2, make_grid(np.zeros(3), np.ones(3), 0.2))
else:
    from mfsim import Simulation

    scene = json.loads(sys.argv[2])
    Simulation(scene, threads=what, warm_up=False).step()
print(json.dumps([started_at_import, seen, os.environ.get("OMP_WAIT_POLICY")]))
"""


@pytest.mark.parametrize("user", [None, "ACTIVE"])
@pytest.mark.parametrize(
    "what, wait", [("auto", None), ("2", "PASSIVE"), ("1", "PASSIVE"), ("extract", "PASSIVE")]
)
def test_threads_start_spinning_only_where_the_governor_watches(what, wait, user, base2d):
    """Importing the kernels starts no threads; governed steps start numba's pool with
    libgomp's own (spinning) waits, fixed counts and extraction with OMP_WAIT_POLICY=PASSIVE,
    which is in the environment only while the pool starts; a user's own setting wins."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    if user:
        env["OMP_WAIT_POLICY"] = user
    base2d["simulation"]["steps"] = 1
    out = subprocess.run(
        [sys.executable, "-c", _START, what, json.dumps(base2d)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    started_at_import, seen, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert not started_at_import
    assert seen == [[user or wait, None]]  # started once, with the expected waiting
    assert after == user
