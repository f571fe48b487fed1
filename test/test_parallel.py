"""Per-aircraft work over forked processes (estimators/parallel.py): the same numbers as one
process, in the same order, for the parametric method and the CRLB."""
import numpy as np
import pytest

from radar_bias.estimators import EstimatorInput, make_estimator
from radar_bias.estimators.parallel import map_tasks, resolve_workers
from radar_bias.evaluation.bound import crlb
from radar_bias.evaluation.evaluation import make_method
from radar_bias.sim.scenario import load_scenario
from radar_bias.sim.simulation import simulate


def test_map_tasks_keeps_order_and_runs_closures():
    offset = np.arange(5.0)           # a closure over an array: inherited, not pickled
    got = map_tasks(lambda k: float(offset.sum()) + k * k, list(range(40)), workers=2,
                    min_tasks_per_worker=2)
    assert got == [10.0 + k * k for k in range(40)]
    assert map_tasks(lambda k: -k, [1, 2], workers=2) == [-1, -2]     # too few: in process


def test_workers_validated():
    assert resolve_workers(1) == 1 and resolve_workers(0) >= 1
    with pytest.raises(ValueError):
        resolve_workers(-1)
    with pytest.raises(ValueError):
        make_estimator("parametric", {"workers": -2})


def test_offline_default_uses_every_core_unless_told():
    assert make_method("parametric").config.workers == 0
    assert make_method("parametric", {"parametric.workers": 1}).config.workers == 1
    assert make_estimator("parametric", {}).config.workers == 1      # the node's default


def test_parametric_and_crlb_identical_with_two_workers():
    sc = simulate(load_scenario("config/scenarios/small.yaml"), seed=3)
    p = sc.plots
    data = EstimatorInput(sc.sites, p, p.truth_id)
    one = make_estimator("parametric", {"workers": 1}).estimate(data)
    two = make_estimator("parametric", {"workers": 2}).estimate(data)
    assert one.info["aircraft_used"] >= 16          # enough aircraft for two workers
    for a, b in zip(one.biases, two.biases):
        assert a.valid == b.valid
        np.testing.assert_array_equal(a.vector(), b.vector())
        np.testing.assert_array_equal(a.covariance, b.covariance)
    kw = dict(biases=sc.true_biases, chunk_plots=500)
    b1 = crlb(sc.sites, p, p.truth_id, workers=1, **kw)
    b2 = crlb(sc.sites, p, p.truth_id, workers=2, **kw)
    np.testing.assert_array_equal(b1.information, b2.information)
