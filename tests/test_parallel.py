"""The process pools' workers: how many threads a solver starts in one."""

from __future__ import annotations

import os

from missionopt.parallel import spawn_pool, usable_threads


def test_a_pool_worker_starts_one_thread_a_lone_process_its_cores():
    """Workers of a pool run one to a core: a solver's default thread count there is one."""
    assert usable_threads() == len(os.sched_getaffinity(0))
    with spawn_pool(1) as pool:
        assert pool.submit(usable_threads).result(timeout=120) == 1
