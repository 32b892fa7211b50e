"""ECG container and lead conventions shared by every layer.

An :class:`ECG` holds ``data`` of shape (batch, lead, time) — numpy or torch — with named leads
and a sampling rate in Hz. Amplitudes are in the recording's own unit (simulations: arbitrary).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ECGError

#: The 12 standard leads in clinical order.
STANDARD_LEADS: tuple[str, ...] = (
    "I",
    "II",
    "III",
    "aVR",
    "aVL",
    "aVF",
    "V1",
    "V2",
    "V3",
    "V4",
    "V5",
    "V6",
)
LIMB_LEADS: tuple[str, ...] = STANDARD_LEADS[:6]
PRECORDIAL_LEADS: tuple[str, ...] = STANDARD_LEADS[6:]
#: The electrodes a 12-lead ECG needs (RL, the ground, is optional).
STANDARD_ELECTRODES: tuple[str, ...] = ("RA", "LA", "LL", "V1", "V2", "V3", "V4", "V5", "V6")

_CANON = {name.lower(): name for name in STANDARD_LEADS}


def canonical_lead(name: str, source: str | None = None) -> str:
    """Map a lead name in any capitalisation (``avr``, ``AVR``, ``v1``) to the standard one."""
    key = str(name).strip().lower()
    if key not in _CANON:
        raise ECGError(
            f"{source or '<in memory>'}: field 'leads': unknown lead {name!r}; expected some of {list(STANDARD_LEADS)}"
        )
    return _CANON[key]


@dataclass(frozen=True, eq=False)
class ECG:
    """A batch of ECGs: ``data`` (B, L, T), ``leads`` (L names), ``sampling_hz``."""

    data: np.ndarray | object
    leads: tuple[str, ...]
    sampling_hz: float = 1000.0
    source: str | None = None

    def __post_init__(self):
        leads = tuple(canonical_lead(name, self.source) for name in self.leads)
        object.__setattr__(self, "leads", leads)
        shape = tuple(self.data.shape)
        if len(shape) == 2:
            object.__setattr__(self, "data", self.data[None])
            shape = (1, *shape)
        if len(shape) != 3 or shape[1] != len(leads):
            raise ECGError(
                f"{self.source or '<in memory>'}: field 'data': expected shape (batch, {len(leads)} leads, time), got {shape}"
            )
        if len(set(leads)) != len(leads):
            raise ECGError(f"{self.source or '<in memory>'}: field 'leads': duplicates in {leads}")
        if not (self.sampling_hz > 0):
            raise ECGError(f"{self.source or '<in memory>'}: field 'sampling_hz': expected > 0, got {self.sampling_hz}")
        finite = np.isfinite(np.asarray(_to_numpy(self.data))).all()
        if not finite:
            raise ECGError(f"{self.source or '<in memory>'}: field 'data': contains NaN or inf")

    @property
    def batch(self) -> int:
        """Batch size B."""
        return int(self.data.shape[0])

    @property
    def samples(self) -> int:
        """Samples per lead T."""
        return int(self.data.shape[2])

    @property
    def duration_ms(self) -> float:
        """Length of the recording, ms (T samples at ``sampling_hz``)."""
        return 1000.0 * self.samples / self.sampling_hz

    @property
    def time_ms(self) -> np.ndarray:
        """(T,) sample times in ms, starting at 0."""
        return np.arange(self.samples) * (1000.0 / self.sampling_hz)

    def select(self, leads: Sequence[str]) -> ECG:
        """The same ECG restricted to (and reordered as) ``leads``; error if one is absent."""
        wanted = [canonical_lead(name, self.source) for name in leads]
        missing = [name for name in wanted if name not in self.leads]
        if missing:
            raise ECGError(f"{self.source or '<in memory>'}: field 'leads': missing {missing}; this ECG has {list(self.leads)}")
        index = [self.leads.index(name) for name in wanted]
        return ECG(self.data[:, index], tuple(wanted), self.sampling_hz, self.source)

    def to_csv(self, path: str | Path, item: int = 0) -> None:
        """Write one batch item as CSV: column ``time_ms`` then one column per lead."""
        values = np.asarray(_to_numpy(self.data[item]), dtype=float)
        with open(path, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["time_ms", *self.leads])
            for t, row in zip(self.time_ms, values.T):
                writer.writerow([f"{t:.6g}", *(f"{v:.9g}" for v in row)])

    @classmethod
    def from_csv(cls, path: str | Path) -> ECG:
        """Read the layout :meth:`to_csv` writes (header ``time_ms, <lead>, ...``)."""
        path = Path(path)
        if not path.is_file():
            raise ECGError(f"{path}: file not found")
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows or not rows[0] or rows[0][0].strip() != "time_ms":
            raise ECGError(f"{path}: field 'header': expected first column 'time_ms'")
        leads = tuple(canonical_lead(name, str(path)) for name in rows[0][1:])
        try:
            values = np.array([[float(v) for v in row] for row in rows[1:] if row], dtype=float)
        except ValueError as exc:
            raise ECGError(f"{path}: field 'data': non-numeric value ({exc})") from None
        if values.ndim != 2 or values.shape[1] != len(leads) + 1 or len(values) < 2:
            raise ECGError(f"{path}: field 'data': expected rows of {len(leads) + 1} numbers")
        dt = np.diff(values[:, 0])
        if not np.allclose(dt, dt[0], rtol=1e-4) or dt[0] <= 0:
            raise ECGError(f"{path}: field 'time_ms': expected uniform increasing sampling")
        return cls(values[:, 1:].T.copy(), leads, 1000.0 / dt[0], str(path))


def _to_numpy(x):
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return x
