"""What a user meets first: the simulate -> infer round trip, one clear line for every mistake,
degenerate runs that stop, work that is never lost or silently redone, safe checkpoints."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from job_recipes import RESUMABLE_RECIPE

from purkinfer.errors import InputFileError, OutputError, SimulationError
from purkinfer.pipeline.outputs import atomic, output_folder

HEART = "synthetic:4"


def infer_args(root, out, target: str = "ecg.csv") -> list[str]:
    """``purkinfer infer`` of the round trip's recipe on its simulated ``target`` into ``out``."""
    return ["infer", HEART, "--recipe", str(root / "recipe.toml"), "--target-ecg", str(root / "sim" / target),
            "--out", str(out), "--progress", "off"]  # fmt: skip


def cli(*args):
    """Run the installed CLI in a subprocess: (exit code, stdout, stderr)."""
    res = subprocess.run([sys.executable, "-m", "purkinfer.cli", *args], check=False, capture_output=True, text=True, timeout=900)
    return res.returncode, res.stdout, res.stderr


def one_line_error(code, err, *needles):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("purkinfer ")]
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    """simulate from known parameters, then infer from the written ecg.csv (QRS + flat tail)."""
    from purkinfer.conduction import PurkinjeSystem
    from purkinfer.pipeline import load_conduction
    from purkinfer.subjects import load_subject

    root = tmp_path_factory.mktemp("roundtrip")
    heart = load_subject(HEART).heart
    pk200 = load_conduction("pk200")
    system = PurkinjeSystem.from_config(heart, pk200)
    lv = np.flatnonzero(system.candidate_ventricle == 0)
    rv = np.flatnonzero(system.candidate_ventricle == 1)
    pick = [lv[len(lv) // 3], lv[2 * len(lv) // 3], rv[len(rv) // 2]]
    times = system.root_times(pk200)
    truth = {
        "speeds": {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05},
        "roots": [{"node": int(system.candidates[k]), "time": float(times[k])} for k in pick],
    }
    (root / "truth.json").write_text(json.dumps(truth))
    code, _, err = cli("simulate", HEART, "--params", str(root / "truth.json"), "--out", str(root / "sim"))
    assert code == 0, err
    (root / "recipe.toml").write_text(RESUMABLE_RECIPE.format(budget=1500))
    code, _, err = cli(*infer_args(root, root / "run"))
    assert code == 0, err
    return root, truth, heart, err


def test_simulate_says_where_the_qrs_ends(round_trip):
    root = round_trip[0]
    s = json.loads((root / "sim" / "summary.json").read_text())
    full = np.loadtxt(root / "sim" / "ecg.csv", delimiter=",", skiprows=1)
    qrs = np.loadtxt(root / "sim" / "qrs.csv", delimiter=",", skiprows=1)
    assert s["window_ms"] == 200.0 and len(full) == 200
    assert len(qrs) == s["qrs_end_sample"] == round(s["qrs_duration_ms"]) + 1 < len(full)
    np.testing.assert_array_equal(qrs, full[: len(qrs)])


def test_round_trip_crops_the_flat_tail_and_recovers_the_truth(round_trip):
    root, truth, heart, err = round_trip
    s = json.loads((root / "run" / "summary.json").read_text())
    sim = json.loads((root / "sim" / "summary.json").read_text())
    assert s["target_samples_given"] == 200
    # the target is cut where the simulated QRS ends (within the flat-tail tolerance)
    assert abs(s["target_cropped_to_ms"] - sim["qrs_duration_ms"]) <= 3.0
    assert s["resampled_from_hz"] is None and s["leads_fitted"] == sim["leads"]
    assert s["best_pcc"] > 0.9
    nodes = heart.nodes
    true = nodes[[r["node"] for r in truth["roots"]]]
    found = nodes[s["best_roots"]]
    miss = np.linalg.norm(true[:, None] - found[None], axis=-1).min(1)
    assert miss.mean() < 15.0, miss
    assert "starting a fresh run" in err


def test_a_rerun_into_a_finished_folder_is_refused_unless_asked(round_trip):
    root = round_trip[0]
    args = infer_args(root, root / "run")
    before = (root / "run" / "posterior.csv").read_bytes()
    code, _, err = cli(*args)
    one_line_error(code, err, str(root / "run"), "--overwrite", "--resume")
    assert (root / "run" / "posterior.csv").read_bytes() == before
    code, _, err = cli(*args, "--resume")  # a finished run resumes to the same result
    assert code == 0 and "resuming" in err and "at iteration" in err, err
    assert (root / "run" / "posterior.csv").read_bytes() == before


def test_resume_with_nothing_to_resume_says_so(tmp_path, round_trip):
    root = round_trip[0]
    code, _, err = cli(*infer_args(root, tmp_path / "new", target="qrs.csv"), "--resume")
    assert code == 0, err
    assert "nothing to resume" in err and "starting a fresh run" in err
    # qrs.csv (cut by simulate) and ecg.csv (cut here at its flat tail) are the same QRS
    a = json.loads((tmp_path / "new" / "summary.json").read_text())
    b = json.loads((root / "run" / "summary.json").read_text())
    assert a["target_samples_given"] < b["target_samples_given"] == 200
    assert abs(a["target_cropped_to_ms"] - b["target_cropped_to_ms"]) <= 1.0


@pytest.mark.parametrize("command", ["purkinje", "simulate", "infer", "demo"])
def test_an_out_that_is_a_file_is_one_clear_line(tmp_path, command):
    blocker = tmp_path / "taken"
    blocker.write_text("x")
    params = tmp_path / "p.json"
    params.write_text(
        json.dumps(
            {
                "speeds": {"fibre": 0.6, "sheet": 0.4, "normal": 0.4, "endo_dense": 1.5, "endo_sparse": 1.0},
                "roots": [{"node": 0, "time": 0.0}],
            }
        )
    )
    extra = {
        "purkinje": ["synthetic:4"],
        "simulate": ["synthetic:4", "--params", str(params)],
        "infer": ["synthetic:4"],
        "demo": [],
    }[command]
    code, _, err = cli(command, *extra, "--out", str(blocker))
    one_line_error(code, err, str(blocker), "is a file")


def test_export_to_a_folder_or_unwritable_place_is_one_clear_line(tmp_path):
    code, _, err = cli("export", "synthetic:4", str(tmp_path))
    one_line_error(code, err, str(tmp_path), "is a folder")
    code, _, err = cli("export", "synthetic:4", "/sys/purkinfer-test/heart.vtu")
    one_line_error(code, err, "/sys/purkinfer-test", "cannot")


def test_an_unwritable_out_is_refused_before_any_work(tmp_path):
    code, _, err = cli("infer", "synthetic:4", "--out", "/sys/purkinfer-test")
    one_line_error(code, err, "/sys/purkinfer-test", "cannot")
    with pytest.raises(OutputError, match="cannot"):
        output_folder("/proc/self/purkinfer-test")


def test_a_bad_discrepancy_name_fails_before_the_subject_loads(tmp_path):
    recipe = tmp_path / "r.toml"
    recipe.write_text('[discrepancy]\nname = "sofdtw"\n')
    out = tmp_path / "never"
    code, _, err = cli("infer", "no-such-subject", "--recipe", str(recipe), "--out", str(out))
    one_line_error(code, err, str(recipe), "discrepancy.name", "sofdtw")
    assert not out.exists()  # nothing was created either


def test_an_unmatchable_target_stops_within_one_iteration():
    """Every particle infinite (e.g. a target whose time axis does not fit the window): the
    run stops after the initial population with an error, instead of iterating with eps = inf."""
    from purkinfer.infer import SMCABC, BoxPrior, JointPrior, ParameterLayout, Problem, run

    calls = []

    def simulate(theta):
        calls.append(theta.shape[0])
        return theta

    layout = ParameterLayout(("a",))
    problem = Problem(JointPrior(layout, BoxPrior([0.0], [1.0])), simulate, lambda x: torch.full((x.shape[0],), torch.inf))
    with pytest.raises(SimulationError, match="non-finite discrepancy"):
        run(problem, SMCABC(particles=16, stop={"max_simulations": 10**6}), seed=0)
    assert sum(calls) == 16  # the initial population only
    flat = Problem(JointPrior(layout, BoxPrior([0.0], [1.0])), simulate, lambda x: torch.zeros(x.shape[0]))
    with pytest.raises(SimulationError, match="same discrepancy"):
        run(flat, SMCABC(particles=16, stop={"max_simulations": 10**6}), seed=0)


def test_a_few_non_finite_particles_are_dropped_and_counted():
    from purkinfer.infer import SMCABC, BoxPrior, JointPrior, ParameterLayout, Problem, run

    layout = ParameterLayout(("a",))
    d = lambda x: torch.where(x[:, 0] > 0.9, torch.inf, (x[:, 0] - 0.5).abs())
    problem = Problem(JointPrior(layout, BoxPrior([0.0], [1.0])), lambda t: t, d)
    post = run(problem, SMCABC(particles=200, stop={"max_iterations": 3}), seed=0)
    assert 5 < post.non_finite_initial < 40  # ~10 % of 200 draws from U(0, 1)
    assert torch.isfinite(post.discrepancy).all()


def test_a_pickled_checkpoint_is_refused(tmp_path):
    """A checkpoint carrying a pickled object (which could run code when opened) is refused."""
    from fractions import Fraction

    from purkinfer.infer.checkpoint import FORMAT, load_checkpoint

    path = tmp_path / "checkpoint.pt"
    torch.save({"format": FORMAT, "state": Fraction(1, 3)}, path)  # any non-tensor class instance
    with pytest.raises(InputFileError, match="refused"):
        load_checkpoint(path)


def test_atomic_writes_leave_the_old_file_on_failure(tmp_path):
    path = tmp_path / "summary.json"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash while writing")
    assert path.read_text() == "old" and list(tmp_path.iterdir()) == [path]


def test_atomic_writes_get_the_permissions_open_gives(tmp_path):
    from purkinfer.pipeline.outputs import write_json

    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what open() gives under this process's umask
    write_json(tmp_path / "summary.json", {"a": 1})
    assert (tmp_path / "summary.json").stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


@pytest.fixture(scope="module")
def small_subject(synthetic_subject):
    from purkinfer.forward import Activation
    from purkinfer.pipeline.simulate import simulated_qrs

    subject = synthetic_subject
    heart = subject.heart
    truth = Activation(
        {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05},
        [np.flatnonzero(heart.lv_endocardium)[5], np.flatnonzero(heart.rv_endocardium)[5]],
        [0.0, 4.0],
    )
    return subject, simulated_qrs(heart, truth)


@pytest.mark.parametrize("recipe", ["quick", "smc-abc", "rejection", "abc-pmc", "smc-mala", "lbbb", "electrodes"])
def test_each_shipped_recipe_is_byte_reproducible(tmp_path, small_subject, recipe):
    from purkinfer.pipeline import infer, load_recipe

    subject, target = small_subject
    r = load_recipe(recipe)
    n = int(r.sampler_options.get("particles", 512))
    stop = {"max_simulations": n + 1}  # the initial population and one iteration
    for name in ("a", "b"):
        infer(subject, r, target=target, seed=5, out=tmp_path / name, stop=stop, progress="off")
    assert (tmp_path / "a" / "posterior.csv").read_bytes() == (tmp_path / "b" / "posterior.csv").read_bytes()


def test_a_wide_qrs_is_never_truncated(small_subject):
    """A 170 ms target: an explicit 150 ms window is an error naming the recipe field; without
    one the window follows the target and the discrepancy sees the whole QRS."""
    from purkinfer.errors import ConfigError
    from purkinfer.pipeline import HeartProblem, load_conduction
    from purkinfer.pipeline.recipes import Recipe
    from purkinfer.pipeline.targets import prepare_target
    from purkinfer.signals import ECG

    subject, _ = small_subject
    t = np.arange(170.0)
    data = np.stack([np.sin(2 * np.pi * (k + 1) * t / 170.0) * np.hanning(170) for k in range(8)])[None]
    data[..., -1] += 0.05  # not flat at its end
    wide = ECG(data, ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6"), 1000.0, "wide.csv")
    target, report = prepare_target(wide)
    assert report["qrs_duration_target_ms"] == 170.0 and target.samples == 170
    pk200 = load_conduction("pk200")
    explicit = Recipe.from_dict({"simulator": {"duration_ms": 150.0}}, "lbbb.toml")
    with pytest.raises(ConfigError, match=r"lbbb.toml: field 'simulator.duration_ms'.*170 ms"):
        HeartProblem(subject.heart, target, explicit, pk200)
    problem = HeartProblem(subject.heart, target, Recipe.from_dict({}, "default.toml"), pk200)
    assert problem.simulator.duration_ms >= 170 + 50
    assert problem.metric.target.shape[-1] == 170  # the discrepancy compares the whole QRS


def test_a_200_hz_target_is_resampled_explicitly(small_subject):
    from purkinfer.pipeline.targets import prepare_target
    from purkinfer.signals import ECG

    _, target = small_subject
    x = np.asarray(target.data)
    low = ECG(x[..., ::5], target.leads, 200.0, "low.csv")
    back, report = prepare_target(low)
    assert report["resampled_from_hz"] == 200.0 and back.sampling_hz == 1000.0
    n = min(back.samples, target.samples) - 10
    err = np.abs(np.asarray(back.data)[..., :n] - x[..., :n]).max() / np.abs(x).max()
    assert err < 0.1  # band-limited QRS, recovered from every 5th sample


def test_kill_9_then_resume_gives_the_uninterrupted_result(tmp_path, round_trip):
    """A `purkinfer infer` killed with SIGKILL after a checkpointed iteration and resumed ends
    byte-identical to the uninterrupted run of the round-trip fixture."""
    import signal
    import time

    from purkinfer.infer.checkpoint import load_checkpoint

    root = round_trip[0]
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "purkinfer.cli", *infer_args(root, out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = out / "checkpoint.pt"
    deadline = time.time() + 600
    while time.time() < deadline and proc.poll() is None:
        if ckpt.is_file():
            try:
                if load_checkpoint(ckpt)["state"]["iteration"] >= 1:
                    break
            except InputFileError:
                pass  # caught mid-rename: look again
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.skip("the run finished before it could be killed")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "summary.json").exists()
    code, _, err = cli(*args[3:], "--resume")
    assert code == 0 and "resuming" in err, err
    assert (out / "posterior.csv").read_bytes() == (root / "run" / "posterior.csv").read_bytes()


@pytest.mark.parametrize("source", ["lat", "posterior"])
def test_purkinje_full_from_a_lat_map_or_an_inference(tmp_path, round_trip, source):
    """`purkinfer purkinje --full` grows the full network towards a simulated activation map or
    an inference's best particle, and writes the files and statistics it promises."""
    from purkinfer.geometry.vtk_io import read_legacy_polydata

    root, truth = round_trip[:2]
    roots = tmp_path / "roots.json"
    roots.write_text(json.dumps({"roots": truth["roots"]}))
    extra = (
        ["--roots", str(roots), "--lat", str(root / "sim" / "activation.vtu")]
        if source == "lat"
        else ["--posterior", str(root / "run")]
    )
    code, _, err = cli("purkinje", HEART, "--config", "pk200", "--full", *extra, "--out", str(tmp_path / "net"))
    assert code == 0, err
    s = json.loads((tmp_path / "net" / "summary.json").read_text())
    for key in (
        "pmj_candidates",
        "pmj_connected",
        "pmj_within_threshold_fraction",
        "pmj_lat_error_ms",
        "pmj_density_per_mm2",
        "full_length_mm",
        "branches",
        "wall_time_s",
    ):
        assert key in s, key
    assert set(s["pmj_density_per_mm2"]) == {"lv_dense", "lv_sparse", "rv_dense", "rv_sparse"}
    assert 0 < s["pmj_connected"] <= s["pmj_candidates"] and s["full_length_mm"] > s["network_length_mm"]
    expected_roots = (
        [r["node"] for r in truth["roots"]]
        if source == "lat"
        else json.loads((root / "run" / "summary.json").read_text())["best_roots"]
    )
    assert sorted(s["roots"]) == sorted(expected_roots)
    pmj = read_legacy_polydata(tmp_path / "net" / "monoalg3d_pmjs.vtk")
    assert len(pmj.vertices) >= s["pmj_connected"]  # PMJs, in µm
    assert np.abs(pmj.points).max() > 1000.0
    for name in ("full_network.vtp", "full_network.txt", "monoalg3d_network.vtk", "network.vtp"):
        assert (tmp_path / "net" / name).is_file(), name


def test_purkinje_full_needs_one_lat_source(tmp_path):
    code, _, err = cli("purkinje", HEART, "--full", "--out", str(tmp_path / "x"))
    one_line_error(code, err, "--lat/--posterior", "exactly one")
