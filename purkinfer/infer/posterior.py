"""The result of an inference: a weighted particle population and the sampler's history.

Files written by :meth:`Posterior.save` into a folder:

* ``posterior.csv``: one row per particle, columns ``discrepancy``, one per inferred continuous
  parameter (speeds in mm/ms), ``roots`` (space-separated node indices), ``root_times_ms``
  (space-separated, same order) and ``weight``.
* ``posterior.npz``: everything at full precision (theta, discrepancies, weights, layout,
  candidate nodes/times, the history as JSON), reloadable with :meth:`Posterior.load`.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import InputFileError, where
from .parameters import ParameterLayout


@dataclass
class Posterior:
    """Particles ``theta`` (N, D+K) float64, ``discrepancy`` (N,), normalised ``weights`` (N,).

    ``candidate_nodes`` (K,) mesh node index of each candidate root and ``candidate_times`` (K,)
    its activation time in ms (None on problems without hearts: candidate indices are reported).
    ``history``: one dict per iteration with ``iteration``, ``tolerance``, ``acceptance``,
    ``unique_fraction``, ``simulations`` (cumulative) and ``wall_time_s`` (cumulative).
    """

    layout: ParameterLayout
    theta: torch.Tensor
    discrepancy: torch.Tensor
    weights: torch.Tensor
    history: list = field(default_factory=list)
    sampler: str = ""
    simulations: int = 0
    iterations: int = 0
    wall_time_s: float = 0.0
    stop_reason: str = ""
    tolerance: float = float("inf")
    candidate_nodes: np.ndarray | None = None
    candidate_times: np.ndarray | None = None
    fixed: dict = field(default_factory=dict)
    #: Particles of the initial population whose discrepancy was non-finite (never accepted).
    non_finite_initial: int = 0

    @property
    def n_particles(self) -> int:
        """Number of particles N."""
        return int(self.theta.shape[0])

    @property
    def continuous(self) -> torch.Tensor:
        """(N, D) continuous parameters."""
        return self.layout.continuous_part(self.theta)

    @property
    def roots(self) -> torch.Tensor:
        """(N, K) bool root indicator."""
        return self.layout.roots_part(self.theta)

    def best_index(self) -> int:
        """Index of the particle with the lowest discrepancy."""
        return int(torch.argmin(self.discrepancy))

    def root_nodes_of(self, i: int) -> np.ndarray:
        """Mesh node indices (or candidate indices) of particle i's roots."""
        ks = np.flatnonzero(self.roots[i].numpy())
        return ks if self.candidate_nodes is None else np.asarray(self.candidate_nodes)[ks]

    def root_times_of(self, i: int) -> np.ndarray:
        """Activation times (ms) of particle i's roots (zeros without candidate times)."""
        ks = np.flatnonzero(self.roots[i].numpy())
        if self.candidate_times is None:
            return np.zeros(len(ks))
        return np.asarray(self.candidate_times, dtype=float)[ks]

    def mean(self) -> dict:
        """Weighted posterior mean of each continuous parameter."""
        m = (self.weights[:, None] * self.continuous).sum(0)
        return dict(zip(self.layout.continuous, m.tolist()))

    def quantiles(self, q) -> dict:
        """Weighted quantiles per continuous parameter: name -> array (len(q),)."""
        out = {}
        w = self.weights.numpy()
        for j, name in enumerate(self.layout.continuous):
            x = self.continuous[:, j].numpy()
            order = np.argsort(x)
            cdf = np.cumsum(w[order])
            cdf = cdf / cdf[-1]
            out[name] = np.interp(np.asarray(q, dtype=float), cdf, x[order])
        return out

    def ess(self) -> float:
        """Effective sample size of the weights."""
        return float(1.0 / (self.weights**2).sum())

    # ------------------------------------------------------------------ files
    def save(self, folder: str | Path) -> Path:
        """Write ``posterior.csv`` and ``posterior.npz`` into ``folder`` (each to a temporary name
        first, then renamed: never half-written); returns the CSV path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        names = list(self.layout.continuous)
        cont = self.continuous.numpy()
        path = folder / "posterior.csv"
        tmp_csv, tmp_npz = folder / ".posterior.csv.tmp", folder / ".posterior.npz.tmp"
        with open(tmp_csv, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["discrepancy", *names, "roots", "root_times_ms", "weight"])
            for i in range(self.n_particles):
                writer.writerow(
                    [
                        repr(float(self.discrepancy[i])),
                        *(repr(float(v)) for v in cont[i]),
                        " ".join(str(int(n)) for n in self.root_nodes_of(i)),
                        " ".join(f"{t:.6g}" for t in self.root_times_of(i)),
                        repr(float(self.weights[i])),
                    ]
                )
        with open(tmp_npz, "wb") as fh:
            self._save_npz(fh, names)
        os.replace(tmp_npz, folder / "posterior.npz")
        os.replace(tmp_csv, path)
        return path

    def _save_npz(self, fh, names) -> None:
        np.savez_compressed(
            fh,
            theta=self.theta.numpy(),
            discrepancy=self.discrepancy.numpy(),
            weights=self.weights.numpy(),
            continuous_names=np.array(names, dtype=str),
            n_roots=self.layout.n_roots,
            candidate_nodes=(
                np.zeros(0, np.int64) if self.candidate_nodes is None else np.asarray(self.candidate_nodes, np.int64)
            ),
            candidate_times=(np.zeros(0) if self.candidate_times is None else np.asarray(self.candidate_times, float)),
            meta=json.dumps(
                {
                    "sampler": self.sampler,
                    "simulations": self.simulations,
                    "iterations": self.iterations,
                    "wall_time_s": self.wall_time_s,
                    "stop_reason": self.stop_reason,
                    "tolerance": self.tolerance,
                    "fixed": self.fixed,
                    "history": self.history,
                    "non_finite_initial": self.non_finite_initial,
                    "has_candidates": self.candidate_nodes is not None,
                }
            ),
        )

    @classmethod
    def load(cls, folder: str | Path) -> Posterior:
        """Read a folder written by :meth:`save` (uses the full-fidelity ``posterior.npz``)."""
        path = Path(folder) / "posterior.npz"
        if not path.is_file():
            raise InputFileError(f"{where(str(path), 'posterior')}: file not found")
        data = np.load(path, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
        layout = ParameterLayout(tuple(str(n) for n in data["continuous_names"]), int(data["n_roots"]))
        has = meta.pop("has_candidates")
        return cls(
            layout=layout,
            theta=torch.from_numpy(data["theta"]),
            discrepancy=torch.from_numpy(data["discrepancy"]),
            weights=torch.from_numpy(data["weights"]),
            candidate_nodes=data["candidate_nodes"] if has else None,
            candidate_times=data["candidate_times"] if has else None,
            **meta,
        )

    def to_arviz(self):
        """An ``arviz.InferenceData`` (one chain of N draws): continuous parameters, the root
        indicator (``roots``, dims ``candidate``), root count, discrepancy and weight.
        Needs the optional ``arviz`` package."""
        try:
            import arviz as az
        except ImportError as exc:  # optional dependency
            raise ImportError("Posterior.to_arviz needs arviz (pip install arviz)") from exc
        post = {name: self.continuous[:, j].numpy()[None] for j, name in enumerate(self.layout.continuous)}
        coords, dims = {}, {}
        if self.layout.n_roots:
            post["roots"] = self.roots.numpy().astype(np.int8)[None]
            post["root_count"] = self.roots.sum(1).numpy()[None]
            coords["candidate"] = (
                np.arange(self.layout.n_roots) if self.candidate_nodes is None else np.asarray(self.candidate_nodes)
            )
            dims["roots"] = ["candidate"]
        stats = {"discrepancy": self.discrepancy.numpy()[None], "weight": self.weights.numpy()[None]}
        return az.from_dict(posterior=post, sample_stats=stats, coords=coords, dims=dims)
