"""Electrode-position uncertainty (issue 16 item 4): per-particle lead fields of displaced
precordial electrodes, their parameters in the recipe, the heart problem and the activation JSON.

Independent truths: the fixed-electrode lead-field builder run on a heart whose electrodes were
moved (a second implementation of the Gima–Rudy weights, with a different gradient formula),
scipy's rotations, and the simulator built from scratch on the moved heart.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from purkinfer.config import tomllib
from purkinfer.errors import ConfigError
from purkinfer.forward import Activation, Simulator, lead_field
from purkinfer.forward.activation import ELECTRODE_PARAMS, MOVABLE_ELECTRODES, batch, electrode_batch
from purkinfer.forward.electrodes import MovingLeadField, electrode_offsets
from purkinfer.forward.lead_field import lsq_lead_field
from purkinfer.geometry.synthetic import synthetic_biventricle

ROOT = Path(__file__).resolve().parents[1]
SPEEDS = {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55, "endo_sparse": 1.05}
#: the known displacement of the synthetic targets (|t| = 15.6 mm, away from the heart in z)
SHIFT = {"electrode_dx_mm": 12.0, "electrode_dz_mm": -10.0}


@pytest.fixture(scope="module")
def heart():
    return synthetic_biventricle(4.0)


def moved_heart(heart, offsets):
    """The heart with V1..V6 moved by ``offsets`` (6, 3) mm (everything else as it was)."""
    el = dict(heart.electrodes)
    for name, d in zip(MOVABLE_ELECTRODES, np.asarray(offsets)):
        el[name] = np.asarray(el[name]) + d
    return dataclasses.replace(heart, electrodes=el)


def params(**values) -> torch.Tensor:
    """(1, len(ELECTRODE_PARAMS)) electrode parameters from names."""
    out = torch.zeros(1, len(ELECTRODE_PARAMS), dtype=torch.float64)
    for name, v in values.items():
        out[0, ELECTRODE_PARAMS.index(name)] = v
    return out


def truth_activation(heart, electrodes=None):
    roots = [int(np.flatnonzero(heart.lv_endocardium)[0]), int(np.flatnonzero(heart.rv_endocardium)[0])]
    return Activation(SPEEDS, roots, [0.0, 5.0], electrodes or {})


# ---------------------------------------------------------------------------- lead field
@pytest.mark.parametrize("method", ["p1", "lsq"])
def test_lead_rows_equal_the_fixed_builder_at_the_displaced_position(heart, method):
    rng = np.random.default_rng(3)
    offsets = rng.uniform(-20, 20, (2, 6, 3))
    moving = MovingLeadField(heart, MOVABLE_ELECTRODES, method=method)
    base = heart.electrode_positions(MOVABLE_ELECTRODES)
    rows = moving.lead_rows(torch.from_numpy(base + offsets)).numpy()
    for b in range(2):
        moved = moved_heart(heart, offsets[b])
        if method == "p1":
            ref = lead_field(moved, MOVABLE_ELECTRODES, method="p1")
        else:
            ref = lsq_lead_field(moved.nodes, moved.electrode_positions(MOVABLE_ELECTRODES), moved.node_volumes)
        scale = np.abs(ref).max()
        assert np.abs(rows[b] - ref).max() <= 1e-10 * scale


def test_binned_rows_compiled_and_torch_agree_with_the_fixed_builder(heart):
    """ΔL binned by LAT (compiled CPU pass, and the differentiable torch pass) equals the fixed
    builder's moved-minus-nominal weights binned by ecg_from_lat."""
    from purkinfer.forward import ecg_from_lat

    rng = np.random.default_rng(4)
    lat = torch.from_numpy(rng.uniform(-2, 90, (3, heart.n_nodes)).astype(np.float32))
    offsets = torch.from_numpy(rng.uniform(-15, 15, (3, 6, 3)))
    offsets[1] = 0.0  # an unmoved particle: exactly zero
    moving = MovingLeadField(heart, MOVABLE_ELECTRODES)
    compiled = moving.bins(lat, offsets, 100, 1.0)
    with torch.enable_grad():
        torch_bins = moving.bins(lat.clone().requires_grad_(True), offsets, 100, 1.0).detach()
    nominal = lead_field(heart, MOVABLE_ELECTRODES)
    for b in range(3):
        delta = lead_field(moved_heart(heart, offsets[b].numpy()), MOVABLE_ELECTRODES) - nominal
        ref = ecg_from_lat(torch.from_numpy(delta), lat[b : b + 1].double(), 100, 1.0)[0]  # (E, T)
        got = torch.cumsum(compiled[b, :100], 0).T
        scale = max(float(ref.abs().max()), 1e-300)
        assert float((got - ref).abs().max()) <= 1e-9 * scale
        assert float((torch.cumsum(torch_bins[b, :100], 0).T - ref).abs().max()) <= 1e-9 * scale
    assert torch.count_nonzero(compiled[1]) == 0


def test_offsets_follow_scipy_rotations(heart):
    from scipy.spatial.transform import Rotation

    base = heart.electrode_positions(MOVABLE_ELECTRODES)
    centre = heart.nodes.mean(axis=0)
    rot = np.array([4.0, -7.0, 2.5])
    shift = np.array([3.0, -1.0, 8.0])
    jitter = np.random.default_rng(0).uniform(-2, 2, (6, 3))
    values = dict(zip(("electrode_dx_mm", "electrode_dy_mm", "electrode_dz_mm"), shift))
    values.update(zip(("electrode_rx_deg", "electrode_ry_deg", "electrode_rz_deg"), rot))
    values.update(
        {
            f"electrode_{e}_{a}_mm": jitter[i, k]
            for i, e in enumerate(MOVABLE_ELECTRODES)
            for k, a in enumerate(("dx", "dy", "dz"))
        }
    )
    got = electrode_offsets(params(**values), base, centre, MOVABLE_ELECTRODES)[0].numpy()
    ref = Rotation.from_rotvec(np.deg2rad(rot)).apply(base - centre) + centre + shift + jitter - base
    assert np.abs(got - ref).max() < 1e-10
    sub = electrode_offsets(params(**values), base[[2, 4]], centre, ("V3", "V5"))[0].numpy()
    assert np.abs(sub - ref[[2, 4]]).max() < 1e-10
    zero = electrode_offsets(params(), base, centre, MOVABLE_ELECTRODES)
    assert torch.count_nonzero(zero) == 0


# ---------------------------------------------------------------------------- simulator
def test_displaced_simulation_equals_a_simulator_built_on_the_moved_heart(heart):
    act = truth_activation(heart)
    inputs = batch([act])
    sim = Simulator(heart, normalise=False)
    moved = sim.simulate(*inputs, params(electrode_dx_mm=12.0, electrode_dz_mm=-10.0, electrode_ry_deg=4.0))
    centre = heart.nodes.mean(axis=0)
    offsets = electrode_offsets(
        params(electrode_dx_mm=12.0, electrode_dz_mm=-10.0, electrode_ry_deg=4.0),
        heart.electrode_positions(MOVABLE_ELECTRODES),
        centre,
        MOVABLE_ELECTRODES,
    )
    rebuilt = Simulator(moved_heart(heart, offsets[0].numpy()), normalise=False).simulate(*inputs)
    a, b = moved.ecg.data.double(), rebuilt.ecg.data.double()
    assert float((a - b).abs().max()) <= 1e-5 * float(b.abs().max())  # float32 weights
    fixed = sim.simulate(*inputs)
    assert float((a - fixed.ecg.data).abs().max()) > 0.05 * float(b.abs().max())  # it did move


def test_ecg_gradient_in_the_electrode_parameters_matches_finite_differences(heart):
    """With autograd on, the moved part runs in torch: d(Σ ECG²)/d(shift, rotation) against central
    differences of the compiled path."""
    act = truth_activation(heart)
    inputs = batch([act])
    sim = Simulator(heart, normalise=False, duration_ms=100.0)
    p0 = params(electrode_dx_mm=6.0, electrode_dz_mm=-4.0, electrode_rx_deg=2.0)

    def loss(p):
        return sim.simulate(*inputs, p).ecg.data.double().square().sum()

    p = p0.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(loss(p), p)
    with torch.no_grad():
        for k, h in ((0, 0.05), (2, 0.05), (3, 0.05)):
            e = torch.zeros_like(p0)
            e[0, k] = h
            fd = (loss(p0 + e) - loss(p0 - e)) / (2 * h)
            assert abs(float(grad[0, k]) - float(fd)) <= 2e-3 * abs(float(fd)) + 1e-9, (k, grad[0, k], fd)


def test_jitter_is_inferred_only_for_electrodes_the_target_uses(heart):
    from purkinfer.pipeline import load_conduction, simulated_qrs
    from purkinfer.pipeline.heart_problem import HeartProblem

    recipe = quick_recipe(shift_mm=10, jitter_mm=3)
    target = simulated_qrs(heart, truth_activation(heart)).select(("I", "II", "V1", "V2"))
    problem = HeartProblem(heart, target, recipe, load_conduction("pk200", recipe))
    names = problem.layout.continuous[3:]
    assert names == ("electrode_dx_mm", "electrode_dy_mm", "electrode_dz_mm") + tuple(
        f"electrode_{e}_{a}_mm" for e in ("V1", "V2") for a in ("dx", "dy", "dz")
    )
    assert problem.simulator.ecg_operator.movable == ("V1", "V2")


def test_zero_displacement_reproduces_the_fixed_ecg_exactly(heart):
    acts = [truth_activation(heart), Activation(SPEEDS, [int(np.flatnonzero(heart.lv_endocardium)[7])], [0.0])]
    inputs = batch(acts)
    sim = Simulator(heart)
    fixed = sim.simulate(*inputs).ecg.data
    zero = sim.simulate(*inputs, torch.zeros(2, len(ELECTRODE_PARAMS))).ecg.data
    assert torch.equal(fixed, zero)


def test_activation_json_carries_the_electrode_shift(tmp_path, heart):
    act = truth_activation(heart, SHIFT)
    path = act.write(tmp_path / "a.json")
    back = Activation.read(path)
    assert back.electrodes == SHIFT
    assert electrode_batch([back])[0, ELECTRODE_PARAMS.index("electrode_dx_mm")] == 12.0
    assert electrode_batch([truth_activation(heart)]) is None
    data = json.loads(path.read_text())
    data["electrodes"] = {"electrode_dq_mm": 1.0}
    with pytest.raises(ConfigError, match=r"a\.json.*electrodes\.electrode_dq_mm.*unknown"):
        Activation.from_dict(data, str(tmp_path / "a.json"))
    data["electrodes"] = {"electrode_dx_mm": "far"}
    with pytest.raises(ConfigError, match=r"electrodes\.electrode_dx_mm.*finite number \(mm\)"):
        Activation.from_dict(data, "b.json")
    data["electrodes"] = [1, 2, 3]
    with pytest.raises(ConfigError, match=r"field 'electrodes'"):
        Activation.from_dict(data, "c.json")


# ---------------------------------------------------------------------------- recipe
def quick_recipe(**electrodes):
    from purkinfer.pipeline.recipes import Recipe

    data = tomllib.loads((ROOT / "inference" / "quick.toml").read_text())
    data["prior"]["electrodes"] = electrodes
    return Recipe.from_dict(data, "r.toml")


@pytest.mark.parametrize(
    "table, message",
    [
        ({"shift": 20}, r"r\.toml: field 'prior\.electrodes\.shift': unknown key"),
        ({"shift_mm": -5}, r"field 'prior\.electrodes\.shift_mm': expected a number >= 0.0 \(mm\)"),
        ({"shift_mm": [20, 20]}, r"field 'prior\.electrodes\.shift_mm': expected a number or \[x, y, z\]"),
        ({"shift_mm": 0}, r"field 'prior\.electrodes': no electrode parameter is inferred"),
        ({"shift_mm": 10, "rotation_deg": 90}, r"prior\.electrodes\.rotation_deg': expected a number >= 0.0 and <= 45"),
        ({"jitter_mm": 0}, r"prior\.electrodes\.jitter_mm': expected a positive number \(mm\)"),
        ({}, r"prior\.electrodes': no electrode parameter"),
    ],
)
def test_bad_electrode_prior_names_file_and_field(table, message):
    with pytest.raises(ConfigError, match=message):
        quick_recipe(**table)


def test_electrode_prior_not_a_table():
    from purkinfer.pipeline.recipes import Recipe

    data = tomllib.loads((ROOT / "inference" / "quick.toml").read_text())
    data["prior"]["electrodes"] = 20
    with pytest.raises(ConfigError, match=r"r\.toml: field 'prior\.electrodes': expected a table"):
        Recipe.from_dict(data, "r.toml")


def test_recipe_electrode_prior_boxes():
    r = quick_recipe(shift_mm=[20, 10, 0], rotation_deg=5)
    assert r.electrodes == {
        "electrode_dx_mm": (-20.0, 20.0),
        "electrode_dy_mm": (-10.0, 10.0),
        "electrode_rx_deg": (-5.0, 5.0),
        "electrode_ry_deg": (-5.0, 5.0),
        "electrode_rz_deg": (-5.0, 5.0),
    }
    assert len(quick_recipe(jitter_mm=2).electrodes) == 18


# ---------------------------------------------------------------------------- heart problem
def synthetic_truth(heart, recipe, conduction, electrodes):
    """(Activation of the demo's hidden truth with ``electrodes``, the Purkinje system)."""
    from purkinfer.pipeline.demo import demo_truth
    from purkinfer.pipeline.heart_problem import conduction_system

    system = conduction_system(heart, conduction)
    speeds, roots = demo_truth(heart, system, recipe, {})
    cands = list(np.asarray(system.candidates))
    times = np.asarray(system.root_times(conduction))[[cands.index(r) for r in roots]]
    return Activation(speeds, roots, times, electrodes), system


@pytest.fixture(scope="module")
def displaced_problem(heart):
    from purkinfer.pipeline import load_conduction, simulated_qrs
    from purkinfer.pipeline.heart_problem import HeartProblem

    recipe = quick_recipe(shift_mm=20)
    conduction = load_conduction("pk200", recipe)
    truth, system = synthetic_truth(heart, recipe, conduction, SHIFT)
    target = simulated_qrs(heart, truth)
    return HeartProblem(heart, target, recipe, conduction, system=system), truth


def test_problem_carries_electrode_parameters(displaced_problem):
    problem, _ = displaced_problem
    assert problem.layout.continuous[-3:] == ("electrode_dx_mm", "electrode_dy_mm", "electrode_dz_mm")
    torch.manual_seed(0)
    theta = problem.prior.sample((4,))
    el = problem.electrodes(theta)
    assert el.shape == (4, len(ELECTRODE_PARAMS))
    assert torch.equal(el[:, :3], theta[:, 3:6])
    assert torch.count_nonzero(el[:, 3:]) == 0
    act = problem.activation(theta[0])
    assert act.electrodes == {n: float(theta[0, 3 + i]) for i, n in enumerate(ELECTRODE_PARAMS[:3])}


def test_problem_without_precordial_leads_is_an_error(heart):
    from purkinfer.pipeline import load_conduction, simulated_qrs
    from purkinfer.pipeline.heart_problem import HeartProblem

    target = simulated_qrs(heart, truth_activation(heart)).select(("I", "II"))
    recipe = quick_recipe(shift_mm=20)
    with pytest.raises(ConfigError, match=r"r\.toml: field 'prior\.electrodes': the target has no precordial lead"):
        HeartProblem(heart, target, recipe, load_conduction("pk200", recipe))


def test_discrepancy_is_smallest_at_the_true_displacement(displaced_problem):
    """The fast version of the inference test: with the true roots and speeds, the discrepancy
    over a grid of shifts (5 mm steps, ±20 mm on x and z) is smallest at the true shift, and the
    true shift fits better than the fixed (wrong) electrodes."""
    problem, truth = displaced_problem
    grid = np.arange(-20.0, 20.1, 5.0)
    rows = []
    for dx in grid:
        for dz in grid:
            rows.append(
                problem.theta_from(
                    {**truth.speeds, "electrode_dx_mm": dx, "electrode_dy_mm": 0.0, "electrode_dz_mm": dz}, truth.root_nodes
                )
            )
    theta = torch.cat(rows)
    d = problem.discrepancies(theta).numpy().reshape(len(grid), len(grid))
    i, k = np.unravel_index(np.argmin(d), d.shape)
    assert np.hypot(grid[i] - SHIFT["electrode_dx_mm"], grid[k] - SHIFT["electrode_dz_mm"]) <= 5.0, d
    zero = d[list(grid).index(0.0), list(grid).index(0.0)]
    assert d.min() < 0.5 * zero


# ---------------------------------------------------------------------------- inference (slow)
def electrode_inference(heart, recipe, truth, system, conduction, target, seed=1):
    """(posterior-mean shift (3,) mm or None, best particle's root error true->found mm, summary)."""
    from purkinfer.pipeline.demo import root_errors_mm
    from purkinfer.pipeline.inference import run_inference

    result = run_inference(heart, target, recipe, conduction, None, seed=seed, progress="off", system=system)
    post = result.posterior
    mean = post.mean()
    shift = None if not recipe.electrodes else np.array([mean[n] for n in ELECTRODE_PARAMS[:3]])
    error = root_errors_mm(heart, truth.root_nodes, post.root_nodes_of(post.best_index()))["true_to_found"]
    return shift, error, result.summary


@pytest.mark.slow
def test_inference_recovers_the_electrode_shift_and_roots_better_than_fixed_electrodes():
    """A target simulated with V1-V6 moved by (12, 0, -10) mm (15.6 mm): the quick recipe with a
    ±20 mm electrode prior recovers the shift within 5 mm (posterior mean) and locates the roots
    better than the same recipe with the (wrong) fixed electrodes."""
    from purkinfer.pipeline import load_conduction, simulated_qrs

    heart = synthetic_biventricle(4.0)
    moving = quick_recipe(shift_mm=20)
    fixed = quick_recipe(shift_mm=20)
    fixed.electrodes = {}
    for r in (moving, fixed):
        r.stop.pop("max_time_s", None)  # budget by simulations only: machine-independent
    conduction = load_conduction("pk200", moving)
    truth, system = synthetic_truth(heart, moving, conduction, SHIFT)
    target = simulated_qrs(heart, truth)
    shift, err_moving, s_moving = electrode_inference(heart, moving, truth, system, conduction, target)
    _, err_fixed, s_fixed = electrode_inference(heart, fixed, truth, system, conduction, target)
    true_shift = np.array([SHIFT.get(n, 0.0) for n in ELECTRODE_PARAMS[:3]])
    print(
        f"\nshift: true {true_shift}, posterior mean {np.round(shift, 2)}, error "
        f"{np.linalg.norm(shift - true_shift):.2f} mm; root error (true->found, best particle): "
        f"moving {err_moving:.2f} mm, fixed {err_fixed:.2f} mm; best PCC moving {s_moving['best_pcc']:.3f}, "
        f"fixed {s_fixed['best_pcc']:.3f}; simulations {s_moving['simulations']} / {s_fixed['simulations']}"
    )
    assert np.linalg.norm(shift - true_shift) < 5.0
    assert err_moving < err_fixed


def test_simulate_params_json_moves_the_electrodes(tmp_path):
    """``purkinfer simulate --params`` (simulate_to_folder) honours an "electrodes" shift: its ECG
    equals the Simulator's with the same parameters and differs from the fixed electrodes'."""
    from purkinfer.pipeline.simulate import simulate_to_folder
    from purkinfer.signals import ECG
    from purkinfer.subjects import load_subject

    subject = load_subject("synthetic:4")
    act = truth_activation(subject.heart, SHIFT)
    simulate_to_folder(subject, act.write(tmp_path / "moved.json"), tmp_path / "moved", normalise=False)
    simulate_to_folder(
        subject, truth_activation(subject.heart).write(tmp_path / "fixed.json"), tmp_path / "fixed", normalise=False
    )
    moved = ECG.from_csv(tmp_path / "moved" / "ecg.csv").data
    fixed = ECG.from_csv(tmp_path / "fixed" / "ecg.csv").data
    sim = Simulator(subject.heart, duration_ms=200.0, normalise=False)
    ref = sim.simulate(*batch([act]), electrode_batch([act])).ecg.data.double().numpy()
    assert np.abs(moved - ref).max() <= 1e-5 * np.abs(ref).max()
    assert np.abs(moved - fixed).max() > 0.05 * np.abs(ref).max()
