"""Many runs at once: a grid of ``recede train`` runs (envs x settings x seeds) on Ray or a local pool, and the
report of their results with confidence intervals.

A sweep schedules run directories and nothing else: each run is the child process ``recede train RECIPE ...
--out SWEEP/ENV/SETTINGS/seed-N`` would be, so a run's flags mean what they mean there, a run inside a sweep
gives the same result as on its own, and ``recede eval`` reads its directory. ``SweepSpec`` says which runs,
``Sweep`` runs them; ``collect_runs`` / ``summarize`` / ``plot_curves`` / ``markdown_table`` report on them.

>>> from recede.sweep import Sweep, SweepSpec
>>> spec = SweepSpec("pets", envs=["cartpole-balance"], seeds=[0, 1, 2], settings={"lr": [1e-3, 3e-4]},
...                  flags=["--preset", "debug", "--episodes", "2"])
>>> result = Sweep(spec, "sweeps/lr", workers=2).run()  # doctest: +SKIP
"""

from recede.sweep._executors import LocalExecutor, RayExecutor, make_executor, ray_available
from recede.sweep._report import (
    GroupSummary,
    RunResult,
    collect_runs,
    markdown_table,
    plot_curves,
    reference_curves,
    summarize,
    unfinished_runs,
)
from recede.sweep._run import run_one
from recede.sweep._spec import RUN_KEYS, SPEC_KEYS, RunSpec, SweepSpec, setting_text, spec_from_mapping, split_values
from recede.sweep._sweep import RunOutcome, RunStatus, Sweep, SweepResult, final_return

__all__ = ["Sweep", "SweepSpec", "RunSpec", "SweepResult", "RunOutcome", "RunStatus", "spec_from_mapping",
           "setting_text", "split_values", "final_return", "run_one", "make_executor", "ray_available",
           "LocalExecutor", "RayExecutor", "SPEC_KEYS", "RUN_KEYS", "RunResult", "GroupSummary", "collect_runs",
           "summarize", "unfinished_runs", "markdown_table", "plot_curves", "reference_curves"]
