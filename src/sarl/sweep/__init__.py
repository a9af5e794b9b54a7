"""``sarl sweep``: methods x tasks x seeds, one run directory each, on a local pool or Ray Tune.

Each (method, task, seed) trains into ``<runs_dir>/<task>/<method>/seed<seed>``. Re-running the
same sweep is safe and cheap:

- a run whose status.json says ``finished`` (at least the asked frames) is skipped;
- a run that exists but is not finished (``running`` after a kill, ``failed``) is resumed with
  ``resume=True`` (from its checkpoint; without one, ``sarl.train`` starts it over in place);
  a finished run asked for MORE frames is resumed too (``extend``);
- a run whose stored config differs from the asked one (beyond the fields a resume may change) is
  left alone and reported as ``conflict``; a non-empty directory without config.json as ``blocked``;
- a run another process is training right now (its lock file ``.seed<seed>.lock`` beside the run
  directory is held) is reported as ``busy``;
- with ``recorded=DIR`` (``--recorded``), a run that has no directory here but a finished record
  under ``DIR`` (``sarl records --out DIR``, same relative place, same config) is ``recorded``: not
  trained again. An experiment committed run by run as records can so go on on a new machine,
  training only the runs it lacks.

Engines: ``local`` (default) runs a ``ProcessPoolExecutor`` with the spawn start method, sized to
``os.cpu_count()``; ``ray`` runs the same runs as Ray Tune trials (Ray is an optional extra,
imported only then). The training function is injectable (``run_sweep(train_fn=...)``); it must
be a picklable top-level function with the signature of :func:`sarl.train.train`.
"""

from sarl.sweep.engines import format_outcomes, run_sweep
from sarl.sweep.execute import _lock_held, _run_lock, execute_run
from sarl.sweep.plan import (
    OK_STATES,
    GridAxis,
    RunOutcome,
    RunSpec,
    TrainFn,
    config_conflicts,
    decide,
    decide_record,
    grid_points,
    parse_grid,
    plan_runs,
    run_dir_for,
    run_frames,
    split_set,
)
from sarl.sweep.progress import PROGRESS_POLL_S, SweepProgress

__all__ = [
    "OK_STATES",
    "PROGRESS_POLL_S",
    "GridAxis",
    "RunOutcome",
    "RunSpec",
    "SweepProgress",
    "TrainFn",
    "_lock_held",
    "_run_lock",
    "config_conflicts",
    "decide",
    "decide_record",
    "execute_run",
    "format_outcomes",
    "grid_points",
    "parse_grid",
    "plan_runs",
    "run_dir_for",
    "run_frames",
    "run_sweep",
    "split_set",
]
