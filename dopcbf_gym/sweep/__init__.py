"""Sweeps of jobs (training runs, evaluations, study chunks), locally or on Ray."""

from dopcbf_gym.parallel import BACKENDS, JobOutcome, chunks, map_jobs
from dopcbf_gym.sweep.core import JOB_KINDS, Job, SweepConfig, aggregate_sweep, run_sweep

__all__ = [
    "BACKENDS",
    "JOB_KINDS",
    "Job",
    "JobOutcome",
    "SweepConfig",
    "aggregate_sweep",
    "chunks",
    "map_jobs",
    "run_sweep",
]
