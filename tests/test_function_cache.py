"""The fitted-function cache: one fit per (mapping, revision), even under concurrent misses."""

from __future__ import annotations

import threading
import time

import numpy as np

from changecal.method import fit
from changecal.service import FunctionCache


def test_concurrent_misses_fit_once():
    cache = FunctionCache(size=4)
    builds = []
    start = threading.Barrier(16)

    def build():
        builds.append(1)
        time.sleep(0.05)
        return fit(np.array([10.0]), np.array([5.0]))

    results = []

    def worker():
        start.wait()
        results.append(cache.get((1, 1), build))

    threads = [threading.Thread(target=worker) for _ in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(builds) == 1
    assert all(r is results[0] for r in results)


def test_new_revision_refits_and_only_the_newest_revision_is_kept():
    cache = FunctionCache(size=2)
    fits = {r: fit(np.array([float(r)]), np.array([1.0])) for r in range(1, 4)}
    for r in range(1, 4):
        assert cache.get((7, r), lambda r=r: fits[r]) is fits[r]
    assert cache.misses == 3
    assert len(cache) == 1                                    # one entry per mapping
    assert cache.get((7, 3), lambda: fits[1]) is fits[3]      # hit
    assert cache.get((7, 1), lambda: fits[2]) is fits[2]      # an old revision: refit ...
    assert cache.get((7, 3), lambda: fits[1]) is fits[3]      # ... which does not replace it


def test_least_recently_used_mapping_ages_out():
    cache = FunctionCache(size=2)
    f = fit(np.array([1.0]), np.array([1.0]))
    for mapping_id in (1, 2, 3):
        cache.get((mapping_id, 1), lambda: f)
    assert len(cache) == 2
    built = []
    cache.get((1, 1), lambda: built.append(1) or f)
    assert built == [1]                                       # mapping 1 was evicted
