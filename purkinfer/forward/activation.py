"""One named description of an activation: conduction speeds by name, root nodes, root times.

This is the vocabulary every boundary and file uses (``purkinfer simulate --params``,
``purkinfer purkinje --roots``, a posterior's particles, the twin). Its JSON form::

    {"speeds": {"fibre": 0.65, "sheet": 0.42, "normal": 0.48, "endo_dense": 1.55,
                "endo_sparse": 1.05},
     "roots": [{"node": 1201, "time": 0.0}, {"node": 88, "time": 4.2}]}

Speeds are in mm/ms (= m/s), nodes are 0-based indices of the Heart as loaded, times in ms.
:data:`SPEED_NAMES` are the Eikonal's speeds, in the order of the last axis of its ``speeds``
tensor; :data:`EXTRA_SPEEDS` may ride along (the Purkinje speed of a twin) and are never passed
to the Eikonal, so adding one does not touch the kernels' callers. An optional ``"electrodes"``
object displaces the precordial electrodes (names of :data:`ELECTRODE_PARAMS`, mm and degrees),
e.g. ``"electrodes": {"electrode_dx_mm": 15.0, "electrode_dz_mm": -10.0}``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..config import finite, is_file
from ..errors import ConfigError, InputFileError, where

#: The Eikonal's conduction speeds (mm/ms), in the order of the last axis of ``speeds``.
SPEED_NAMES: tuple[str, ...] = ("fibre", "sheet", "normal", "endo_dense", "endo_sparse")
#: Speeds an activation may carry that the Eikonal does not take (mm/ms).
EXTRA_SPEEDS: tuple[str, ...] = ("purkinje",)
ALL_SPEEDS = SPEED_NAMES + EXTRA_SPEEDS
#: The electrodes an electrode-placement uncertainty moves (the precordial set; limbs stay).
MOVABLE_ELECTRODES: tuple[str, ...] = ("V1", "V2", "V3", "V4", "V5", "V6")
#: Rigid translation of the moved electrodes (mm, the heart's frame).
SHIFT_PARAMS: tuple[str, ...] = ("electrode_dx_mm", "electrode_dy_mm", "electrode_dz_mm")
#: Rotation vector (degrees, axis × angle) of the moved electrodes about the heart's centre.
ROTATION_PARAMS: tuple[str, ...] = ("electrode_rx_deg", "electrode_ry_deg", "electrode_rz_deg")
#: Per-electrode jitter (mm): electrode_V1_dx_mm, electrode_V1_dy_mm, ..., electrode_V6_dz_mm.
JITTER_PARAMS: tuple[str, ...] = tuple(f"electrode_{e}_{a}_mm" for e in MOVABLE_ELECTRODES for a in ("dx", "dy", "dz"))
#: Every electrode-placement parameter, in the order of the Simulator's ``electrodes`` tensor
#: (see :mod:`purkinfer.forward.electrodes`); absent ones are 0.
ELECTRODE_PARAMS: tuple[str, ...] = SHIFT_PARAMS + ROTATION_PARAMS + JITTER_PARAMS


@dataclass(frozen=True)
class Activation:
    """Speeds by name (mm/ms), root nodes (R,) int64 and their times (R,) float64 ms, and
    optionally a displacement of the precordial electrodes (names of :data:`ELECTRODE_PARAMS`,
    mm / degrees; absent ones are 0).

    ``speeds`` may be empty (a root set alone, as ``purkinfer purkinje --roots`` takes).
    """

    speeds: Mapping[str, float] = field(default_factory=dict)
    root_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    root_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    electrodes: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        nodes = np.asarray(self.root_nodes, dtype=np.int64).reshape(-1)
        times = np.asarray(self.root_times, dtype=np.float64).reshape(-1)
        if times.size == 0 and nodes.size:
            times = np.zeros(nodes.size)
        if nodes.shape != times.shape:
            raise ConfigError(f"{where('Activation', 'root_times')}: {times.size} times for {nodes.size} root nodes")
        object.__setattr__(self, "root_nodes", nodes)
        object.__setattr__(self, "root_times", times)
        object.__setattr__(self, "speeds", {str(k): float(v) for k, v in self.speeds.items()})
        unknown = sorted(set(self.electrodes) - set(ELECTRODE_PARAMS))
        if unknown:
            raise ConfigError(
                f"{where('Activation', 'electrodes.' + str(unknown[0]))}: unknown "
                f"electrode parameter; expected some of {list(ELECTRODE_PARAMS[:6])} "
                "or electrode_V<i>_d<x|y|z>_mm"
            )
        object.__setattr__(self, "electrodes", {str(k): float(v) for k, v in self.electrodes.items()})

    def electrode_vector(self) -> np.ndarray:
        """(len(ELECTRODE_PARAMS),) float64 electrode parameters in that order (absent: 0)."""
        return np.array([self.electrodes.get(n, 0.0) for n in ELECTRODE_PARAMS])

    # ------------------------------------------------------------------ tensors
    def eikonal_speeds(self, source: str = "activation") -> torch.Tensor:
        """(len(SPEED_NAMES),) float32 in SPEED_NAMES order; every Eikonal speed must be given."""
        missing = [n for n in SPEED_NAMES if n not in self.speeds]
        if missing:
            raise ConfigError(f"{where(source, 'speeds')}: missing {missing}; the Eikonal needs {list(SPEED_NAMES)} (mm/ms)")
        return torch.tensor([self.speeds[n] for n in SPEED_NAMES], dtype=torch.float32)

    def check_nodes(self, n_nodes: int, source: str = "activation") -> Activation:
        """Raise unless every root node lies in [0, n_nodes); returns self."""
        bad = np.flatnonzero((self.root_nodes < 0) | (self.root_nodes >= n_nodes))
        if bad.size:
            k = int(bad[0])
            raise ConfigError(
                f"{where(source, f'roots[{k}].node')}: expected an integer node "
                f"index in [0, {n_nodes}), got {int(self.root_nodes[k])}"
            )
        return self

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        """The JSON form (module docstring)."""
        out: dict = {}
        if self.speeds:
            out["speeds"] = {n: self.speeds[n] for n in ALL_SPEEDS if n in self.speeds}
        out["roots"] = [{"node": int(n), "time": float(t)} for n, t in zip(self.root_nodes, self.root_times)]
        if self.electrodes:
            out["electrodes"] = {n: self.electrodes[n] for n in ELECTRODE_PARAMS if n in self.electrodes}
        return out

    def write(self, path: str | Path) -> Path:
        """Write the JSON form to ``path``."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path

    @classmethod
    def from_dict(cls, data, source: str = "<in memory>", *, need_speeds: bool = True) -> Activation:
        """Validate the JSON form. ``need_speeds``: every Eikonal speed must be present."""
        if isinstance(data, list):
            raise ConfigError(
                f"{where(source, '<top level>')}: a bare list is not an "
                'activation; write {"roots": [{"node": i, "time": t_ms}, ...]}'
            )
        if not isinstance(data, dict):
            raise ConfigError(f"{where(source, '<top level>')}: expected an object with 'speeds' and 'roots'")
        unknown = sorted(set(data) - {"speeds", "roots", "electrodes"})
        if unknown:
            raise ConfigError(f"{where(source, unknown[0])}: unknown key; expected only 'speeds', 'roots' and 'electrodes'")
        electrodes = data.get("electrodes", {})
        if not isinstance(electrodes, dict):
            raise ConfigError(
                f'{where(source, "electrodes")}: expected an object such as {{"electrode_dx_mm": 15.0}} (mm, degrees)'
            )
        for name, v in electrodes.items():
            if name not in ELECTRODE_PARAMS:
                raise ConfigError(
                    f"{where(source, 'electrodes.' + str(name))}: unknown electrode "
                    f"parameter; expected some of {list(ELECTRODE_PARAMS[:6])} or "
                    "electrode_V<i>_d<x|y|z>_mm"
                )
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not finite(v):
                unit = "degrees" if name.endswith("_deg") else "mm"
                raise ConfigError(f"{where(source, 'electrodes.' + name)}: expected a finite number ({unit}), got {v!r}")
        speeds = data.get("speeds", {})
        if not isinstance(speeds, dict):
            raise ConfigError(f"{where(source, 'speeds')}: expected an object with keys {list(SPEED_NAMES)}")
        extra = sorted(set(speeds) - set(ALL_SPEEDS))
        missing = [k for k in SPEED_NAMES if k not in speeds] if need_speeds else []
        if missing or extra:
            raise ConfigError(
                f"{where(source, 'speeds')}: expected keys {list(SPEED_NAMES)} "
                f"(optionally {list(EXTRA_SPEEDS)}); missing {missing}, unknown "
                f"{extra}"
            )
        for name, v in speeds.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not finite(v) or v <= 0:
                raise ConfigError(f"{where(source, 'speeds.' + name)}: expected a positive number (mm/ms), got {v!r}")
        roots = data.get("roots")
        if not isinstance(roots, list) or not roots:
            raise ConfigError(f'{where(source, "roots")}: expected a non-empty list of {{"node": index, "time": ms}}')
        nodes, times = [], []
        for k, root in enumerate(roots):
            key = f"roots[{k}]"
            if isinstance(root, int) and not isinstance(root, bool):
                raise ConfigError(
                    f"{where(source, key)}: a bare node index is the old ROOTS.json form; write "
                    f'{{"node": {root}, "time": 0.0}} (times in ms; `purkinfer purkinje` '
                    "recomputes them from the conduction system)"
                )
            if not isinstance(root, dict) or set(root) != {"node", "time"}:
                raise ConfigError(f"{where(source, key)}: expected an object with exactly 'node' and 'time', got {root!r}")
            node, t = root["node"], root["time"]
            if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node < 2**63:
                raise ConfigError(f"{where(source, key + '.node')}: expected a non-negative integer node index, got {node!r}")
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not finite(t):
                raise ConfigError(f"{where(source, key + '.time')}: expected a finite number (ms), got {t!r}")
            nodes.append(node)
            times.append(float(t))
        if len(set(nodes)) != len(nodes):
            raise ConfigError(f"{where(source, 'roots')}: duplicate node indices")
        return cls(speeds, np.asarray(nodes), np.asarray(times), electrodes)

    @classmethod
    def read(cls, path: str | Path, *, need_speeds: bool = True) -> Activation:
        """Read and validate an activation JSON file."""
        path = Path(path)
        src = str(path)
        if not is_file(path):
            raise InputFileError(f"{where(src, 'activation')}: file not found")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputFileError(f"{where(src, 'activation')}: not valid JSON ({exc})") from None
        except (OSError, RecursionError) as exc:  # unreadable, or nested deeper than the parser goes
            raise InputFileError(f"{where(src, 'activation')}: cannot read ({type(exc).__name__}: {exc})") from None
        return cls.from_dict(data, src, need_speeds=need_speeds)


def batch(activations: Sequence[Activation], source: str = "activations"):
    """Eikonal inputs for B activations: speeds (B, 5) float32, root_nodes (B, R) int64 padded
    with -1 and root_times (B, R) float32 ms padded with 0 (R = the largest root count)."""
    if not activations:
        raise ConfigError(f"{where(source, '<list>')}: expected at least one activation")
    speeds = torch.stack([a.eikonal_speeds(source) for a in activations])
    width = max(max(a.root_nodes.size for a in activations), 1)
    nodes = torch.full((len(activations), width), -1, dtype=torch.int64)
    times = torch.zeros((len(activations), width), dtype=torch.float32)
    for b, a in enumerate(activations):
        nodes[b, : a.root_nodes.size] = torch.from_numpy(a.root_nodes)
        times[b, : a.root_nodes.size] = torch.from_numpy(a.root_times.astype(np.float32))
    return speeds, nodes, times


def electrode_batch(activations: Sequence[Activation]) -> torch.Tensor | None:
    """(B, len(ELECTRODE_PARAMS)) float64 electrode parameters of B activations (the Simulator's
    ``electrodes``), or None when none moves an electrode."""
    if not any(a.electrodes for a in activations):
        return None
    return torch.from_numpy(np.stack([a.electrode_vector() for a in activations]))
