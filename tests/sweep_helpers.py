"""Job functions for the sweep tests (importable by worker processes)."""

import os
from pathlib import Path


def flaky_job(params, job_dir: Path):
    """Fails on its first attempt when asked to, succeeds afterwards."""
    marker = Path(job_dir) / "attempted"
    if params.get("flaky") and not marker.exists():
        marker.write_text("1")
        raise RuntimeError("first attempt fails")
    if params.get("crash"):
        os._exit(3)  # the worker process dies
    x = params["x"]
    return {"value": float(x * x + params.get("seed", 0)), "attempts": 2 if marker.exists() else 1}
