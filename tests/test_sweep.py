"""Issue 3: sweeps through concurrent.futures executors, process pool and Dask."""

import dataclasses
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from chaoslink import ScenarioError, load
from chaoslink.sweep import parse_grid, run_sweep, set_param, write_csv

ROOT = Path(__file__).resolve().parents[1]
TEXT = (ROOT / "chaoslink" / "scenarios" / "formation.toml").read_text()


def test_parse_grid():
    assert parse_grid("w=0:0.3:0.1") == ("w", [0.0, 0.1, 0.2, 0.3])
    assert parse_grid("motion.w=1:1:0.5") == ("motion.w", [1.0])
    for bad in ("w", "w=0:1", "w=1:0:0.1", "w=0:1:0", "w=a:b:c"):
        with pytest.raises(ScenarioError):
            parse_grid(bad)


def test_set_param_by_path_and_by_unique_name():
    sc = load("formation")
    assert set_param(sc, "w", 0.7).motion.w == 0.7
    assert set_param(sc, "estimator.gamma", 2.0).estimator.gamma == 2.0
    assert set_param(load("five-robots"), "amplitude", 10.0).motion.leader.amplitude == 10.0

    @dataclasses.dataclass(frozen=True)
    class Inner:
        k: float = 1.0

    @dataclasses.dataclass(frozen=True)
    class Outer:
        left: Inner = Inner()
        right: Inner = Inner()

    with pytest.raises(ScenarioError, match="several.*left.k, right.k"):
        set_param(Outer(), "k", 2.0)
    assert set_param(Outer(), "right.k", 2.0) == Outer(right=Inner(2.0))
    with pytest.raises(ScenarioError, match="no parameter"):
        set_param(sc, "no_such_thing", 1.0)


def _grid(executor):
    return run_sweep(TEXT, "formation.toml", "w", [0.0, 0.1], [1, 2], executor,
                     overrides={"duration": 200.0})


def test_the_process_pool_and_a_local_dask_cluster_give_identical_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    with ProcessPoolExecutor(max_workers=2) as pool:
        local = _grid(pool)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, host="127.0.0.1") as cluster, \
            distributed.Client(cluster) as client:
        remote = _grid(client.get_executor())
    assert local == remote
    assert [r["w"] for r in local] == [0.0, 0.0, 0.1, 0.1]
    assert local[2]["E_d"] * 10 < local[0]["E_d"]
    path = write_csv(local, tmp_path / "sweep.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header[:2] == ["w", "seed"] and "E_d" in header and "E_phi" in header
