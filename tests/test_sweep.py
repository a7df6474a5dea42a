"""Sweeps on a task engine (issue 35): ``ja.sweep(..., executor=...)`` on a process pool, on a real Dask
``LocalCluster`` and on a real local Ray instance equals the single runs; a sweep killed part-way and run again
loses no finished scenario and flies no recorded trial again; the default mode on a CPU is the loop."""

import collections
import concurrent.futures
import multiprocessing
from concurrent.futures.process import BrokenProcessPool

import numpy as np
import pytest

import jaxrl_approx as ja

BUDGET = 4
MASSES = (1.1, 1.3, 1.2)


def scenarios(n=2):
    base = ja.Scenario.default()
    return [base.variant(true_craft={"mass_kg": m}, name=f"mass {m}") for m in MASSES[:n]]


@pytest.fixture(scope="module")
def singles():
    """The single runs (this process compiles them: a worker process loads them from the test run's cache)."""
    return [ja.learn(sc.problem(), sc.real_system(), budget=BUDGET, progress=False) for sc in scenarios(3)]


def assert_equals_singles(table, singles):
    for i, single in enumerate(singles):
        assert table["error"][i] is None, table["error"][i]
        assert table["trials"][i] == single.trials_used
        assert table["learned_cost"][i] == pytest.approx(single.cost, rel=1e-9)
        assert table["pi0_cost"][i] == pytest.approx(single.pi0_cost, rel=1e-9)
        assert table["stop_reason"][i] == single.stop_reason


class Refusing(concurrent.futures.Executor):
    """An executor that must not be asked for anything (every scenario is finished already)."""

    def submit(self, fn, /, *args, **kwargs):
        raise AssertionError(f"the sweep submitted work for {args[0]['config']['name']!r}, which was finished")


@pytest.mark.slow
def test_process_pool_of_spawned_workers_equals_single_runs_and_a_rerun_skips_every_scenario(singles, tmp_path):
    out = tmp_path / "sweep"
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        table = ja.sweep(scenarios(), budget=BUDGET, executor=pool, out=out, progress=False)
    assert_equals_singles(table, singles[:2])
    for i, single in enumerate(singles[:2]):  # the result came back from the worker whole
        np.testing.assert_allclose([t.cost for t in table["result"][i].trials], [t.cost for t in single.trials],
                                   rtol=1e-9)
        assert (out / f"00{i}-mass_{MASSES[i]}" / "row.json").is_file()
        assert len(list((out / f"00{i}-mass_{MASSES[i]}" / "trials").glob("*.json"))) == single.trials_used
    again = ja.sweep(scenarios(), budget=BUDGET, executor=Refusing(), out=out, progress=False)
    assert_equals_singles(again, singles[:2])
    assert again["result"] == [None, None] and again["run_dir"] == table["run_dir"]


def test_dask_local_cluster_of_two_worker_processes_equals_single_runs(singles, tmp_path):
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        table = ja.sweep(scenarios(), budget=BUDGET, executor=client.get_executor(), out=tmp_path / "sweep",
                         progress=False)
        pids = client.run(lambda: __import__("os").getpid())
    assert len(set(pids.values())) == 2  # two worker processes, none of them this one
    assert_equals_singles(table, singles[:2])


#: A small local Ray instance for the tests: two CPUs, a small object store, no dashboard, quiet workers.
RAY = {"num_cpus": 2, "object_store_memory": 100 * 2**20, "log_to_driver": False}


def test_ray_local_instance_runs_each_scenario_as_a_task_and_equals_single_runs(singles, tmp_path):
    import os

    import ray

    with ja.pilots.RayExecutor(init=RAY) as executor:
        assert ray.is_initialized()
        table = ja.sweep(scenarios(), budget=BUDGET, executor=executor, out=tmp_path / "sweep", progress=False)
        worker = executor.submit(os.getpid).result()
    assert worker != os.getpid()  # the tasks ran in Ray's worker processes
    assert not ray.is_initialized()  # the executor started Ray, and stopped it at shutdown
    assert_equals_singles(table, singles[:2])
    assert all((tmp_path / "sweep" / f"00{i}-mass_{MASSES[i]}" / "row.json").is_file() for i in range(2))


def test_ray_tasks_raise_their_errors_a_dead_worker_and_a_cancelled_task_are_errors_not_hangs():
    import os
    import time

    import ray

    with ja.pilots.RayExecutor(init=RAY) as executor:
        with pytest.raises(ValueError, match="bad value"):
            executor.submit(int, "bad value").result(timeout=120)
        with pytest.raises(ray.exceptions.WorkerCrashedError):  # max_retries=0: not run again
            executor.submit(os._exit, 3).result(timeout=120)
        assert executor.submit(sum, [1, 2], start=3).result(timeout=120) == 6  # keyword arguments pass
        slow = executor.submit(time.sleep, 600)
        executor.shutdown(cancel_futures=True)
        with pytest.raises(ray.exceptions.TaskCancelledError):
            slow.result(timeout=120)
        with pytest.raises(RuntimeError, match="after shutdown"):
            executor.submit(os.getpid)
    assert not ray.is_initialized()


@pytest.mark.parametrize("kwargs, match", [({"num_cpus": 0}, "num_cpus must be a positive"),
                                           ({"num_cpus": True}, "num_cpus must be a positive"),
                                           ({"max_retries": 1.5}, "max_retries must be a count"),
                                           ({"max_retries": -2}, "max_retries must be a count"),
                                           ({"init": "local"}, "init must be a dict")])
def test_ray_executor_refuses_bad_settings_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ja.pilots.RayExecutor(**kwargs)


class Flights:
    """Counts the trials each scenario's real system flies; ``fail_after`` makes one scenario's system raise
    once it has flown that many (a sweep killed part-way)."""

    def __init__(self, monkeypatch):
        self.flown, self.names, self.fail = collections.Counter(), {}, None
        real_system, run = ja.Scenario.real_system, ja.JaxSystem.run

        def make(scenario, *args, **kwargs):
            system = real_system(scenario, *args, **kwargs)
            self.names[id(system)] = scenario.name
            return system

        def counted(system, policies, keys=None):
            name = self.names.get(id(system))
            if self.fail is not None and name == self.fail[0] and self.flown[name] >= self.fail[1]:
                raise RuntimeError(f"killed after {self.flown[name]} trials")
            self.flown[name] += len(policies)
            return run(system, policies, keys)

        monkeypatch.setattr(ja.Scenario, "real_system", make)
        monkeypatch.setattr(ja.JaxSystem, "run", counted)


@pytest.mark.parametrize("make_executor", [None, lambda: concurrent.futures.ThreadPoolExecutor(1)],
                         ids=["loop", "executor"])
def test_a_killed_sweep_rerun_loses_no_finished_scenario_and_flies_no_recorded_trial_again(
        singles, tmp_path, monkeypatch, make_executor):
    flights, out = Flights(monkeypatch), tmp_path / "sweep"

    def run():
        executor = None if make_executor is None else make_executor()
        try:
            return ja.sweep(scenarios(3), budget=BUDGET, executor=executor, out=out, progress=False)
        finally:
            if executor is not None:
                executor.shutdown()

    flights.fail = ("mass 1.3", 2)
    first = run()
    assert first["error"][1] == "RuntimeError: killed after 2 trials" and first["stop_reason"][1] == "error"
    assert np.isnan(first["learned_cost"][1]) and first["result"][1] is None
    assert not (out / "001-mass_1.3" / "row.json").exists()  # not finished: learned again next time
    recorded = len(list((out / "001-mass_1.3" / "trials").glob("*.json")))
    assert recorded == flights.flown["mass 1.3"] == 2
    assert_equals_singles({c: [v[0], v[2]] for c, v in first.items()}, [singles[0], singles[2]])  # the others finished
    row = out / "002-mass_1.2" / "row.json"  # an edited row (its checksum fails): learned again from its trials
    row.write_text(row.read_text().replace('"trials": 4', '"trials": 3'))
    flown_first = dict(flights.flown)
    flights.fail = None
    second = run()
    assert_equals_singles(second, singles)
    new = {name: flights.flown[name] - flown_first[name] for name in flown_first}
    assert new == {"mass 1.1": 0, "mass 1.3": singles[1].trials_used - recorded, "mass 1.2": 0}
    assert second["result"][1].trials_used == singles[1].trials_used and second["result"][0] is None
    assert second["result"][2].trials_used == singles[2].trials_used == 4  # resumed: every trial replayed


def test_a_lost_task_is_a_row_with_its_error():
    sc = scenarios(1)[0]

    class Lost(concurrent.futures.Executor):
        def submit(self, fn, /, *args, **kwargs):
            future = concurrent.futures.Future()
            future.set_exception(BrokenProcessPool("a worker died"))
            return future

    table = ja.sweep([sc], budget=BUDGET, executor=Lost(), progress=False)
    assert table["error"] == ["BrokenProcessPool: a worker died"] and table["stop_reason"] == ["error"]


def test_the_default_mode_is_the_loop_on_a_cpu_and_bad_modes_are_refused():
    assert ja.pilots.default_sweep_mode() == "serial" and ja.pilots.default_sweep_mode(Refusing()) == "executor"
    sc = scenarios(1)
    with pytest.raises(ValueError, match="mode must be one of"):
        ja.sweep(sc, mode="vmap")
    with pytest.raises(ValueError, match="needs executor="):
        ja.sweep(sc, mode="executor")
    with pytest.raises(TypeError, match="concurrent.futures.Executor"):
        ja.sweep(sc, executor=4)
    with pytest.raises(ValueError, match="leave it out"):
        ja.sweep(sc, executor=Refusing(), mode="lockstep")
