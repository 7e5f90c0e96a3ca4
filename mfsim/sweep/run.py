"""Run a sweep: every variant one Dask task running ``mfsim run``'s own code.

:func:`plan` sorts the variants by their frame files (none: start; complete or failed: keep
the result; interrupted: resume from the newest checkpoint) and refuses, before anything runs,
a file whose stored scene is not the variant's. :func:`run_variant` is the task: it calls
:func:`mfsim.driver.run_scene` (or :func:`mfsim.driver.resume_run`), polls the pool's stop
request after every step, measures the finished file and writes the variant's record (JSON
beside its frame file). :func:`run_sweep` submits the tasks, shows a progress bar over
variants, and writes ``summary.csv`` and ``summary.json`` in the output folder.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from mfsim.errors import InputError, MfsimError
from mfsim.sweep.measures import FILE_MEASURES, columns, measure_file
from mfsim.sweep.spec import SUMMARY, Sweep, Variant

#: record fields every summary has, after the variant's name, file and parameters
FIXED = ("status", "resumed_from", "particles", "steps", "frames", "particle_steps_per_second")


@dataclass
class Job:
    """What a worker needs to run one variant (plain data: it travels to the worker)."""

    name: str
    params: dict
    data: dict  #: the scene dict
    path: str  #: absolute frame file path
    mode: str  #: "new", "resume" or "overwrite"
    measures: list[str]


@dataclass
class Plan:
    jobs: list[Job] = field(default_factory=list)
    kept: dict[str, dict] = field(default_factory=dict)  #: variant name -> its record


class SweepInterrupted(MfsimError):
    """Ctrl-C stopped the sweep after its running variants wrote checkpoints: exit code 130."""

    exit_code = 130
    signum = signal.SIGINT


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_text(json.dumps(obj, indent=1, default=_plain) + "\n")
    os.replace(tmp, path)


def _plain(o):
    try:
        import numpy as np

        if isinstance(o, (np.floating, np.integer, np.bool_)):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    raise TypeError(type(o))


def _nan_to_none(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj


def _base_record(name: str, params: dict, path: str) -> dict:
    return {
        "variant": name,
        "file": Path(path).name,
        "parameters": dict(params),
        "status": "not started",
        "message": "",
        "resumed_from": None,
        "particles": None,
        "steps": 0,
        "frames": None,
        "particle_steps_per_second": math.nan,
        "wall_seconds": math.nan,
        "compile_seconds": math.nan,
        "layer_heights": None,
        "density_deviation": math.nan,
        "rms_speed": math.nan,
    }


# ----------------------------------------------------------------- the task
def run_variant(job: Job) -> dict:
    """Run (or resume) one variant in this process and return its record; never raises for
    the variant's own failures (blow-up, bad state, interruption): they are the record's
    ``status`` (complete, failed, interrupted, error) and ``message``."""
    from mfsim.config import scene_from_dict
    from mfsim.driver import RunInterrupted, resume_run, run_scene
    from mfsim.errors import BlowUpError
    from mfsim.sweep.cluster import stop_requested

    rec = _base_record(job.name, job.params, job.path)
    if stop_requested() is not None:  # queued when the sweep was stopped: leave it untouched
        return rec
    path = Path(job.path)

    def after_step(step: int):
        return stop_requested()

    kw = dict(progress=False, handle_signals=False, after_step=after_step)
    try:
        if job.mode == "resume":
            res = resume_run(path, **kw)
        else:
            scene = scene_from_dict(job.data, f"variant {job.name}")
            res = run_scene(
                scene,
                path,
                overwrite=job.mode == "overwrite",
                scene_path=f"variant {job.name}",
                **kw,
            )
        rec.update(
            status="complete",
            resumed_from=res.resumed_from,
            particles=res.n_particles,
            steps=res.steps,
            frames=res.frames,
            particle_steps_per_second=(res.particle_steps_per_second if res.steps else math.nan),
            wall_seconds=res.seconds,
            compile_seconds=res.compile_seconds,
        )
        try:
            rec.update(measure_file(path, FILE_MEASURES))
        except Exception as exc:  # noqa: BLE001 - the run is fine; say why a measure is not
            rec["message"] = f"measures: {type(exc).__name__}: {exc}"
    except RunInterrupted as exc:
        rec.update(status="interrupted", message=str(exc))
    except BlowUpError as exc:
        rec.update(status="failed", message=str(exc))
    except MfsimError as exc:
        rec.update(status="error", message=str(exc))
    except Exception as exc:  # noqa: BLE001 - one variant's bug must not stop the others
        rec.update(status="error", message=f"{type(exc).__name__}: {exc}")
    if path.parent.is_dir():
        _write_json(path.with_suffix(".json"), _nan_to_none(rec))
    return rec


# ----------------------------------------------------------------- the client side
def plan(sweep: Sweep, overwrite: bool = False) -> Plan:
    """Sort the variants into jobs and kept results; InputError (before anything runs) for a
    frame file that belongs to another scene or cannot be resumed."""
    from mfsim.driver.resume import check_resumable
    from mfsim.io.hdf5 import open_run

    out = Plan()
    for v in sweep.variants:
        src = f"{sweep.path}: variant {v.name}"
        if not v.path.exists() or overwrite:
            mode = "overwrite" if v.path.exists() else "new"
            out.jobs.append(Job(v.name, v.params, v.data, str(v.path), mode, sweep.measures))
            continue
        try:
            with open_run(v.path) as run:
                status = run.status
            if status.startswith("failed"):  # a blow-up repeats: keep it, do not re-run it
                out.kept[v.name] = _kept_record(v, "failed", status, sweep.measures)
                continue
            done = check_resumable(v.scene, v.path, src)
        except InputError as exc:
            raise InputError(
                f"{src}: {exc} (or pass --overwrite to start every variant over)"
            ) from None
        if done is not None:
            out.kept[v.name] = _kept_record(v, "complete", "", sweep.measures)
        else:
            out.jobs.append(Job(v.name, v.params, v.data, str(v.path), "resume", sweep.measures))
    return out


def _kept_record(v: Variant, status: str, message: str, measures: list[str]) -> dict:
    """The record of a variant finished by an earlier sweep (its JSON), measured afresh where
    the record lacks a measure asked for now."""
    rec = None
    try:
        rec = json.loads(v.record_path.read_text())
    except (OSError, ValueError):
        pass
    if not isinstance(rec, dict) or rec.get("status") != status:
        rec = _base_record(v.name, v.params, str(v.path))
        rec.update(status=status, message=message)
    rec = {
        k: (
            math.nan
            if val is None and k not in ("resumed_from", "particles", "frames", "layer_heights")
            else val
        )
        for k, val in rec.items()
    }
    missing = [m for m in measures if m in FILE_MEASURES and m not in rec]
    if status == "complete" and missing:
        rec.update(measure_file(v.path, missing))
    rec["parameters"] = dict(v.params)
    return rec


def run_sweep(
    sweep: Sweep,
    pool=None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    threads_per_worker: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run every variant not finished yet and write the summary; returns the records in grid
    order. ``pool``: a :class:`mfsim.sweep.DaskPool` to use (else one is made from scheduler,
    workers and threads_per_worker, and closed at the end). Raises
    :class:`SweepInterrupted` after Ctrl-C (the summary written, checkpoints in the files).
    """
    from mfsim.sweep.cluster import DaskPool

    say = log or (lambda msg: None)
    todo = plan(sweep, overwrite)
    records: dict[str, dict] = dict(todo.kept)
    if todo.kept:
        say(
            f"{len(todo.kept)} of {len(sweep.variants)} variant(s) already finished in "
            f"{sweep.out_dir}; {len(todo.jobs)} to run"
        )
    sweep.out_dir.mkdir(parents=True, exist_ok=True)
    interrupted = False
    if todo.jobs:
        own = pool is None
        if own:
            pool = DaskPool(
                scheduler=scheduler,
                workers=workers,
                threads_per_worker=threads_per_worker,
                tasks=len(todo.jobs),
                log=say,
            )
        try:
            interrupted = _submit(
                pool, todo.jobs, records, len(sweep.variants), len(todo.kept), progress, say
            )
        finally:
            if own:
                pool.close()
    rows = [
        records.get(v.name) or _base_record(v.name, v.params, str(v.path)) for v in sweep.variants
    ]
    write_summary(sweep, rows)
    failed = [r for r in rows if r["status"] in ("failed", "error")]
    for r in failed:
        say(f"variant {r['variant']}: {r['status']}: {r['message']}")
    done = sum(r["status"] == "complete" for r in rows)
    say(
        f"{done} of {len(rows)} variant(s) complete, {len(failed)} failed; summary in "
        f"{sweep.out_dir / (SUMMARY + '.csv')} and .json"
    )
    # a worker that caught the terminal's Ctrl-C itself stopped its variant: the same exit
    interrupted = interrupted or any(r["status"] == "interrupted" for r in rows)
    if interrupted:
        left = [r["variant"] for r in rows if r["status"] in ("interrupted", "not started")]
        raise SweepInterrupted(
            f"interrupted: {len(left)} variant(s) not finished (checkpoints "
            f"in their files); run the same command again to resume them"
        )
    return rows


def _submit(
    pool, jobs: list[Job], records: dict, total: int, kept: int, progress: bool, say
) -> bool:
    """Run the jobs, filling ``records``; returns True if Ctrl-C stopped them."""
    from distributed import as_completed
    from tqdm import tqdm

    futures = {pool.submit(run_variant, job, key=job.name): job for job in jobs}
    bar = tqdm(
        total=total,
        initial=kept,
        unit="variant",
        disable=not progress,
        dynamic_ncols=True,
        leave=False,
    )
    failures = 0

    def take(fut) -> None:
        nonlocal failures
        job = futures[fut]
        try:
            rec = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker died (memory, signal): report it
            rec = _base_record(job.name, job.params, job.path)
            rec.update(status="error", message=f"{type(exc).__name__}: {exc}".strip())
        records[job.name] = rec
        failures += rec["status"] in ("failed", "error")
        bar.update(1)
        if failures:
            bar.set_postfix_str(f"{failures} failed")

    pending = set(futures)
    try:
        for fut in as_completed(list(futures)):
            pending.discard(fut)
            take(fut)
    except KeyboardInterrupt:
        bar.clear()
        say(
            "interrupted: stopping the running variants after their current step "
            "(Ctrl-C again to stop at once)"
        )
        pool.request_stop(signal.SIGINT)
        try:
            for fut in as_completed(list(pending)):
                take(fut)
        except KeyboardInterrupt:
            pool.client.cancel(list(pending))
        bar.close()
        return True
    bar.close()
    return False


def write_summary(sweep: Sweep, rows: list[dict]) -> None:
    """``summary.csv`` (one row per variant) and ``summary.json`` in the output folder."""
    fluids = [f.name for f in sweep.variants[0].scene.fluids] if sweep.variants else []
    keys = list(sweep.parameters)
    flat = []
    for r in rows:
        row = {"variant": r["variant"], "file": r["file"]}
        row.update({k: r["parameters"].get(k) for k in keys})
        row.update({k: r.get(k) for k in FIXED})
        row.update(columns(r, sweep.measures, fluids))
        row["message"] = r.get("message", "")
        flat.append(row)
    buf = io.StringIO()
    if flat:
        w = csv.DictWriter(buf, fieldnames=list(flat[0]), lineterminator="\n")
        w.writeheader()
        for row in flat:
            w.writerow({k: _csv(v) for k, v in row.items()})
    tmp = sweep.out_dir / f".{SUMMARY}.csv.part"
    tmp.write_text(buf.getvalue())
    os.replace(tmp, sweep.out_dir / f"{SUMMARY}.csv")
    _write_json(
        sweep.out_dir / f"{SUMMARY}.json",
        _nan_to_none(
            {
                "sweep": str(sweep.path.name),
                "base": str(sweep.base.name),
                "parameters": sweep.parameters,
                "measures": sweep.measures,
                "variants": [
                    {
                        **{k: r.get(k) for k in ("variant", "file", "parameters", *FIXED)},
                        **{m: r.get(m) for m in sweep.measures},
                        "message": r.get("message", ""),
                    }
                    for r in rows
                ],
            }
        ),
    )


def _csv(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, (list, tuple)):
        return " ".join(_csv(e) for e in v)
    return str(v)
