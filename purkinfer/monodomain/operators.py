"""The diffusion operator of the monodomain on a :class:`VoxelGrid`, assembled once as torch CSR.

Equation (per unit membrane):  ∂V/∂t = (1/(χ·Cm)) ∇·(σ ∇V) − I_ion + I_stim,
with σ = σ_f ff + σ_s ss + σ_n nn (S/m = mS/mm), χ in mm⁻¹ and Cm in µF/mm², so σ/(χCm) is in
mm²/ms. The operator is returned as the matrix ``A`` (1/ms) of ``dV/dt = −A V``.

Discretisation (finite volumes on cubes, no-flux boundaries): the diagonal tensor entries act
through the six faces, flux = σ_aa,face·(V_j − V_i)·h with σ_aa,face the harmonic mean of the two
cubes (MonoAlg3D's face term σ·area/h); the off-diagonal entries σ_ab (fibres not aligned with the
lattice) act through the 2×2 cube blocks of each lattice plane, on the block-centred gradient.
Both are written as a discrete energy ½VᵀKV, so K is symmetric with zero row sums (charge is
conserved and CG applies); faces and blocks that leave the tissue are simply absent, which is the
no-flux condition.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from ..errors import ConfigError, SimulationError, where
from .grid import VoxelGrid

#: Surface-to-volume ratio, mm⁻¹ (MonoAlg3D / paper β = 0.14 µm⁻¹).
CHI = 140.0
#: Membrane capacitance, µF/mm² (1 µF/cm²).
CM = 0.01


def mS_per_um_to_S_per_m(value: float) -> float:
    """MonoAlg3D conductivity unit (mS/µm) to S/m (= mS/mm)."""
    return float(value) * 1000.0


@dataclass(frozen=True)
class Conductivity:
    """Orthotropic conductivities (S/m) along fibre, sheet and sheet-normal, plus the factor that
    scales all three in the fast endocardial layer; with ``endo_isotropic`` the layer conducts
    isotropically at ``endo_factor × fibre`` instead (the Eikonal's fast layer is isotropic, and
    the endocardial factor is calibrated on a cable at ``fibre × k``)."""

    fibre: float
    sheet: float
    normal: float
    endo_factor: float = 1.0
    endo_isotropic: bool = False

    def __post_init__(self):
        for name in ("fibre", "sheet", "normal", "endo_factor"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(
                    f"{where('Conductivity', name)}: expected a positive finite number "
                    f"({'S/m' if name != 'endo_factor' else 'dimensionless'}), got {value}"
                )

    @classmethod
    def isotropic(cls, sigma: float, endo_factor: float = 1.0) -> Conductivity:
        """Equal conductivity ``sigma`` (S/m) along fibre, sheet and normal, with the endocardial factor."""
        return cls(sigma, sigma, sigma, endo_factor)

    def with_(self, **changes) -> Conductivity:
        """A copy with the given fields (``fibre``, ``sheet``, ``normal``, ``endo_factor``,
        ``endo_isotropic``) replaced, validated again.
        """
        values = {
            "fibre": self.fibre,
            "sheet": self.sheet,
            "normal": self.normal,
            "endo_factor": self.endo_factor,
            "endo_isotropic": self.endo_isotropic,
        }
        values.update(changes)
        return Conductivity(**values)


@dataclass(frozen=True, eq=False)
class DiffusionOperator:
    """``A`` (n, n) torch sparse CSR, 1/ms, with ``dV/dt = −A V`` for the diffusion part.

    Attributes:
        matrix: the CSR matrix ``A``.
        diagonal: (n,) its diagonal.
        explicit_dt_limit: largest stable forward-Euler step, ms (2 / Gershgorin bound of λ_max).
        conductivity, chi, cm: what it was built from.
    """

    matrix: torch.Tensor
    diagonal: torch.Tensor
    explicit_dt_limit: float
    conductivity: Conductivity
    chi: float
    cm: float
    n_cells: int

    def implicit_system(self, dt: float) -> torch.Tensor:
        """CSR matrix ``I + dt·A`` of one backward-Euler diffusion step."""
        n = self.n_cells
        a = self.matrix
        eye = csr_tensor(
            torch.arange(n + 1, dtype=a.crow_indices().dtype),
            torch.arange(n, dtype=a.col_indices().dtype),
            torch.ones(n, dtype=a.dtype),
            (n, n),
        )
        return _csr_add(eye, a, dt)

    def to(self, device=None, dtype=None) -> DiffusionOperator:
        """The operator with its matrix and diagonal moved to ``device`` and cast to ``dtype`` (None keeps
        each as it is).
        """
        m = self.matrix.to(device=device, dtype=dtype)
        return DiffusionOperator(
            m,
            self.diagonal.to(device=device, dtype=dtype),
            self.explicit_dt_limit,
            self.conductivity,
            self.chi,
            self.cm,
            self.n_cells,
        )


def csr_tensor(crow_indices: torch.Tensor, col_indices: torch.Tensor, values: torch.Tensor, shape) -> torch.Tensor:
    """A torch sparse CSR tensor from its (n+1,) row pointers, (nnz,) column indices and (nnz,)
    values: every CSR tensor of the package is built here.

    The UserWarning torch gives on the first one ("Sparse CSR tensor support is in beta state") is
    filtered here, not globally. Invariant checks are off, torch's default, said explicitly so that
    torch does not warn about that either (the indices come from scipy's canonical CSR or are built
    sorted).
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta state", category=UserWarning)
        return torch.sparse_csr_tensor(crow_indices, col_indices, values, shape, check_invariants=False)


def _csr_add(a: torch.Tensor, b: torch.Tensor, beta: float) -> torch.Tensor:
    sa = sp.csr_matrix((a.values().numpy(), a.col_indices().numpy(), a.crow_indices().numpy()), shape=a.shape)
    sb = sp.csr_matrix((b.values().numpy(), b.col_indices().numpy(), b.crow_indices().numpy()), shape=b.shape)
    return _to_torch_csr((sa + beta * sb).tocsr(), b.dtype)


def _to_torch_csr(m: sp.csr_matrix, dtype) -> torch.Tensor:
    m.sum_duplicates()
    m.sort_indices()
    return csr_tensor(
        torch.from_numpy(m.indptr.astype(np.int64)),
        torch.from_numpy(m.indices.astype(np.int64)),
        torch.from_numpy(m.data).to(dtype),
        m.shape,
    )


def conductivity_tensors(grid: VoxelGrid, sigma: Conductivity) -> np.ndarray:
    """(n, 3, 3) per-cell tensors σ_f ff + σ_s ss + σ_n nn (S/m), scaled by ``endo_factor`` (times
    the grid's ``endo_scale``, if any) in the endocardial layer."""
    t = (
        sigma.fibre * np.einsum("ni,nj->nij", grid.fibre, grid.fibre)
        + sigma.sheet * np.einsum("ni,nj->nij", grid.sheet, grid.sheet)
        + sigma.normal * np.einsum("ni,nj->nij", grid.normal, grid.normal)
    )
    endo = sigma.endo_factor if grid.endo_scale is None else sigma.endo_factor * np.asarray(grid.endo_scale, float)
    layer = np.asarray(grid.endocardium, bool)
    scale = np.where(layer, endo, 1.0)
    t = t * scale[:, None, None]
    if sigma.endo_isotropic:
        t[layer] = (sigma.fibre * scale[layer])[:, None, None] * np.eye(3)
    return t


def stiffness_matrix(grid: VoxelGrid, sigma: Conductivity) -> sp.csr_matrix:
    """Symmetric (n, n) scipy CSR ``K`` (mS): ``K V`` is the net outward current of each cube per
    unit membrane-free volume integral, i.e. −∫∇·(σ∇V) over the cube."""
    h = grid.dx
    tensor = conductivity_tensors(grid, sigma)
    rows, cols, vals = [], [], []
    n = grid.n_cells
    idx = np.arange(n)
    for a in range(3):
        off = np.zeros(3, dtype=np.int64)
        off[a] = 1
        j = grid.neighbour(off)
        ok = j >= 0
        i_, j_ = idx[ok], j[ok]
        si, sj = tensor[i_, a, a], tensor[j_, a, a]
        face = 2 * si * sj / np.maximum(si + sj, 1e-300) * h
        rows += [i_, j_, i_, j_]
        cols += [i_, j_, j_, i_]
        vals += [face, face, -face, -face]
    ca = np.array([-1.0, 1.0, -1.0, 1.0]) / (2 * h)
    cb = np.array([-1.0, -1.0, 1.0, 1.0]) / (2 * h)
    weight = np.outer(ca, cb) + np.outer(cb, ca)  # (4, 4)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        sab = tensor[:, a, b]
        if np.abs(sab).max() < 1e-14 * max(np.abs(tensor).max(), 1e-300):
            continue
        ea = np.eye(3, dtype=np.int64)[a]
        eb = np.eye(3, dtype=np.int64)[b]
        corners = np.stack([idx, grid.neighbour(ea), grid.neighbour(eb), grid.neighbour(ea + eb)], 1)
        ok = np.all(corners >= 0, axis=1)
        corners = corners[ok]
        s_block = sab[corners].mean(1) * h**3  # (B,)
        w = s_block[:, None, None] * weight[None]
        rows.append(np.repeat(corners, 4, axis=1).ravel())
        cols.append(np.tile(corners, (1, 4)).ravel())
        vals.append(w.reshape(len(corners), 16).ravel())
    k = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    return k.tocsr()


def build_operator(
    grid: VoxelGrid, sigma: Conductivity, chi: float = CHI, cm: float = CM, dtype=torch.float64, device=None
) -> DiffusionOperator:
    """Assemble ``A = K / (χ·Cm·h³)`` once (1/ms) for ``dV/dt = −A V``.

    Args:
        grid: the voxel grid.
        sigma: conductivities in S/m (with the endocardial factor).
        chi: surface-to-volume ratio, mm⁻¹ (default 140 = 0.14 µm⁻¹).
        cm: membrane capacitance, µF/mm² (default 0.01 = 1 µF/cm²).
        dtype: torch dtype of the matrix and its diagonal.
        device: torch device to move the operator to (None: it stays on the CPU).
    """
    for name, value in (("chi", chi), ("cm", cm)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{where('build_operator', name)}: expected a positive number, got {value}")
    k = stiffness_matrix(grid, sigma)
    a = (k / (chi * cm * grid.cell_volume)).tocsr()
    gersh = float(np.abs(a).sum(axis=1).max())
    limit = 2.0 / gersh if gersh > 0 else float("inf")
    mat = _to_torch_csr(a, dtype)
    diag = torch.from_numpy(a.diagonal().copy()).to(dtype)
    op = DiffusionOperator(mat, diag, limit, sigma, float(chi), float(cm), grid.n_cells)
    return op.to(device=device) if device is not None else op


def pcg(
    apply, b: torch.Tensor, x0: torch.Tensor, inv_diag: torch.Tensor, rtol: float, maxiter: int, name: str
) -> tuple[torch.Tensor, int]:
    """Jacobi-preconditioned conjugate gradients for ``apply(x) = b`` (``apply``: a callable or a
    sparse matrix), from ``x0``; stops at ``|r| <= rtol |b|``. Returns (x, iterations); a residual
    still above 1000x the tolerance after ``maxiter`` iterations raises :class:`SimulationError`
    naming ``name``. Scalars stay 0-dim tensors (no host sync on a GPU) and vectors are updated in
    place: one sync per iteration, for the stopping test."""
    op = apply if callable(apply) else apply.__matmul__
    x = x0.clone()
    # r = b - A x (one fused call for a sparse matrix); squared norms by dot (cheaper than a norm)
    r = b - op(x) if callable(apply) else torch.addmv(b, apply, x, alpha=-1.0)
    bnorm = math.sqrt(float(torch.dot(b, b)))
    tol2 = (rtol * bnorm if bnorm > 0 else rtol) ** 2
    z = inv_diag * r
    p = z.clone()
    rz = torch.dot(r, z)
    for it in range(1, maxiter + 1):
        if float(torch.dot(r, r)) <= tol2:
            return x, it - 1
        q = op(p)
        alpha = rz / torch.dot(p, q)
        x.addcmul_(alpha, p)
        r.addcmul_(alpha, q, value=-1.0)
        torch.mul(inv_diag, r, out=z)
        rz_new = torch.dot(r, z)
        p.mul_(rz_new / rz).add_(z)
        rz = rz_new
    rnorm = math.sqrt(float(torch.dot(r, r)))
    if rnorm > 1e3 * math.sqrt(tol2):
        raise SimulationError(f"{where(name, 'cg')}: PCG did not converge in {maxiter} iterations (residual {rnorm:.3g})")
    return x, maxiter
