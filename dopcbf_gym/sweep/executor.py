"""Re-export of :mod:`dopcbf_gym.parallel` (the executor's home since it serves experiments and sweeps alike)."""

from dopcbf_gym.parallel import BACKENDS, JobOutcome, chunks, map_jobs  # noqa: F401
