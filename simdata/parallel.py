"""Scale-out: run independent jobs as Ray tasks (locally, or on the cluster ``RAY_ADDRESS`` names)."""

from __future__ import annotations

from typing import Callable, Iterator, Sequence


def ray_imap(fn: Callable, jobs: Sequence[tuple], workers: int) -> Iterator[tuple[int, object]]:
    """Run ``fn(*job)`` for every job as a Ray task; yield ``(job index, result)`` as each finishes.

    Starts (and afterwards stops) a local Ray with ``workers`` CPUs unless Ray is already running.
    ``ImportError`` with the install hint if Ray is missing.
    """
    try:
        import ray
    except ImportError:
        raise ImportError("backend 'ray' needs the optional extra: pip install 'tensegrity-suite[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        task = ray.remote(num_cpus=1)(fn)
        refs = {task.remote(*job): i for i, job in enumerate(jobs)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield refs[ready[0]], ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


__all__ = ["ray_imap"]
