"""Checkpoint/resume: a run interrupted after iteration k and resumed from its checkpoint ends
with exactly the result of the uninterrupted run (same seed). Also posterior files round-trip."""

import csv
import subprocess
import sys
import textwrap

import pytest
import torch

from purkinfer.errors import ConfigError
from purkinfer.infer import (
    BoxPrior,
    JointPrior,
    ParameterLayout,
    Posterior,
    Problem,
    RootSetPrior,
    make_sampler,
    run,
)

POS = torch.arange(15, dtype=torch.float64) * 2.0  # candidate positions (mm)
SENSORS = torch.linspace(-2, 30, 33, dtype=torch.float64)


def line_problem():
    """1-D "heart": activation at sensors = min over active roots of |x - root| / speed."""
    layout = ParameterLayout(("speed",), n_roots=15)
    prior = JointPrior(layout, BoxPrior([0.5], [2.0], names=("speed",)), RootSetPrior(15, 2, 6, 3.0, 1.0))

    def simulate(theta):
        speed, roots = theta[:, :1], theta[:, 1:] > 0.5
        dist = (SENSORS[None, :, None] - POS[None, None, :]).abs()
        dist = torch.where(roots[:, None, :], dist, torch.full_like(dist, 1e9))
        return dist.min(-1).values / speed

    true = torch.zeros(1, 16, dtype=torch.float64)
    true[0, 0] = 1.2
    true[0, 1 + torch.tensor([2, 7, 11])] = 1.0
    target = simulate(true)
    neighbours = [[j for j in (i - 1, i + 1) if 0 <= j < 15] for i in range(15)]
    return Problem(prior, simulate, lambda t: ((t - target) ** 2).mean(1).sqrt(), root_neighbours=neighbours, name="line"), true


class Interrupt(Exception):
    pass


@pytest.mark.parametrize(
    "name,options",
    [
        ("smc-abc", {"particles": 120, "keep_fraction": 0.5, "max_mcmc_steps": 10}),
        ("abc-pmc", {"particles": 120}),
        ("rejection", {"particles": 50, "batch_size": 100}),
    ],
)
def test_resume_gives_exactly_the_uninterrupted_result(tmp_path, name, options):
    stop = {"max_iterations": 6}
    problem, _ = line_problem()
    full = run(problem, make_sampler(name, {**options, "stop": stop}), seed=4, progress="off")

    def bomb(state):
        if state["iteration"] == 3:
            raise Interrupt

    ckpt = tmp_path / "state.pt"
    with pytest.raises(Interrupt):
        run(
            line_problem()[0],
            make_sampler(name, {**options, "stop": stop}),
            seed=4,
            checkpoint=ckpt,
            progress="off",
            callback=bomb,
        )
    resumed = run(
        line_problem()[0], make_sampler(name, {**options, "stop": stop}), seed=4, checkpoint=ckpt, resume=True, progress="off"
    )
    assert torch.equal(full.theta, resumed.theta)
    assert torch.equal(full.discrepancy, resumed.discrepancy)
    assert torch.equal(full.weights, resumed.weights)
    assert full.simulations == resumed.simulations and full.iterations == resumed.iterations == 6
    strip = [{k: v for k, v in h.items() if k != "wall_time_s"} for h in full.history]
    assert strip == [{k: v for k, v in h.items() if k != "wall_time_s"} for h in resumed.history]


def test_resume_after_process_is_killed(tmp_path):
    """Kill a real process (SIGKILL) while it runs; the atomic checkpoint resumes exactly."""
    ckpt = tmp_path / "state.pt"
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(__file__.rsplit("/", 1)[0])!r})
        from test_infer_checkpoint import line_problem
        from purkinfer.infer import make_sampler, run
        def die(state):
            if state["iteration"] == 2:
                os.kill(os.getpid(), signal.SIGKILL)
        run(line_problem()[0], make_sampler("smc-abc", {{"particles": 80, "max_mcmc_steps": 5,
            "stop": {{"max_iterations": 5}}}}), seed=9, checkpoint={str(ckpt)!r},
            progress="off", callback=die)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, check=False)
    assert proc.returncode == -9, proc.stderr.decode()
    sampler = {"particles": 80, "max_mcmc_steps": 5, "stop": {"max_iterations": 5}}
    resumed = run(line_problem()[0], make_sampler("smc-abc", sampler), seed=9, checkpoint=ckpt, resume=True, progress="off")
    full = run(line_problem()[0], make_sampler("smc-abc", sampler), seed=9, progress="off")
    assert torch.equal(full.theta, resumed.theta)
    assert torch.equal(full.discrepancy, resumed.discrepancy)


def test_resume_refuses_other_settings(tmp_path):
    ckpt = tmp_path / "state.pt"
    run(
        line_problem()[0],
        make_sampler("smc-abc", {"particles": 40, "stop": {"max_iterations": 1}}),
        seed=1,
        checkpoint=ckpt,
        progress="off",
    )
    with pytest.raises(ConfigError, match="seed"):
        run(
            line_problem()[0],
            make_sampler("smc-abc", {"particles": 40, "stop": {"max_iterations": 1}}),
            seed=2,
            checkpoint=ckpt,
            resume=True,
            progress="off",
        )


def test_smc_abc_recovers_roots_on_line_problem_and_posterior_round_trips(tmp_path):
    problem, _ = line_problem()
    post = run(
        problem,
        make_sampler(
            "smc-abc", {"particles": 200, "max_mcmc_steps": 20, "stop": {"target_discrepancy": 1e-9, "max_iterations": 40}}
        ),
        seed=3,
        progress="off",
    )
    best = post.best_index()
    assert post.discrepancy[best] < 0.05
    assert set(post.root_nodes_of(best).tolist()) == {2, 7, 11}
    assert abs(float(post.continuous[best, 0]) - 1.2) < 0.02
    post.candidate_nodes = (POS * 10).long().numpy()  # pretend mesh node ids
    post.candidate_times = POS.numpy() / 4
    post.save(tmp_path)
    back = Posterior.load(tmp_path)
    assert torch.equal(back.theta, post.theta) and back.history == post.history
    with open(tmp_path / "posterior.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["discrepancy", "speed", "roots", "root_times_ms", "weight"]
    r = rows[best]
    assert sorted(int(x) for x in r["roots"].split()) == [40, 140, 220]
    assert sorted(float(x) for x in r["root_times_ms"].split()) == [1.0, 3.5, 5.5]
    assert float(r["speed"]) == float(post.continuous[best, 0])


def test_to_arviz(tmp_path):
    az = pytest.importorskip("arviz")
    problem, _ = line_problem()
    post = run(
        problem,
        make_sampler("rejection", {"particles": 20, "batch_size": 40, "stop": {"max_iterations": 1}}),
        seed=0,
        progress="off",
    )
    idata = post.to_arviz()
    assert isinstance(idata, az.InferenceData)
    assert idata.posterior["speed"].shape == (1, 20)
    assert idata.posterior["roots"].shape == (1, 20, 15)
