"""The heart :class:`~purkinfer.infer.Problem`: subject + conduction configuration + discrepancy +
simulator, with the recipe's priors.

θ = (inferred speeds in mm/ms, in SPEED_NAMES order) + (``bundle_delay_ms`` if inferred) +
(electrode parameters of ``[prior.electrodes]``, mm / degrees, in ELECTRODE_PARAMS order) + a (K,)
indicator over the conduction system's candidate roots. A simulation fills in the fixed speeds,
turns the indicator into padded root nodes with their Purkinje activation times, runs the batched
Eikonal + pseudo-ECG (the precordial electrodes moved per particle when inferred) + normalisation
(:class:`purkinfer.forward.Simulator`) and scores the simulated QRS (its own duration,
``lengths``) against the target with the recipe's discrepancy.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..errors import ConfigError, where
from ..forward.activation import ELECTRODE_PARAMS, SPEED_NAMES, Activation
from ..infer import BoxPrior, JointPrior, ParameterLayout, Problem
from ..infer.parameters import indicator_to_padded, padded_to_indicator
from ..infer.priors import parse_ordering
from ..signals import ECG
from .recipes import Recipe
from .root_prior import root_set_prior


def conduction_system(heart, config):
    """The :class:`purkinfer.conduction.PurkinjeSystem` a configuration asks for."""
    from ..conduction import PurkinjeSystem

    return PurkinjeSystem(heart, rules=config.rules, lv_spacing_mm=config.lv_spacing_mm, rv_spacing_mm=config.rv_spacing_mm)


#: The ECG window (ms) when the recipe sets none: at least this, and always the target's QRS
#: plus :data:`WINDOW_MARGIN_MS` (simulations longer than the target must be seen to be scored).
MIN_WINDOW_MS = 150.0
WINDOW_MARGIN_MS = 50.0


def simulation_window(target: ECG, recipe: Recipe) -> float:
    """The simulated ECG window (ms): the recipe's ``[simulator] duration_ms`` if set (a target
    longer than it is an error naming that field: it would be truncated), else
    ``max(MIN_WINDOW_MS, target duration + WINDOW_MARGIN_MS)``."""
    length = float(target.duration_ms)
    if "duration_ms" in recipe.simulator:
        window = float(recipe.simulator["duration_ms"])
        if length > window:
            raise ConfigError(
                f"{where(recipe.source, 'simulator.duration_ms')}: the target's QRS "
                f"lasts {length:.0f} ms, longer than this {window:.0f} ms window, so "
                "it would be truncated; raise duration_ms or remove it (the window "
                "then follows the target)"
            )
        return window
    return max(MIN_WINDOW_MS, length + WINDOW_MARGIN_MS)


class HeartProblem(Problem):
    """Inference of root nodes and conduction speeds of ``heart`` from ``target`` (an ECG).

    Args:
        heart: :class:`purkinfer.Heart` with electrodes.
        target: the ECG to fit (one item; leads a subset of the standard 12).
        recipe: :class:`~purkinfer.pipeline.recipes.Recipe` (priors, discrepancy, simulator options).
        conduction: :class:`purkinfer.conduction.ConductionConfig` (root times).
        system: a prebuilt PurkinjeSystem for this heart and configuration (optional).

    Attributes: ``system``, ``candidate_times`` (K,) ms, ``simulator``, ``recipe``, ``fixed``
    (fixed speeds), ``target`` (the normalised target ECG the discrepancy compares with).
    """

    def __init__(self, heart, target: ECG, recipe: Recipe, conduction, system=None, name: str | None = None):
        from ..discrepancy import make_discrepancy
        from ..forward import Simulator

        if not isinstance(target, ECG):
            raise ConfigError(
                f"{where(heart.source or heart.name, 'target')}: expected an ECG to fit (the subject has none: pass --target-ecg)"
            )
        self.heart, self.recipe, self.conduction = heart, recipe, conduction
        self.system = system if system is not None else conduction_system(heart, conduction)
        keep, self.delayed = self._block(heart, recipe, conduction)
        self.candidates = np.asarray(self.system.candidates, dtype=np.int64)[keep]
        self.candidate_ventricle = np.asarray(self.system.candidate_ventricle)[keep]
        self.candidate_times = np.asarray(self.system.root_times(conduction), dtype=np.float64)[keep]
        if conduction.block_delay_ms is not None:  # a partial block with a known delay
            self.candidate_times = self.candidate_times + conduction.block_delay_ms * self.delayed
        new_index = np.cumsum(keep) - 1
        neighbours = [
            new_index[np.asarray(n)[keep[np.asarray(n)]]] if len(n) else np.zeros(0, np.int64)
            for n, kept in zip(self.system.candidate_neighbours, keep)
            if kept
        ]
        k = len(self.candidates)
        self.infers_delay = recipe.bundle_delay_ms is not None
        self._delay_col = len(recipe.inferred)  # bundle_delay_ms follows the speeds
        electrode_prior = self._electrode_prior(recipe, target)
        names = recipe.inferred + (("bundle_delay_ms",) if self.infers_delay else ()) + tuple(electrode_prior)
        layout = ParameterLayout(names, k)
        low = [recipe.speeds[n][0] for n in recipe.inferred]
        high = [recipe.speeds[n][1] for n in recipe.inferred]
        if self.infers_delay:
            low.append(recipe.bundle_delay_ms[0])
            high.append(recipe.bundle_delay_ms[1])
        low += [lo for lo, _ in electrode_prior.values()]
        high += [hi for _, hi in electrode_prior.values()]
        #: continuous columns of the electrode parameters, and their slots in ELECTRODE_PARAMS
        self.electrode_columns = [names.index(n) for n in electrode_prior]
        self.electrode_slots = torch.tensor([ELECTRODE_PARAMS.index(n) for n in electrode_prior], dtype=torch.long)
        orderings = [parse_ordering(t, list(names), recipe.source) for t in recipe.orderings]
        prior = JointPrior(
            layout,
            BoxPrior(low, high, orderings, names),  # roots: per ventricle if asked
            root_set_prior(recipe.roots, self.candidate_ventricle, recipe.source, heart.name),
        )
        self.fixed = recipe.fixed
        sim_opts = dict(recipe.simulator)
        batch_size = int(sim_opts.pop("batch_size", 128))
        sim_opts["duration_ms"] = simulation_window(target, recipe)
        target = target if target.batch == 1 else ECG(target.data[:1], target.leads, target.sampling_hz, target.source)
        self.raw_target = target  # as given (before filtering and normalisation)
        self.simulator = Simulator(heart, target.leads, target, sampling_hz=target.sampling_hz, **sim_opts)
        self.target = self.simulator.target
        spec = dict(recipe.discrepancy)
        disc_name = spec["name"]
        if disc_name == "paper-dtw" and "mesh_volume_ml" not in spec and heart.tetrahedra is not None:
            spec["mesh_volume_ml"] = float(heart.volume_ml)
        self.metric = make_discrepancy(spec, self.target)
        self._pcc = make_discrepancy("pcc", self.target)
        super().__init__(
            prior,
            self.simulate_batch,
            self._score,
            root_neighbours=neighbours,
            differentiable=self.metric.differentiable,
            batch_size=batch_size,
            name=name or f"{heart.name}/{conduction.name}",
            root_labels=self.candidates,
            root_times=self.candidate_times,
            fixed=self.fixed,
        )
        self.speed_index = torch.tensor([SPEED_NAMES.index(n) for n in recipe.inferred])
        self._delayed_node = torch.zeros(heart.n_nodes + 1, dtype=torch.float64)
        self._delayed_node[torch.from_numpy(self.candidates)] = torch.from_numpy(self.delayed.astype(float))

    @staticmethod
    def _electrode_prior(recipe: Recipe, target: ECG) -> dict:
        """The recipe's electrode prior for the electrodes the target's leads use ({} if none)."""
        if not recipe.electrodes:
            return {}
        from ..forward.activation import MOVABLE_ELECTRODES
        from ..signals.leads import electrodes_for_leads
        from .electrode_prior import usable_electrode_prior

        movable = [e for e in electrodes_for_leads(target.leads) if e in MOVABLE_ELECTRODES]
        return usable_electrode_prior(recipe.electrodes, movable, recipe.source)

    def _block(self, heart, recipe: Recipe, conduction):
        """(keep (K0,), delayed (K,)): the system's candidates that can be roots under the
        configuration's block, and which of those fire late (partial block)."""
        system = self.system
        cands = np.asarray(system.candidates)
        hit = conduction.blocked_candidates(system.candidate_ventricle, np.asarray(heart.ab)[cands], np.asarray(heart.rt)[cands])
        partial = conduction.block_delay_ms is not None or recipe.bundle_delay_ms is not None
        if recipe.bundle_delay_ms is not None and conduction.block == "none":
            raise ConfigError(
                f"{where(recipe.source, 'prior.bundle_delay_ms')}: a bundle delay needs a "
                f"conduction block; {conduction.name} has none (use lbbb, rbbb, lafb or lpfb)"
            )
        keep = np.ones(len(cands), dtype=bool) if partial else ~hit
        if not keep.any():
            raise ConfigError(f"{where(conduction.source, 'block')}: {conduction.block} leaves no candidate root")
        return keep, (hit[keep] if partial else np.zeros(int(keep.sum()), dtype=bool))

    # ------------------------------------------------------------------ parameters
    def speeds(self, theta: torch.Tensor) -> torch.Tensor:
        """(B, 5) speeds in SPEED_NAMES order (mm/ms) from θ (autograd flows through)."""
        b = theta.shape[0]
        base = torch.tensor([self.fixed.get(n, math.nan) for n in SPEED_NAMES], dtype=theta.dtype).expand(b, -1).clone()
        cont = self.layout.continuous_part(theta)[:, : len(self.speed_index)]
        return base.index_copy(1, self.speed_index, cont)

    def roots(self, theta: torch.Tensor):
        """Padded (B, R) root nodes (mesh indices, -1 padding) and their times (B, R) ms (with an
        inferred bundle delay added to the roots behind a partially blocked bundle)."""
        nodes, times = indicator_to_padded(self.layout.roots_part(theta), self.candidates, self.candidate_times)
        if self.infers_delay:
            col = self._delay_col
            delay = self.layout.continuous_part(theta)[:, col : col + 1].detach().to(torch.float64)
            times = times + delay * self._delayed_node[nodes.clamp(min=0)] * (nodes >= 0)
        return nodes, times

    def electrodes(self, theta: torch.Tensor) -> torch.Tensor | None:
        """(B, len(ELECTRODE_PARAMS)) electrode parameters (mm, degrees; 0 where not inferred) of
        θ, or None when the recipe fixes the electrodes (autograd flows through)."""
        if not self.electrode_columns:
            return None
        cont = self.layout.continuous_part(theta)[:, self.electrode_columns]
        out = torch.zeros(theta.shape[0], len(ELECTRODE_PARAMS), dtype=cont.dtype)
        return out.index_copy(1, self.electrode_slots, cont)

    def theta_from(self, speeds: dict, root_nodes) -> torch.Tensor:
        """θ (1, D+K) from a dict of inferred speeds and a list of candidate mesh nodes."""
        cont = torch.tensor(
            [[float(speeds[n]) for n in self.layout.continuous]], dtype=torch.float64
        )  # bundle_delay_ms, if inferred, rides in speeds
        return self.layout.join(cont, padded_to_indicator([list(root_nodes)], self.candidates))

    # ------------------------------------------------------------------ simulation
    def simulate_full(self, theta: torch.Tensor):
        """The :class:`purkinfer.forward.Simulation` of θ (B, D+K) plus lengths (B,) samples."""
        nodes, times = self.roots(theta)
        speeds = self.speeds(theta).to(torch.float32)
        sim = self.simulator.simulate(speeds, nodes, times.to(torch.float32), self.electrodes(theta))
        t = sim.ecg.samples
        fs = self.simulator.sampling_hz
        lengths = torch.clamp(torch.round(sim.qrs_duration_ms.detach().to(torch.float64) * fs / 1000.0).long() + 1, 2, t)
        return sim, lengths

    def activation(self, theta_row: torch.Tensor) -> Activation:
        """The :class:`Activation` (every speed by name, mesh root nodes, times) of one θ row."""
        theta = torch.as_tensor(theta_row, dtype=torch.float64).reshape(1, -1)
        speeds = self.speeds(theta)[0].tolist()
        nodes, times = self.roots(theta)
        keep = nodes[0] >= 0
        el = self.electrodes(theta)
        electrodes = {} if el is None else {ELECTRODE_PARAMS[i]: float(el[0, i]) for i in self.electrode_slots.tolist()}
        return Activation(dict(zip(SPEED_NAMES, speeds)), nodes[0][keep].numpy(), times[0][keep].numpy(), electrodes)

    def simulate_batch(self, theta):
        """(normalised simulated ECG, QRS lengths (B,) samples) of θ (B, D+K): what the
        discrepancy scores."""
        sim, lengths = self.simulate_full(theta)
        return sim.ecg, lengths

    def _score(self, simulated):
        ecg, lengths = simulated
        return self.metric(ecg, lengths=lengths)

    def mean_pcc(self, theta: torch.Tensor) -> torch.Tensor:
        """Lead-averaged PCC of θ's simulated QRS against the target, (B,) (does not count as
        inference simulations)."""
        out = []
        step = self.batch_size or theta.shape[0]
        with torch.no_grad():
            for a in range(0, theta.shape[0], step):
                ecg, lengths = self.simulate_batch(theta[a : a + step])
                # the "pcc" discrepancy is 1 - lead-averaged PCC
                out.append(1.0 - self._pcc(ecg, lengths=lengths).to(torch.float64))
        return torch.cat(out)
