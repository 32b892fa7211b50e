"""Completing a heart's fields: what a mesh's files or arrays lack is computed here, in one way for
every loader (:func:`~purkinfer.geometry.loaders_vtk.load_vtk_heart`, the surface loader and
:func:`~purkinfer.geometry.from_arrays.heart_from_arrays`).

* Ventricular coordinates ``ab rt tm tv``: Laplace-Dirichlet solves on the mesh
  (:func:`purkinfer.geometry.coordinates.ventricular_coordinates`).
* The fibre frame (:func:`complete_frame`): without fibres, the whole frame is rule-based (helix
  +60° endo to -60° epi, :func:`purkinfer.geometry.coordinates.fibres_from_coordinates`); with
  fibres but no sheet, the sheet is the transmural direction made orthogonal to the fibre; a given
  sheet is re-orthonormalised against the fibre; normal = fibre x sheet. Given fibres are kept, and
  their sign-free angle to the rule-based ones is reported.

Before anything is computed, :func:`check_geometry` runs the mesh checks
(:func:`purkinfer.geometry.mesh_checks.check_mesh`) on the loader's dict: every loader (VTK/VTU,
openCARP and arrays through :func:`~purkinfer.geometry.from_arrays.heart_from_arrays`, the Camps
CSV layout, surfaces) calls it once, so all repair and refuse the same way, and the report travels
to :attr:`purkinfer.geometry.heart.Heart.mesh_report`.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..errors import GeometryError, where
from .fibres import angle_between_deg, orthogonal_frame

log = logging.getLogger(__name__)

#: Per-node fields of a loader's dict that the mesh checks renumber.
NODE_FIELDS = ("fibre", "sheet", "normal", "ab", "rt", "tm", "tv", "lv_endocardium", "rv_endocardium")


def check_geometry(geo: dict, source: str | None, landmarks: dict | None = None):
    """Run the mesh checks on a loader's dict and apply the repairs in place.

    ``geo`` holds ``nodes`` (N, 3) mm, ``tetrahedra`` (M, 4), the per-node fields of
    :data:`NODE_FIELDS` it has (None allowed) and ``electrodes``; ``landmarks`` (base, apex,
    epicardium (N,) bool masks, in place too) are renumbered alike, and an ``epicardium`` among them
    is the set the endocardia must not touch. Stores the report as ``geo["mesh_report"]`` and
    returns it (:class:`~purkinfer.geometry.mesh_checks.MeshReport`). Raises
    :class:`GeometryError` on a defect that cannot be repaired.
    """
    from .mesh_checks import check_mesh

    landmarks = {} if landmarks is None else landmarks
    fields = {k: geo[k] for k in NODE_FIELDS if k in geo}
    fields.update({k: v for k, v in landmarks.items() if v is not None})
    checked = check_mesh(geo["nodes"], geo["tetrahedra"], fields, electrodes=geo.get("electrodes"), source=source)
    geo["nodes"], geo["tetrahedra"] = checked.nodes, checked.tetrahedra
    for key, value in checked.fields.items():
        if key in landmarks:
            landmarks[key] = value
        else:
            geo[key] = value
    geo["mesh_report"] = checked.report
    return checked.report


def complete_frame(
    nodes: np.ndarray,
    tetrahedra: np.ndarray,
    coordinates: dict,
    fibre: np.ndarray | None,
    sheet: np.ndarray | None,
    report: dict | None = None,
):
    """Fibre, sheet and normal ((N, 3) unit vectors each) from what is given, and what was computed.

    Args:
        nodes: (N, 3) mm.
        tetrahedra: (M, 4) node indices (the rule-based frame takes its gradients on them).
        coordinates: ``{"ab", "tm", ...: (N,)}`` ventricular coordinates (the rule-based frame
            needs ``ab`` and ``tm``).
        fibre: (N, 3) unit fibres at the nodes, or None (then the whole frame is rule-based).
        sheet: (N, 3) sheet directions at the nodes (need not be orthogonal to the fibre), or None.
        report: a dict that receives ``fibre_agreement_with_rule_based_deg`` (median, p90 of the
            sign-free angle between given and rule-based fibres) and, when ``tm`` gives no
            transmural direction (e.g. constant on a test block), ``rule_based_fibres`` saying so.

    Returns:
        ``(fibre, sheet, normal, computed)``: ``computed`` lists what was computed (sentences).

    Without a transmural direction, given fibres without a sheet get any direction orthogonal to
    them; without fibres that is a :class:`GeometryError`.
    """
    from .coordinates import fibres_from_coordinates

    rule = None
    try:
        if np.ptp(coordinates["tm"]) == 0:
            raise GeometryError(f"{where(None, 'tm')}: the transmural coordinate is constant")
        rule = fibres_from_coordinates(nodes, tetrahedra, coordinates)
    except GeometryError as exc:
        if fibre is None:
            raise
        if report is not None:
            report["rule_based_fibres"] = f"not available ({exc})"
    if fibre is None:
        f, s, n = rule
        return f, s, n, ["rule-based fibre/sheet/normal (helix +60 endo to -60 epi)"]
    computed = []
    if rule is not None and report is not None:
        angle = angle_between_deg(fibre, rule[0])
        report["fibre_agreement_with_rule_based_deg"] = {
            "median": round(float(np.median(angle)), 2),
            "p90": round(float(np.percentile(angle, 90)), 2),
        }
    if sheet is None:
        direction = rule[1] if rule is not None else np.cross(fibre, [0.267, 0.535, 0.802])
        sheet, normal = orthogonal_frame(fibre, direction)
        computed.append("sheet = transmural direction orthogonal to the shipped fibres, normal = fibre x sheet")
    else:
        sheet, normal = orthogonal_frame(fibre, sheet)
    return fibre, sheet, normal, computed


def complete_fields(geo: dict, missing: list[str], source: str, surfaces: dict | None = None, report: dict | None = None) -> str:
    """Fill in ``geo`` (a loader's dict of ``nodes``, ``tetrahedra``, endocardial masks, ``fibre``,
    ``sheet``, ``normal`` and the coordinates it has; in place) what the files lack; returns a
    sentence saying what was computed.

    The ventricular coordinates are computed on the mesh (``surfaces`` may give the solver's
    ``base``/``epicardium``/``apex`` masks); those named in ``missing`` are stored and the computed
    ones drive :func:`complete_frame`. Shipped fields are never overwritten. With a ``report``
    dict, the agreement of shipped fibres with the rule-based ones is stored there.
    """
    from .coordinates import ventricular_coordinates

    t0 = time.perf_counter()
    surfaces = surfaces or {}
    coords = ventricular_coordinates(
        geo["nodes"],
        geo["tetrahedra"],
        geo["lv_endocardium"],
        geo["rv_endocardium"],
        surfaces.get("base"),
        surfaces.get("epicardium"),
        apex=surfaces.get("apex"),
        source=source,
        return_details=True,
    )
    done = []
    for name in missing:
        geo[name] = np.asarray(coords[name], dtype=np.float64)
    if missing:
        done.append(f"{', '.join(missing)} from Laplace-Dirichlet coordinates")
    geo["fibre"], geo["sheet"], geo["normal"], computed = complete_frame(
        geo["nodes"], geo["tetrahedra"], coords, geo["fibre"], geo["sheet"], report
    )
    done += computed
    log.info("%s: computed %s in %.1f s", source, "; ".join(done), time.perf_counter() - t0)
    return "; ".join(done) + f" ({time.perf_counter() - t0:.1f} s)"
