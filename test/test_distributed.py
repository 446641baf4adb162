"""Candidate evaluation on Dask: same seed, same answer, whatever the number of workers."""

import time

import numpy as np
import pytest

from bayes_cad_ros.distributed import CandidatePool, candidate_seeds, stage_key
from bayes_cad_ros.problems import design as D


def draw(items, seeds, scale):
    """A stand-in candidate function: item times scale, and the candidate's first random number."""
    return [(it * scale, float(np.random.default_rng(s).random())) for it, s in zip(items, seeds)]


def wrong_count(items, seeds):
    return [0] * (len(items) + 1)


def fails(items, seeds):
    raise ValueError("bad candidate")


def sleepy(items, seeds):
    import time
    time.sleep(1.5)
    return list(items)


@pytest.fixture(scope="module")
def pool2():
    with CandidatePool(workers=2) as pool:
        yield pool


@pytest.fixture(scope="module")
def pool1():
    with CandidatePool(workers=1) as pool:
        yield pool


def test_candidate_streams_do_not_depend_on_chunking(pool2):
    items = list(range(23))
    want = [(i * 2.0, float(np.random.default_rng(np.random.SeedSequence(5, spawn_key=(stage_key("s"), i))).random()))
            for i in items]
    seen = []
    with CandidatePool(workers=0) as inline:
        assert inline.kind == "inline" and inline.n_workers == 1
        assert inline.map(draw, items, 5, "s", args=(2.0,), chunk_size=4) == want
    assert pool2.map(draw, items, 5, "s", args=(2.0,), chunk_size=3, progress=lambda d, n: seen.append((d, n))) == want
    assert pool2.map(draw, items, 5, "s", args=(2.0,)) == want
    assert seen[-1] == (23, 23) and len(seen) == 8 and [d for d, _ in seen] == sorted(d for d, _ in seen)
    # another stage or seed: other streams
    assert pool2.map(draw, items, 5, "t", args=(2.0,)) != want
    assert candidate_seeds(5, "s", 3, start=20)[0].spawn_key == (stage_key("s"), 20)


def test_local_cluster_is_local_and_bounded(pool2):
    assert pool2.kind == "local" and pool2.n_workers == 2 and pool2.max_in_flight == 4
    info = pool2.client.scheduler_info()
    assert pool2.client.scheduler.address.startswith("tcp://127.0.0.1:")
    assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
    # the HTTP server (health/metrics only: dashboard off) listens on the loopback too
    host = pool2.client.run_on_scheduler(lambda dask_scheduler: sorted(
        {s.getsockname()[0] for s in dask_scheduler.http_server._sockets.values()}))
    assert host == ["127.0.0.1"]


def test_default_is_a_local_cluster_of_one_process_per_core():
    import os
    with CandidatePool() as pool:
        assert pool.kind == "local" and pool.n_workers == os.cpu_count()
        assert pool.map(draw, [1, 2], 0, "s", args=(1.0,)) == draw([1, 2], candidate_seeds(0, "s", 2), 1.0)


def test_any_running_scheduler_by_address(pool2):
    address = pool2.cluster.scheduler_address
    with CandidatePool(scheduler=address) as remote:
        assert remote.kind == "scheduler" and remote.n_workers == 2
        assert remote.map(draw, [1, 2, 3], 9, "s", args=(3.0,)) == draw([1, 2, 3], candidate_seeds(9, "s", 3), 3.0)
    assert pool2.map(draw, [4], 9, "s", args=(1.0,))[0][0] == 4.0             # closing a client leaves the cluster up


def test_pool_errors_are_clear(pool2):
    with pytest.raises(RuntimeError, match="returned 4 results for 3"):
        pool2.map(wrong_count, [1, 2, 3], 0, "s", chunk_size=3)
    with pytest.raises(ValueError, match="bad candidate"):
        pool2.map(fails, [1, 2], 0, "s")
    t = time.perf_counter()
    with pytest.raises(TimeoutError):
        pool2.map(sleepy, list(range(8)), 0, "s", chunk_size=1, timeout=0.5)
    assert time.perf_counter() - t < 1.4                            # bounded: it did not wait for the chunks
    assert pool2.map(draw, [1], 0, "s", args=(1.0,)) == draw([1], candidate_seeds(0, "s", 1), 1.0)
    with pytest.raises(ValueError, match="workers"):
        CandidatePool(workers=-1)
    assert CandidatePool(workers=0).map(draw, [], 0, "s", args=(1.0,)) == []


COARSE = D.DesignOptions(n_samples=32, n_final=128, draws=1000, map_draws=200, population=8, generations=2,
                         elites=3, finalists=2, manipulability_grid=11)


def _doc(res):
    d = res.as_dict()
    d.pop("timings")
    d.pop("pool")
    return d


def test_coarse_sweep_two_workers_equals_one_worker(pool1, pool2):
    wheel = D.wheel_mounting_problem()
    one = D.design(wheel, grid=4, seed=3, options=COARSE, pool=pool1)
    two = D.design(wheel, grid=4, seed=3, options=COARSE, pool=pool2)
    assert one.pool == {"kind": "local", "workers": 1} and two.pool == {"kind": "local", "workers": 2}
    assert _doc(one) == _doc(two)
    assert _doc(D.design(wheel, grid=4, seed=3, workers=0, options=COARSE)) == _doc(one)                  # and in-process
    assert _doc(D.design(wheel, grid=4, seed=4, options=COARSE, pool=pool2)) != _doc(one)     # the seed matters
