"""Simulation batches of one inference on Dask workers (purkinfer.pipeline.distributed) and the
engine's ``map_batches`` hook it plugs into. Truth: the same run in-process (same seed), which
must give a bit-identical posterior; the heart must reach each worker once; a failure on a
worker must surface here as a clear error."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
import torch

from purkinfer.errors import ConfigError, SimulationError
from purkinfer.infer import BoxPrior, JointPrior, ParameterLayout, Problem, RootSetPrior, make_sampler, run
from purkinfer.infer.problem import in_process

TARGET = torch.tensor([0.3, -0.5], dtype=torch.float64)


# ------------------------------------------------------------------------------ a toy problem
def simulate(theta):
    """Deterministic toy simulator: the two continuous columns plus the root count / 10."""
    return theta[:, :2] + theta[:, 2:].sum(1, keepdim=True) / 10.0


def distance(x):
    return (x - TARGET).norm(dim=1)


def toy(**kw):
    layout = ParameterLayout(("a", "b"), 4)
    prior = JointPrior(
        layout,
        BoxPrior([-2.0, -2.0], [2.0, 2.0], names=layout.continuous),
        RootSetPrior(4, count_min=1, count_max=3, count_mean=2.0, count_std=1.0),
    )
    return Problem(prior, simulate, distance, batch_size=5, name="toy", **kw)


class Elsewhere:
    """A mapper that runs each chunk on a pickled copy of ``fn`` (as a remote worker would), in
    reverse order, and returns the results in chunk order."""

    def __init__(self):
        self.calls = []

    def __call__(self, fn, chunks):
        self.calls.append([len(c) for c in chunks])
        remote = pickle.loads(pickle.dumps(fn))
        return [remote(c) for c in chunks[::-1]][::-1]


SMC = {"particles": 24, "keep_fraction": 0.5, "max_mcmc_steps": 3, "stop": {"max_simulations": 300}}


def test_mapped_batches_give_the_in_process_posterior():
    here = run(toy(), make_sampler("smc-abc", SMC), seed=3, progress="off")
    mapper = Elsewhere()
    there = run(toy(map_batches=mapper), make_sampler("smc-abc", SMC), seed=3, progress="off")
    assert torch.equal(here.theta, there.theta) and torch.equal(here.weights, there.weights)
    assert torch.equal(here.discrepancy, there.discrepancy)
    assert mapper.calls and mapper.calls[0] == [5, 5, 5, 5, 4]  # batch_size chunks of 24
    assert here.simulations == there.simulations


def test_mapped_gradients_equal_in_process_ones():
    here, there = toy(differentiable=True), toy(differentiable=True, map_batches=Elsewhere())
    theta = here.prior.sample((12,), generator=torch.Generator().manual_seed(0))
    (d0, g0), (d1, g1) = here.discrepancies_and_grad(theta), there.discrepancies_and_grad(theta)
    assert torch.equal(d0, d1) and torch.equal(g0, g1) and g0.shape == (12, 2)
    analytic = (simulate(theta) - TARGET) / distance(simulate(theta))[:, None]  # d|x - y| / dx
    torch.testing.assert_close(g0, analytic)


def test_hook_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"toy.*map_batches.*callable"):
        toy(map_batches=3)
    problem = toy(map_batches=lambda fn, chunks: [fn(c) for c in chunks][:-1])
    with pytest.raises(SimulationError, match=r"map_batches.*expected 2 results"):
        problem.discrepancies(problem.prior.sample((7,), generator=torch.Generator().manual_seed(0)))
    layout = ParameterLayout(("a",))
    prior = JointPrior(layout, BoxPrior([0.0], [1.0], names=layout.continuous))
    with pytest.raises(ConfigError, match=r"map_batches.*generator"):
        Problem(prior, lambda t, generator=None: t, lambda x: x[:, 0], map_batches=Elsewhere())


def test_a_shipped_problem_maps_in_process():
    problem = toy(map_batches=Elsewhere())
    copy = pickle.loads(pickle.dumps(problem))
    assert copy.map_batches is in_process and problem.map_batches is not in_process


def test_a_heart_pickles_as_the_same_immutable_heart(synthetic_heart):
    from types import MappingProxyType

    heart = synthetic_heart
    copy = pickle.loads(pickle.dumps(heart))
    for name in ("nodes", "fibre", "ab", "lv_endocardium", "tetrahedra"):
        assert np.array_equal(getattr(copy, name), getattr(heart, name))
        assert not getattr(copy, name).flags.writeable
    assert isinstance(copy.electrodes, MappingProxyType)
    assert {k: v.tolist() for k, v in copy.electrodes.items()} == {k: v.tolist() for k, v in heart.electrodes.items()}
    with pytest.raises(AttributeError):
        copy.name = "other"


# ------------------------------------------------------------------------------ on Dask
@pytest.fixture(scope="module")
def client():
    pytest.importorskip("distributed", reason="Dask batches need distributed (pip install -e '.[dist]')")
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50) as cluster,
        Client(cluster) as c,
    ):
        yield c


@pytest.fixture(scope="module")
def case(tmp_path_factory, tiny_recipe, synthetic_subject, synthetic_truth):
    """(subject, tiny recipe, its folder, target ECG, the in-process result)."""
    from purkinfer.pipeline import infer, load_recipe, simulated_qrs
    from purkinfer.signals import ECG

    root = tmp_path_factory.mktemp("batches")
    (root / "tiny.toml").write_text(tiny_recipe(40, batch_size=3))
    simulated_qrs(synthetic_subject.heart, synthetic_truth).to_csv(root / "target.csv")
    target = ECG.from_csv(root / "target.csv")  # what the CLI reads
    recipe = load_recipe(root / "tiny.toml")
    here = infer(synthetic_subject, recipe, "pk200", target=target, seed=1, progress="off")
    return synthetic_subject, recipe, root, target, here


def worker_loads(client):
    from purkinfer.pipeline import distributed

    return client.run(distributed.loads)


def assert_same_posterior(p, q):
    assert p.iterations >= 2 and p.simulations == q.simulations >= 40
    assert torch.equal(p.theta, q.theta) and torch.equal(p.weights, q.weights)
    assert torch.equal(p.discrepancy, q.discrepancy) and p.tolerance == q.tolerance


def test_dask_batches_give_the_in_process_posterior_and_ship_the_heart_once(client, case, monkeypatch):
    from purkinfer.pipeline import infer

    subject, recipe, _, target, here = case
    before = worker_loads(client)
    scatters = []
    real = client.scatter
    monkeypatch.setattr(client, "scatter", lambda *a, **k: scatters.append(k) or real(*a, **k))
    there = infer(subject, recipe, "pk200", target=target, seed=1, client=client, progress="off")
    monkeypatch.undo()
    assert_same_posterior(here.posterior, there.posterior)
    assert here.summary["best_pcc"] == there.summary["best_pcc"]
    assert len(scatters) == 1 and scatters[0]["broadcast"] is True  # over every iteration
    after = worker_loads(client)
    assert {w: after[w] - before[w] for w in after} == {w: 1 for w in after} and len(after) == 2
    assert there.problem.map_batches is in_process  # the result is not tied to the client


def test_infer_to_folder_on_a_scheduler_address(client, case, tmp_path):
    from purkinfer.infer import Posterior
    from purkinfer.pipeline.inference import infer_to_folder

    _, _, root, _, here = case
    summary = infer_to_folder(
        "synthetic:4",
        tmp_path / "run",
        target_ecg=str(root / "target.csv"),
        recipe=str(root / "tiny.toml"),
        conduction="pk200",
        seed=1,
        progress="off",
        scheduler=client.scheduler.address,
    )
    assert_same_posterior(here.posterior, Posterior.load(tmp_path / "run"))
    assert summary["best_roots"] == here.summary["best_roots"]


def fails_on_workers(theta):
    if os.environ.get("PURKINFER_TEST_PARENT") != str(os.getpid()):
        raise ValueError("simulator exploded on the worker")
    return simulate(theta)


def test_a_worker_error_surfaces_clearly(client, monkeypatch):
    from purkinfer.pipeline.distributed import dask_batches

    monkeypatch.setenv("PURKINFER_TEST_PARENT", str(os.getpid()))
    problem = toy(map_batches=dask_batches(client))
    problem._simulate = fails_on_workers
    theta = problem.prior.sample((6,), generator=torch.Generator().manual_seed(0))
    with pytest.raises(
        SimulationError,
        match=r"toy.*map_batches.*Dask worker.*ValueError: simulator "
        r"exploded on the worker",
    ):
        problem.discrepancies(theta)
    assert problem.simulations == 0


def test_scheduler_and_client_errors_name_the_field():
    from purkinfer.pipeline.distributed import batch_client, dask_batches

    with pytest.raises(ConfigError, match=r"--scheduler.*slurm.*\[cluster\]"), batch_client("slurm"):
        pass
    with pytest.raises(ConfigError, match=r"client.*distributed.Client.*str"):
        dask_batches("tcp://nowhere:8786")
    with batch_client(None) as c:
        assert c is None
