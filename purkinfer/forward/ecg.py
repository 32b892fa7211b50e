"""Pseudo-ECG: :class:`PseudoECG`, one heart's ECG operator (lead weights computed once, then
batched ECGs from LAT or Vm).

The pieces live by responsibility: the Gima–Rudy lead field in :mod:`.lead_field`, the binning
kernels in :mod:`.ecg_kernels`, the lead algebra in :mod:`purkinfer.signals.leads` and filtering
in :mod:`purkinfer.signals.filters`; their public names are re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..errors import ECGError, where
from ..signals import ECG, STANDARD_LEADS, canonical_lead
from ..signals.filters import PAPER_LOWPASS_HZ, zero_phase_lowpass
from ..signals.leads import complete_limb_leads, electrodes_for_leads, lead_basis, lead_matrix
from .activation import MOVABLE_ELECTRODES
from .ecg_kernels import convolve_increments, ecg_from_lat, ecg_from_vm, template_increments
from .lead_field import cloud_node_volumes, lead_field, lsq_lead_field, p1_lead_field

__all__ = [
    "PAPER_LOWPASS_HZ",
    "PseudoECG",
    "cloud_node_volumes",
    "complete_limb_leads",
    "ecg_from_lat",
    "ecg_from_vm",
    "electrodes_for_leads",
    "lead_field",
    "lead_matrix",
    "lsq_lead_field",
    "p1_lead_field",
    "zero_phase_lowpass",
]


class PseudoECG:
    """ECG operator of one heart: lead weights computed once, then batched ECGs from LAT or Vm.

    Args:
        heart: :class:`purkinfer.Heart` with the electrodes the leads need.
        leads: lead names (default the 12 standard leads), any subset/order.
        sampling_hz: output rate (default 1 kHz). duration_ms: window length from t = 0.
        upstroke: ``"step"`` or a (M,) template sampled at ``sampling_hz`` (see
            :func:`ecg_from_lat`). template_onset: template sample aligned with LAT.
        lowpass_hz: None (no filter) or the zero-phase Butterworth cut-off (the paper code:
            150 Hz, :data:`PAPER_LOWPASS_HZ`). filter_order: 4.
        method: lead-field method (``"auto"``, ``"p1"``, ``"lsq"``); electrode_weights: optional
            precomputed (E, N) lead field for :func:`electrodes_for_leads` (e.g. from a torso
            solve) instead of the Gima–Rudy one.
        dtype, device: of the stored weights (float32 by default).
    """

    def __init__(
        self,
        heart,
        leads: Sequence[str] = STANDARD_LEADS,
        *,
        sampling_hz: float = 1000.0,
        duration_ms: float = 150.0,
        upstroke="step",
        template_onset: int | None = None,
        lowpass_hz: float | None = None,
        filter_order: int = 4,
        method: str = "auto",
        electrode_weights: np.ndarray | None = None,
        dtype=torch.float32,
        device=None,
    ):
        self.leads = tuple(canonical_lead(name, heart.source) for name in leads)
        if not self.leads:
            raise ECGError(f"{where(heart.source, 'leads')}: expected at least one lead")
        if not sampling_hz > 0 or not duration_ms > 0:
            raise ECGError(f"{where(heart.source, 'duration_ms')}: expected positive duration and rate")
        self.sampling_hz = float(sampling_hz)
        self.dt_ms = 1000.0 / self.sampling_hz
        self.n_samples = round(duration_ms / self.dt_ms)
        self.electrodes = electrodes_for_leads(self.leads)
        if electrode_weights is None:
            el = lead_field(heart, self.electrodes, method=method)
        else:
            el = np.asarray(electrode_weights, dtype=np.float64)
            if el.shape != (len(self.electrodes), heart.n_nodes):
                raise ECGError(
                    f"{where(heart.source, 'electrode_weights')}: expected "
                    f"({len(self.electrodes)}, {heart.n_nodes}) for electrodes {self.electrodes}"
                )
        self.electrode_weights = el
        basis, expand = lead_basis(self.leads)
        if len(basis) >= len(self.leads):
            basis, expand = self.leads, np.eye(len(self.leads))
        self.basis = basis
        mix = lead_matrix(basis, self.electrodes)
        w = mix @ el
        #: The precordial electrodes these leads use: those ``offsets`` of :meth:`signals_from_lat` move.
        self.movable = tuple(name for name in self.electrodes if name in MOVABLE_ELECTRODES)
        moved_mix = mix[:, [self.electrodes.index(name) for name in self.movable]]
        self._moved_mix = torch.as_tensor(
            moved_mix if basis == self.leads else np.asarray(expand) @ moved_mix, dtype=torch.float64
        )  # (L, E): moved electrodes -> leads
        self._moving = None
        self._moving_args = (heart, method, electrode_weights is None)
        self.weights = torch.as_tensor(w, dtype=dtype, device=device)  # (K, N)
        #: (L, K) expansion of the simulated basis leads to ``leads`` (None: no expansion).
        self.expand = None if basis == self.leads else torch.as_tensor(expand, dtype=dtype, device=device)
        if isinstance(upstroke, str) and upstroke != "step":
            raise ECGError(f"{where(heart.source, 'upstroke')}: expected 'step' or a template array")
        self.upstroke = upstroke
        self.template_onset = template_onset
        self.lowpass_hz = lowpass_hz
        self.filter_order = int(filter_order)
        self.source = heart.source

    @property
    def n_nodes(self) -> int:
        """Number of heart nodes N the lead weights cover."""
        return int(self.weights.shape[1])

    @property
    def moving(self):
        """The :class:`~purkinfer.forward.electrodes.MovingLeadField` of :attr:`movable` (built on
        first use)."""
        if self._moving is None:
            from .electrodes import MovingLeadField

            heart, method, gima_rudy = self._moving_args
            if not gima_rudy:
                raise ECGError(
                    f"{where(self.source, 'electrode_weights')}: electrodes cannot move with "
                    "precomputed electrode weights (only the Gima–Rudy lead field follows them)"
                )
            self._moving = MovingLeadField(heart, self.movable, method=method)
        return self._moving

    def signals_from_lat(self, lat, offsets=None) -> torch.Tensor:
        """(B, L, T) torch signals from (B, N) LAT (ms); differentiable in LAT. ``offsets``:
        optional (B, len(movable), 3) mm displacements of the :attr:`movable` electrodes per item
        (zero rows give exactly the fixed-electrode signals)."""
        lat = torch.as_tensor(lat, device=self.weights.device)
        template = None if isinstance(self.upstroke, str) else self.upstroke
        x = ecg_from_lat(self.weights, lat, self.n_samples, self.dt_ms, template, self.template_onset, expand=self.expand)
        if offsets is not None and self.movable:
            x = x + self._moved_signals(lat if lat.dim() == 2 else lat[None], offsets, template).to(x.dtype)
        if self.lowpass_hz is not None:
            x = zero_phase_lowpass(x, self.lowpass_hz, self.sampling_hz, self.filter_order)
        return x

    def _moved_signals(self, lat, offsets, template) -> torch.Tensor:
        """(B, L, T) float64 change of the signals when the movable electrodes move by ``offsets``."""
        offsets = torch.as_tensor(offsets, device=lat.device)
        shift, incr = 0, None
        if template is not None:
            incr, shift = template_increments(template, self.template_onset, torch.float64, lat.device)
        bins = self.moving.bins(lat + shift * self.dt_ms if shift else lat, offsets, self.n_samples, self.dt_ms)
        step = torch.cumsum(bins[:, : self.n_samples], dim=1).transpose(1, 2)  # (B, E, T)
        if incr is not None:
            step = convolve_increments(step, incr)
        return torch.einsum("le,bet->blt", self._moved_mix.to(step.device), step)

    def from_lat(self, lat) -> ECG:
        """:class:`ECG` (B, L, T) from (B, N) or (N,) LAT in ms."""
        return ECG(self.signals_from_lat(lat), self.leads, self.sampling_hz, self.source)

    def from_vm(self, vm, sampling_hz: float | None = None) -> ECG:
        """:class:`ECG` from a (T, N) or (B, T, N) Vm sequence (mV) sampled at ``sampling_hz``
        (default the operator's rate); the filter, if any, uses that rate."""
        x = ecg_from_vm(self.weights, vm)
        x = x if self.expand is None else torch.einsum("lk,bkt->blt", self.expand, x)
        rate = self.sampling_hz if sampling_hz is None else float(sampling_hz)
        if self.lowpass_hz is not None:
            x = zero_phase_lowpass(x, self.lowpass_hz, rate, self.filter_order)
        return ECG(x, self.leads, rate, self.source)
