"""Batched graph Eikonal: activation times (LAT) of a population of parameter sets in one call.

``Eikonal(heart)(speeds, root_nodes, root_times)`` returns ``LAT`` (B, N) float32 ms for B
parameter sets, each with its own five conduction speeds (mm/ms, order :data:`SPEED_NAMES`) and
its own set of root nodes firing at their own (continuous) times. A root fires at its time unless
the wave reaches it first; :meth:`Eikonal.solve` reports which roots were active. Times are the
shortest paths from a virtual super-source joined to each root by an edge of length ``t_root``,
over the graph of :mod:`purkinfer.forward.stencil` (edge costs ``sqrt(sum_a c_a / v_a^2)`` on
myocardium, ``length / v`` on the fast endocardial layer).

Backends give the same times on the same graph (to float32 rounding):

* ``"numba"``: compiled Dijkstra with a bucket queue (Dial), one particle per core;
* ``"torch"``: batched edge relaxation with ``scatter_reduce(amin)``, for GPUs;
* ``"auto"``: torch for CUDA inputs, numba otherwise;
* ``"tetra"``: not a graph backend but a more accurate scheme on the same heart: the mesh-edge
  graph plus exact anisotropic updates across tetrahedron faces (:mod:`.tetra`), CPU,
  no gradients.

LAT is differentiable with respect to the speeds and the root times: along the shortest-path
tree LAT_i = t_root + sum of edge costs, and each edge cost has a closed-form derivative, so the
backward pass accumulates over the tree found by the forward pass (a custom autograd Function).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import GeometryError, SimulationError, where
from . import _eikonal_numba as nb
from . import _eikonal_torch as tk
from . import tetra as tt
from .activation import SPEED_NAMES
from .stencil import EikonalGraph, build_graph

BACKENDS = ("auto", "numba", "torch", "tetra")
_SRC = "Eikonal"


@dataclass(frozen=True)
class EikonalResult:
    """Output of :meth:`Eikonal.solve`.

    Attributes:
        lat: (B, N) float32 activation times, ms (original node order).
        active: (B, R) bool, root slot fired itself (False for padding, for roots the wave reached
            earlier, and for a duplicate slot of a node that another slot fired first).
        backend: ``"numba"``, ``"torch"`` or ``"tetra"``.
    """

    lat: torch.Tensor
    active: torch.Tensor
    backend: str


def active_roots(lat: torch.Tensor, root_nodes: torch.Tensor, root_times: torch.Tensor) -> torch.Tensor:
    """(B, R) bool: which root slots fired themselves, given the solved ``lat`` (B, N).

    A root that fired has LAT exactly equal to its (float32) time; a root reached earlier by the
    wave has a smaller LAT. Of several slots naming the same node, only the first one holding the
    winning time counts.
    """
    valid = root_nodes >= 0
    idx = torch.where(valid, root_nodes, torch.zeros_like(root_nodes))
    t = root_times.to(torch.float32)
    hit = valid & (lat.gather(1, idx) == t)
    r = root_nodes.shape[1]
    if r > 1:
        same = (idx[:, :, None] == idx[:, None, :]) & hit[:, None, :]
        earlier = torch.tril(torch.ones(r, r, dtype=torch.bool, device=lat.device), diagonal=-1)
        hit = hit & ~(same & earlier).any(-1)
    return hit


class _EikonalFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, speeds, root_times, solver, root_nodes, backend):
        record = ctx.needs_input_grad[0] or ctx.needs_input_grad[1]
        lat, aux = solver._forward(speeds.detach(), root_nodes, root_times.detach(), record, backend)
        ctx.solver = solver
        ctx.aux = aux
        ctx.n_roots = root_nodes.shape[1]
        ctx.save_for_backward(speeds.detach())
        return lat

    @staticmethod
    def backward(ctx, grad_lat):
        (speeds,) = ctx.saved_tensors
        gv, gt = ctx.solver._backward(speeds, ctx.aux, grad_lat, ctx.n_roots)
        return (
            gv.to(speeds.dtype) if ctx.needs_input_grad[0] else None,
            gt if ctx.needs_input_grad[1] else None,
            None,
            None,
            None,
        )


class Eikonal:
    """Batched graph Eikonal on one heart.

    Args:
        heart_or_graph: a :class:`~purkinfer.geometry.Heart` (with tetrahedra) or a prebuilt
            :class:`~purkinfer.forward.stencil.EikonalGraph`.
        backend: ``"auto"`` (torch on CUDA inputs, numba otherwise), ``"numba"``, ``"torch"`` or
            ``"tetra"`` (tetrahedral face updates; needs a Heart with tetrahedra or a prebuilt
            :class:`~purkinfer.forward.tetra.TetraMesh`; graph options as for the graph
            backends; no gradients).
        queue: numba priority queue, ``"bucket"`` (Dial's exact bucket queue, default) or
            ``"heap"`` (binary heap with decrease-key); both give the same times.
        tetra_rtol: ``"tetra"`` only: a node's time is re-updated only when it drops by more than this
            fraction (plus 1e-6 ms); bounds the re-updates of the label-correcting sweep.
        tetra_reopen: ``"tetra"`` only: re-queue settled nodes that a later face update improves
            (default; the most accurate); False is plain fast marching (about 40 % cheaper).
        **graph_options: passed to :func:`~purkinfer.forward.stencil.build_graph` (e.g.
            ``stencil="mesh"``, ``endo_ab_max=0.9``).

    Call with ``speeds`` (B, 5) or (5,) mm/ms in :data:`SPEED_NAMES` order, ``root_nodes`` (B, R)
    or (R,) int node indices padded with -1, and ``root_times`` of the same shape (ms; padding
    ignored). Returns LAT (B, N) float32 ms on the device of ``speeds``.
    """

    def __init__(
        self,
        heart_or_graph,
        backend: str = "auto",
        queue: str = "bucket",
        tetra_rtol: float = 1e-4,
        tetra_reopen: bool = True,
        **graph_options,
    ):
        if queue not in ("bucket", "heap"):
            raise SimulationError(f"{where(_SRC, 'queue')}: expected 'bucket' or 'heap', got {queue!r}")
        self.queue = queue
        if not (0.0 <= tetra_rtol < 0.1):
            raise SimulationError(f"{where(_SRC, 'tetra_rtol')}: expected a relative tolerance in [0, 0.1), got {tetra_rtol!r}")
        self.rtol = float(tetra_rtol)
        self.reopen = bool(tetra_reopen)
        if backend not in BACKENDS:
            raise SimulationError(f"{where(_SRC, 'backend')}: expected one of {BACKENDS}, got {backend!r}")
        self.tetra = None
        if backend == "tetra":
            if isinstance(heart_or_graph, tt.TetraMesh):
                if graph_options:
                    raise SimulationError(
                        f"{where(_SRC, 'graph_options')}: a prebuilt TetraMesh takes no graph options, got "
                        f"{sorted(graph_options)}"
                    )
                self.tetra = heart_or_graph
            elif isinstance(heart_or_graph, EikonalGraph):
                raise SimulationError(
                    f"{where(_SRC, 'heart_or_graph')}: backend 'tetra' needs the tetrahedra, so a Heart or a "
                    "TetraMesh (purkinfer.forward.tetra.tetra_mesh_from_arrays), not an EikonalGraph"
                )
            else:
                self.tetra = tt.build_tetra_mesh(heart_or_graph, **graph_options)
            heart_or_graph, graph_options = self.tetra.graph, {}
        if isinstance(heart_or_graph, EikonalGraph):
            if graph_options:
                raise SimulationError(
                    f"{where(_SRC, 'graph_options')}: a prebuilt graph takes no graph options, got {sorted(graph_options)}"
                )
            self.graph = heart_or_graph
        else:
            self.graph = build_graph(heart_or_graph, **graph_options)
        self.backend = backend
        self.n_nodes = self.graph.n_nodes
        g = self.graph
        self._nb = (
            g.indptr.astype(np.int64),
            g.fast_ptr.astype(np.int64),
            g.sparse_ptr.astype(np.int64),
            g.nbr,
            g.coef,
            g.perm.astype(np.int64),
        )
        self._iperm = torch.as_tensor(g.iperm, dtype=torch.int64)
        # cost >= sqrt(sum_a c_a) / max(v) on myocardium (length / v on fast edges): bounds for Dial's queue.
        length = np.where(g.kind == 0, np.sqrt(g.coef.astype(np.float64).sum(1)), g.coef[:, 0])
        if not (length > 0).all():
            raise GeometryError(
                f"{where(g.source, 'fibre')}: {int((length <= 0).sum())} edges have zero metric length "
                "(degenerate fibre/sheet/normal frames)"
            )
        self._bounds = np.array(
            [[length[g.kind == k].min(), length[g.kind == k].max()] if (g.kind == k).any() else [np.inf, 0.0] for k in range(3)],
            dtype=np.float64,
        )
        self._torch_graphs: dict = {}

    # ------------------------------------------------------------------ public
    def __call__(self, speeds, root_nodes, root_times) -> torch.Tensor:
        """LAT (B, N) float32 ms on the device of ``speeds``: :meth:`solve` without the active roots."""
        return self.solve(speeds, root_nodes, root_times).lat

    def solve(self, speeds, root_nodes, root_times) -> EikonalResult:
        """LAT and active roots; see the class docstring for shapes and units."""
        speeds, root_nodes, root_times = self._validate(speeds, root_nodes, root_times)
        backend = self._backend_for(speeds)
        if backend == "tetra":
            if torch.is_grad_enabled() and (speeds.requires_grad or root_times.requires_grad):
                raise SimulationError(
                    f"{where(_SRC, 'backend')}: the 'tetra' backend has no gradients; use backend 'numba' or "
                    "'torch' for autograd, or call it under torch.no_grad() / with detached inputs"
                )
            lat = self._forward_tetra(speeds, root_nodes, root_times)
            active = active_roots(lat, root_nodes.to(lat.device), root_times.to(lat.device))
            return EikonalResult(lat=lat, active=active, backend=backend)
        lat = _EikonalFunction.apply(speeds, root_times, self, root_nodes, backend)
        active = active_roots(lat.detach(), root_nodes.to(lat.device), root_times.detach().to(lat.device))
        return EikonalResult(lat=lat, active=active, backend=backend)

    # ------------------------------------------------------------------ internals
    def _backend_for(self, speeds) -> str:
        if self.backend == "auto":
            return "torch" if speeds.is_cuda else "numba"
        return self.backend

    def _validate(self, speeds, root_nodes, root_times):
        if not isinstance(speeds, torch.Tensor):
            speeds = torch.as_tensor(np.asarray(speeds, dtype=np.float32))
        if not torch.is_floating_point(speeds):
            speeds = speeds.to(torch.float32)
        device = speeds.device
        root_nodes = torch.as_tensor(root_nodes, device=device)
        if not isinstance(root_times, torch.Tensor):
            root_times = torch.as_tensor(np.asarray(root_times, dtype=np.float32), device=device)
        root_times = root_times.to(device)
        if speeds.ndim not in (1, 2) or speeds.shape[-1] != len(SPEED_NAMES):
            raise SimulationError(
                f"{where(_SRC, 'speeds')}: expected shape (B, 5) or (5,) in order {SPEED_NAMES}, got {tuple(speeds.shape)}"
            )
        if root_nodes.dtype.is_floating_point or root_nodes.dtype == torch.bool:
            raise SimulationError(f"{where(_SRC, 'root_nodes')}: expected integer node indices, got {root_nodes.dtype}")
        if root_nodes.ndim not in (1, 2) or root_nodes.shape[-1] == 0:
            raise SimulationError(
                f"{where(_SRC, 'root_nodes')}: expected shape (B, R) or (R,) with R >= 1, got {tuple(root_nodes.shape)}"
            )
        if root_times.shape != root_nodes.shape:
            raise SimulationError(
                f"{where(_SRC, 'root_times')}: expected the shape of root_nodes {tuple(root_nodes.shape)}, "
                f"got {tuple(root_times.shape)}"
            )
        sp2 = speeds if speeds.ndim == 2 else speeds[None]
        rn2 = root_nodes if root_nodes.ndim == 2 else root_nodes[None]
        rt2 = root_times if root_times.ndim == 2 else root_times[None]
        b = max(sp2.shape[0], rn2.shape[0])
        if sp2.shape[0] not in (1, b) or rn2.shape[0] not in (1, b):
            raise SimulationError(
                f"{where(_SRC, 'speeds')}: batch sizes disagree: speeds {sp2.shape[0]}, root_nodes {rn2.shape[0]}"
            )
        with torch.no_grad():
            bad = ~torch.isfinite(sp2) | (sp2 <= 0)
            if bad.any():
                i, a = (int(x) for x in torch.nonzero(bad)[0])
                raise SimulationError(
                    f"{where(_SRC, 'speeds')}: expected finite positive speeds (mm/ms); particle {i} "
                    f"has {SPEED_NAMES[a]} = {float(sp2[i, a])}"
                )
            rn = rn2.to(torch.int64)
            if ((rn < -1) | (rn >= self.n_nodes)).any():
                raise SimulationError(
                    f"{where(_SRC, 'root_nodes')}: expected node indices in [0, {self.n_nodes}) or -1 "
                    f"(padding), got range [{int(rn.min())}, {int(rn.max())}]"
                )
            empty = (rn < 0).all(1)
            if empty.any():
                raise SimulationError(f"{where(_SRC, 'root_nodes')}: particle {int(torch.nonzero(empty)[0])} has no root node")
            badt = (rn >= 0) & ~torch.isfinite(rt2)
            if badt.any():
                raise SimulationError(
                    f"{where(_SRC, 'root_times')}: expected finite times (ms) for every root; particle "
                    f"{int(torch.nonzero(badt)[0][0])} has {float(rt2[badt][0])}"
                )
        sp2 = sp2.expand(b, -1)
        rn = rn.expand(b, -1).contiguous()
        rt2 = rt2.to(torch.float32).expand(b, -1)
        return sp2, rn, rt2

    def _torch_graph(self, device):
        key = str(device)
        if key not in self._torch_graphs:
            self._torch_graphs[key] = tk.TorchGraph(self.graph, device)
        return self._torch_graphs[key]

    @staticmethod
    def _w(speeds64: np.ndarray) -> np.ndarray:
        w = np.empty_like(speeds64)
        w[:, :3] = 1.0 / speeds64[:, :3] ** 2
        w[:, 3:] = 1.0 / speeds64[:, 3:]
        return w

    def _forward_tetra(self, speeds, root_nodes, root_times):
        """(B, N) float32 LAT of the tetrahedral solver, on the device of ``speeds``."""
        iperm = self._iperm.to(root_nodes.device)
        rn_int = torch.where(root_nodes >= 0, iperm[root_nodes.clamp(min=0)], torch.full_like(root_nodes, -1))
        v = np.ascontiguousarray(speeds.detach().cpu().to(torch.float64).numpy())
        rn = np.ascontiguousarray(rn_int.cpu().numpy().astype(np.int32))
        rt = np.ascontiguousarray(root_times.detach().cpu().numpy().astype(np.float32))
        out = np.empty((v.shape[0], self.n_nodes), np.float32)
        pops = np.zeros(v.shape[0], np.int64)
        m = self.tetra
        indptr, fast_ptr, sparse_ptr, nbr, coef, perm = self._nb
        tt.tetra_batch(
            indptr,
            fast_ptr,
            sparse_ptr,
            nbr,
            coef,
            perm,
            m.tets,
            m.frame_coords,
            m.inc_ptr,
            m.inc,
            m.seg_ptr,
            m.seg,
            m.seg_gram,
            v,
            rn,
            rt,
            self.rtol,
            self.reopen,
            out,
            pops,
        )
        self.last_pops = pops
        return torch.from_numpy(out).to(speeds.device)

    def _forward(self, speeds, root_nodes, root_times, record, backend):
        """(B, N) float32 LAT on the device of ``speeds``, plus what the backward pass needs."""
        iperm = self._iperm.to(root_nodes.device)
        rn_int = torch.where(root_nodes >= 0, iperm[root_nodes.clamp(min=0)], torch.full_like(root_nodes, -1))
        if backend == "numba":
            v = speeds.detach().cpu().to(torch.float64).numpy()
            w = self._w(v).astype(np.float32)
            rn = np.ascontiguousarray(rn_int.cpu().numpy().astype(np.int32))
            rt = np.ascontiguousarray(root_times.cpu().numpy().astype(np.float32))
            b, n = w.shape[0], self.n_nodes
            out = np.empty((b, n), np.float32)
            if record:
                parent = np.empty((b, n), np.int32)
                order = np.empty((b, n), np.int32)
            else:
                parent = order = np.empty((1, 1), np.int32)
            indptr, fast_ptr, sparse_ptr, nbr, coef, perm = self._nb
            if self.queue == "bucket":
                nb.dial_batch(
                    indptr, fast_ptr, sparse_ptr, nbr, coef, perm, self._bounds, w, v, rn, rt, out, record, parent, order
                )
            else:
                nb.heap_batch(indptr, fast_ptr, sparse_ptr, nbr, coef, perm, w, rn, rt, out, record, parent, order)
            lat = torch.from_numpy(out).to(speeds.device)
            return lat, ("numba", w, v, parent, order) if record else None
        tg = self._torch_graph(speeds.device)
        v = speeds.detach().to(torch.float32)
        w = torch.cat([1.0 / v[:, :3] ** 2, 1.0 / v[:, 3:]], dim=1)
        rt = root_times.to(torch.float32)
        budget = tk.CHUNK_ELEMENTS.get(speeds.device.type, tk.CHUNK_ELEMENTS["cpu"])
        chunk = max(1, budget // max(1, tg.src.numel()))
        lats, parents = [], []
        for s in range(0, w.shape[0], chunk):
            sl = slice(s, s + chunk)
            t, _ = tk.relax(tg, w[sl], rn_int[sl], rt[sl])
            if record:
                act = active_roots(t, rn_int[sl], rt[sl])
                parents.append(tk.tree(tg, w[sl], t, rn_int[sl], rt[sl], act))
            lats.append(t.index_select(1, tg.iperm))
        lat = torch.cat(lats)
        return lat, ("torch", w, v, torch.cat(parents), None) if record else None

    def _backward(self, speeds, aux, grad_lat, n_roots):
        kind, w, v, parent, order = aux
        if kind == "numba":
            g = np.ascontiguousarray(grad_lat.detach().cpu().to(torch.float32).numpy())
            b = g.shape[0]
            gv = np.zeros((b, 5), np.float64)
            gt = np.zeros((b, n_roots), np.float64)
            nb.backward_batch(self.graph.row, self.graph.coef, self.graph.kind, self._nb[5], w, v, g, parent, order, gv, gt)
            dev = speeds.device
            return torch.from_numpy(gv).to(dev), torch.from_numpy(gt).to(dev, torch.float32)
        tg = self._torch_graph(speeds.device)
        g_int = grad_lat.to(torch.float32).index_select(1, torch.as_tensor(self.graph.perm, device=grad_lat.device))
        # grad_lat is in original order; internal node k is original perm[k].
        gv, gt = tk.backward(tg, w, v, parent, g_int, n_roots)
        return gv, gt
