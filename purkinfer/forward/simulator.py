"""The forward model the inference calls: parameter sets -> normalised ECGs, one batched call.

``Simulator(heart, target=clinical_ecg)(speeds, root_nodes, root_times)`` runs the graph Eikonal
for B parameter sets at once, shifts each activation map so that its earliest root fires at t = 0
(the clinical QRS starts at sample 0), bins the lead weights into time by LAT (no T × N array),
optionally low-passes, and applies the R-wave-progression normalisation with the target's lead
polarities. Everything heart-dependent (lead field, Eikonal graph, filter matrix, polarity) is
computed once in the constructor; a call does no per-particle Python work.

Shapes: speeds (B, 5) mm/ms in the order of ``SPEED_NAMES`` (fibre, sheet, normal, endo_dense,
endo_sparse); root_nodes (B, R) int64 padded with -1; root_times (B, R) ms; ECG data (B, L, T).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ECGError, SimulationError, where
from ..signals import ECG, STANDARD_LEADS, canonical_lead
from .activation import ELECTRODE_PARAMS, SPEED_NAMES
from .ecg import PseudoECG, complete_limb_leads, electrodes_for_leads, zero_phase_lowpass
from .qrs import QRSNormaliser, qrs_duration

__all__ = ["Simulation", "Simulator", "available_leads"]


def available_leads(heart, leads: Sequence[str] = STANDARD_LEADS) -> tuple[str, ...]:
    """The leads (in the given order) whose electrodes ``heart`` has."""
    have = set(heart.electrodes)
    return tuple(name for name in leads if set(electrodes_for_leads([name])) <= have)


@dataclass(frozen=True)
class Simulation:
    """One batched forward run.

    Attributes:
        ecg: normalised (or raw) :class:`ECG`, data (B, L, T) torch.
        lat: (B, N) activation times in ms, shifted so the earliest root of each item fires at 0.
        qrs_duration_ms: (B,) max LAT minus the earliest root time.
        wall_time_s: seconds for the whole call; eikonal_time_s: of which the Eikonal.
        backend: the Eikonal backend that ran (e.g. ``"numba"``, ``"torch"``).
    """

    ecg: ECG
    lat: torch.Tensor
    qrs_duration_ms: torch.Tensor
    wall_time_s: float
    eikonal_time_s: float
    backend: str


class Simulator:
    """Batched Eikonal + pseudo-ECG + normalisation for one heart.

    Args:
        heart: :class:`purkinfer.Heart` with electrodes (RA, LA, LL and the V leads wanted).
        leads: lead names (default: the target's leads, else every standard lead the heart's
            electrodes allow). Limb leads the target lacks are derived from two it has.
        target: clinical :class:`ECG` whose per-lead polarity drives the normalisation (and which is
            exposed normalised as :attr:`target`); None: each simulation's own polarity is used.
        duration_ms: ECG window from the first activation (default 150 ms).
        sampling_hz: output rate; a target must have the same rate.
        eikonal: an Eikonal object with ``__call__(speeds, root_nodes, root_times) -> (B, N) LAT``
            (default: ``purkinfer.forward.eikonal.Eikonal(heart, backend=backend,
            **eikonal_options)``).
        backend, eikonal_options: passed to the default Eikonal.
        lowpass_hz: None or the zero-phase Butterworth cut-off applied to simulations and target
            (the paper code: 150 Hz). filter_order: 4.
        upstroke: ``"step"`` or a template (see :class:`PseudoECG`).
        normalise: apply the R-wave-progression normalisation (default True).
        zero_align: ``"onset"``, ``"camps"`` or None. polarity_window: samples searched for
            amplitudes (default all).
        align_onset: shift each LAT map so its earliest root fires at t = 0 (default True).
        lead_field_method: ``"auto"``, ``"p1"`` or ``"lsq"``. dtype: float32 by default.
    """

    def __init__(
        self,
        heart,
        leads: Sequence[str] | None = None,
        target: ECG | None = None,
        *,
        duration_ms: float = 150.0,
        sampling_hz: float = 1000.0,
        eikonal=None,
        backend: str = "auto",
        eikonal_options: dict | None = None,
        lowpass_hz: float | None = None,
        filter_order: int = 4,
        upstroke="step",
        normalise: bool = True,
        zero_align: str | None = "onset",
        polarity_window: int | None = None,
        align_onset: bool = True,
        lead_field_method: str = "auto",
        dtype=torch.float32,
        device=None,
    ):
        self.heart = heart
        if leads is None:
            leads = target.leads if target is not None else available_leads(heart)
        self.leads = tuple(canonical_lead(name, heart.source) for name in leads)
        if target is not None and abs(target.sampling_hz - sampling_hz) > 1e-9 * sampling_hz:
            raise ECGError(
                f"{where(target.source, 'sampling_hz')}: target is sampled at {target.sampling_hz}"
                f" Hz but the simulator at {sampling_hz} Hz; resample the target first"
            )
        self.ecg_operator = PseudoECG(
            heart,
            self.leads,
            sampling_hz=sampling_hz,
            duration_ms=duration_ms,
            upstroke=upstroke,
            lowpass_hz=lowpass_hz,
            filter_order=filter_order,
            method=lead_field_method,
            dtype=dtype,
            device=device,
        )
        self.sampling_hz = float(sampling_hz)
        self.n_samples = self.ecg_operator.n_samples
        self.normalise = bool(normalise)
        self.align_onset = bool(align_onset)
        self.lowpass_hz, self.filter_order = lowpass_hz, int(filter_order)
        target_data = None
        if target is not None:
            target = complete_limb_leads(target).select(self.leads)
            target_data = target.data
            if lowpass_hz is not None:
                target_data = zero_phase_lowpass(
                    np.asarray(_numpy(target_data), np.float64), lowpass_hz, self.sampling_hz, filter_order
                )
            target = ECG(target_data, self.leads, target.sampling_hz, target.source)
        self.normaliser = QRSNormaliser(target, self.leads, zero_align_mode=zero_align, window=polarity_window)
        #: The target, filtered and normalised like the simulations (None without a target).
        self.target = None
        if target is not None:
            self.target = self.normaliser.ecg(target) if self.normalise else target
        if eikonal is None:
            from .eikonal import Eikonal

            eikonal = Eikonal(heart, backend=backend, **(eikonal_options or {}))
        self.eikonal = eikonal
        self.backend = getattr(eikonal, "backend", backend)

    @property
    def duration_ms(self) -> float:
        """Length of the simulated ECG window, ms (``n_samples`` at ``sampling_hz``)."""
        return 1000.0 * self.n_samples / self.sampling_hz

    def _check(self, speeds, root_nodes, root_times):
        speeds = torch.as_tensor(speeds)
        root_nodes = torch.as_tensor(root_nodes)
        root_times = torch.as_tensor(root_times)
        if speeds.dim() == 1:
            speeds, root_nodes, root_times = speeds[None], root_nodes.reshape(1, -1), root_times.reshape(1, -1)
        b = speeds.shape[0]
        if speeds.dim() != 2 or speeds.shape[1] != len(SPEED_NAMES):
            raise SimulationError(
                f"{where(None, 'speeds')}: expected (B, {len(SPEED_NAMES)}) "
                f"mm/ms in the order {SPEED_NAMES}, got "
                f"{tuple(speeds.shape)}"
            )
        if root_nodes.dim() != 2 or root_nodes.shape[0] != b or root_times.shape != root_nodes.shape:
            raise SimulationError(
                f"{where(None, 'root_nodes')}: expected root_nodes and root_times of shape (B={b}, R)"
                f", got {tuple(root_nodes.shape)} and {tuple(root_times.shape)}"
            )
        return speeds, root_nodes.long(), root_times

    def electrode_offsets(self, electrodes) -> torch.Tensor:
        """(B, E, 3) mm displacements of the precordial electrodes the leads use
        (``ecg_operator.movable``) from (B, len(ELECTRODE_PARAMS)) parameters (mm, degrees; rotation
        about the heart's mean node position)."""
        from .electrodes import electrode_offsets

        op = self.ecg_operator
        return electrode_offsets(
            electrodes,
            self.heart.electrode_positions(op.movable),
            np.asarray(self.heart.nodes, np.float64).mean(axis=0),
            op.movable,
        )

    def simulate(self, speeds, root_nodes, root_times, electrodes=None) -> Simulation:
        """Run B simulations; see :class:`Simulation` for what comes back. ``electrodes``:
        optional (B, len(ELECTRODE_PARAMS)) electrode-placement parameters in that order (mm,
        degrees; see :mod:`purkinfer.forward.electrodes`), None: the heart's electrodes."""
        start = time.perf_counter()
        speeds, root_nodes, root_times = self._check(speeds, root_nodes, root_times)
        offsets = None
        if electrodes is not None:
            electrodes = torch.as_tensor(electrodes)
            electrodes = electrodes[None] if electrodes.dim() == 1 else electrodes
            if electrodes.shape != (speeds.shape[0], len(ELECTRODE_PARAMS)):
                raise SimulationError(
                    f"{where(None, 'electrodes')}: expected (B={speeds.shape[0]}, "
                    f"{len(ELECTRODE_PARAMS)}) parameters in the order of ELECTRODE_PARAMS, got "
                    f"{tuple(electrodes.shape)}"
                )
            offsets = self.electrode_offsets(electrodes)
        if hasattr(self.eikonal, "solve"):  # the project Eikonal reports the backend it used
            solved = self.eikonal.solve(speeds, root_nodes, root_times)
            lat, backend = solved.lat, solved.backend
        else:
            lat, backend = self.eikonal(speeds, root_nodes, root_times), self.backend
        t_eik = time.perf_counter() - start
        lat = torch.as_tensor(lat)
        root_times = root_times.to(device=lat.device, dtype=lat.dtype)
        valid = root_nodes.to(lat.device) >= 0
        if not valid.any(dim=1).all():
            raise SimulationError(f"{where(None, 'root_nodes')}: a parameter set has no root node")
        first = torch.where(valid, root_times, torch.full_like(root_times, torch.inf)).amin(dim=1)
        if self.align_onset:
            # in place on the Eikonal's fresh output unless autograd needs the graph
            lat = lat - first[:, None] if lat.requires_grad else lat.sub_(first[:, None])
            root_times = root_times - first[:, None]
        duration = qrs_duration(lat, root_nodes, root_times)
        signals = self.ecg_operator.signals_from_lat(lat, offsets)
        if self.normalise:
            signals = self.normaliser(signals)
        ecg = ECG(signals, self.leads, self.sampling_hz, self.heart.source)
        return Simulation(ecg, lat, duration, time.perf_counter() - start, t_eik, backend)

    def __call__(self, speeds, root_nodes, root_times, return_lat: bool = False, electrodes=None):
        """(B, L, T) normalised :class:`ECG` (and the (B, N) LAT in ms if ``return_lat``)."""
        sim = self.simulate(speeds, root_nodes, root_times, electrodes)
        return (sim.ecg, sim.lat) if return_lat else sim.ecg


def _numpy(x):
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
