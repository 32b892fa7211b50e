"""Export a monodomain twin (voxel grid, conductivities, Purkinje network, stimuli) as input for
MonoAlg3D and openCARP. Lengths are written in µm, as both tools read them.

:func:`write_monoalg3d` — a MonoAlg3D (rsachetto/MonoAlg3D_C, read at 66c6baa) input set:

- ``twin.ini``: [main] (dt_pde ms, simulation_time ms, beta µm⁻¹, cm µF/cm²), [save_result],
  [update_monodomain], [assembly_matrix] (sigma_l/t/n in mS/µm = S/m × 1e-3, the per-cell fibre
  file, ``fast_endo_layer_scale`` = the endocardial factor), [linear_system_solver], [domain]
  (``initialize_grid_with_custom_mesh``), [ode_solver], [stim_*] tissue stimuli, and with a
  network [purkinje] (rpmj kΩ, nmin_pmj/nmax_pmj, network and PMJ files), [purkinje_ode_solver],
  [purkinje_linear_system_solver], [purkinje_stim_his], [purkinje_extra_data].
- ``tissue.alg``: the mesh as ``initialize_grid_with_custom_mesh`` reads it (``domain_helpers.c``):
  one line per cell ``cx,cy,cz,hx,hy,hz,label,tm`` — centre and half edge in µm, then the
  ``num_extra_fields = 2`` fields, which ``generic_custom_data`` stores per cell in file order.
  MonoAlg3D matches each line to a cell of its octree, whose cells are centred at
  ``(i + ½)·dx`` from 0, so the centres are written relative to ``grid.origin``: **the whole
  MonoAlg3D frame is the purkinfer frame shifted by −origin** (network and stimuli included).
  ``label``: 0 endo, 1 mid, 2 epi (:func:`transmural_labels` of the grid's ``tm``; 0 without
  one) and **3 for the fast endocardial layer**, the tag the ``*_with_fast_endocardium_layer``
  assembly functions scale (they read the first extra field as ``dti_transmurality_labels``, a
  float: this holds for MonoAlg3D's default single-precision ``real``).
- ``fibres.txt``: ``fibers_file`` — one line per mesh line, ``f s n`` (9 numbers, unit vectors),
  read by ``read_fibers`` in ``assembly_common.c``.
- ``stim_<k>.txt``: ``set_stim_from_file`` files — a count, then the exact centres (µm) of the
  stimulated cells (MonoAlg3D compares them exactly with its cell centres). The current is
  written negated: MonoAlg3D's stimulus convention is negative = depolarising (its examples use
  −53 for the paper's 53 µA/µF); purkinfer's amplitudes are positive.
- ``purkinje.vtk`` / ``pmjs.vtk``: :func:`purkinfer.conduction.export.write_monoalg3d_network`
  and :func:`~purkinfer.conduction.export.write_monoalg3d_pmjs` (µm, shifted as above), the PMJ
  file carrying per-PMJ ``Rpmj`` (kΩ) and ``Nmin_pmj`` (= N_PMJ). With a PMJ location file
  MonoAlg3D links each active terminal to its ``Nmin_pmj`` nearest untaken tissue cells
  (``link_purkinje_to_tissue_using_pmj_locations``) and divides the PMJ current by
  ``pmj_scale``, which is therefore written as 1.

Paths in the .ini are absolute (MonoAlg3D resolves ``library_file`` against its own folder, so it
is normally run from there). What MonoAlg3D (at that commit) cannot take from these files:
the transmural labels for the ionic model — its ``set_extra_data_mixed_torord_*`` functions
assign endo/mid/epi by x position (slabs), so a transmural heart needs an extra-data function
that reads mesh field 0 (not shipped); the ``minimal_model`` (Bueno-Orovio) library runs all
cells as ENDO without extra data and uses τ_fi × 1.5 (``minimal_model.c``); ``ten_tusscher_2006``
has one parameter set and ToR-ORd one single-type library (endo; ``tor_ord:epi``/``:mid`` are
refused), so a requested cell type is not always honoured (the .ini header says so); the His pulse is
applied to Purkinje cells ``0..n−1`` in MonoAlg3D's numbering (``stim_if_id_less_than``), not
to purkinfer's "n elements nearest the junction".

:func:`write_opencarp` — openCARP input:

- ``<stem>.pts``: node count, then ``x y z`` per node in µm (absolute purkinfer frame × 1000).
- ``<stem>.elem``: element count, then ``Hx n0 … n7 tag`` per cube, nodes in VTK hexahedron
  order (bottom face (0,0,0) (1,0,0) (1,1,0) (0,1,0) counter-clockwise seen from +z, then the top
  face above it — the order purkinfer's openCARP reader assumes); tag 1 myocardium, 2 fast
  endocardium.
- ``<stem>.lon``: header ``2``, then ``fx fy fz sx sy sz`` per element.
- ``<stem>_stim<k>.vtx``: count, ``intra``, then the 0-based nodes of the stimulated cubes.
- ``<stem>.par``: ``meshname``, monodomain (``bidomain = 0``, ``bidm_eqv_mono = 0`` so the
  intracellular g is the monodomain conductivity), ``gregion`` 0/1 (tags 1/2) with g_il/g_it/g_in
  in S/m (region 1 × endo_factor), one ``imp_region`` (tags 1, 2) with the ionic model and
  ``cellSurfVolRatio`` (µm⁻¹), ``stimulus[k]`` (stimtype 0, start ms, duration ms, strength =
  amplitude µA/µF × Cm 1 µF/cm² = µA/cm², vtx_file), ``dt`` µs, ``tend`` ms.

What has no openCARP equivalent here: the Purkinje network, its PMJ coupling (R_PMJ/N_PMJ) and the
His stimulus (openCARP has no Purkinje–tissue coupling; use the ``roots`` stimuli instead); the
transmural endo/mid/epi labels (one ionic region; they would need more tags); and the
Bueno-Orovio and Trovato 2020 models (no LIMPET model of that name is known to us: the .par then
carries a comment and no ``im`` line, and openCARP's default model would run). Ionic model names
used: ``tenTusscherPanfilov`` (with ``flags=ENDO|MCELL|EPI``), ``MitchellSchaeffer`` and, for
ToR-ORd, ``ToRORd_fkatp`` (name as in openCARP's model list to our knowledge, not checked against
its source here).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..conduction.export import write_monoalg3d_network, write_monoalg3d_pmjs
from ..conduction.network import PurkinjeNetwork
from ..errors import ConfigError, where
from .cells import ALIASES, MODELS
from .grid import VoxelGrid
from .operators import CHI, CM, Conductivity
from .stimuli import Stimulus
from .transmural import transmural_labels

__all__ = ["FAST_ENDO_LABEL", "UM_PER_MM", "write_monoalg3d", "write_opencarp"]

UM_PER_MM = 1000.0
#: MonoAlg3D's transmural label of a fast-endocardium cell (``tag == 3`` in its assembly functions).
FAST_ENDO_LABEL = 3
#: openCARP region tags.
TAG_MYOCARDIUM, TAG_FAST_ENDO = 1, 2
#: purkinfer model -> MonoAlg3D model library (``shared_libs/lib<name>.so``) for one cell type.
_MONOALG3D_LIB = {
    "bueno_orovio": "minimal_model",
    "tentusscher2006": "ten_tusscher_2006",
    "tor_ord": "ToRORd_fkatp_endo",
    "mitchell_schaeffer": "mitchell_shaeffer_2003",
    "trovato2020": "trovato_2020",
}
#: Families with a mixed endo/mid/epi library: (library, extra-data function).
_MONOALG3D_MIXED = {"tor_ord": ("ToRORd_fkatp_mixed_endo_mid_epi", "set_extra_data_mixed_torord_fkatp_epi_mid_endo")}
#: What differs between a purkinfer model and the MonoAlg3D library it is exported as (read in its source).
_MONOALG3D_NOTES = {
    "bueno_orovio": [
        (
            "minimal_model: all cells ENDO without extra data (purkinfer's default cell type is epi), "
            "tau_fi x 1.5 (minimal_model.c)"
        )
    ],
    "tentusscher2006": ["ten_tusscher_2006: one parameter set (g_to 0.294, g_Ks 0.098); the cell type is not selectable"],
}
#: purkinfer model -> openCARP LIMPET model name (None: no equivalent).
_OPENCARP_IM = {
    "tentusscher2006": "tenTusscherPanfilov",
    "mitchell_schaeffer": "MitchellSchaeffer",
    "tor_ord": "ToRORd_fkatp",
    "bueno_orovio": None,
    "trovato2020": None,
}
_OPENCARP_FLAGS = {"endo": "ENDO", "epi": "EPI", "m": "MCELL", "mid": "MCELL"}
#: Corners of a unit cube in VTK hexahedron order.
_HEX_CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.int64)


# ---------------------------------------------------------------------------------------------- helpers
def _folder(folder, func: str) -> Path:
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".purkinfer_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"{where(func, 'folder')}: cannot write to {path} ({exc.strerror or exc})") from None
    return path.resolve()


def _model(spec: str, field: str, func: str) -> tuple[str, str | None]:
    """(canonical family, cell type or None) of a purkinfer model name like ``"tor_ord:endo"``."""
    name, _, celltype = str(spec).lower().partition(":")
    name = ALIASES.get(name, name)
    if name not in MODELS:
        raise ConfigError(
            f"{where(func, field)}: unknown cell model {spec!r}; expected one of "
            f"{sorted(MODELS)} (optionally ':endo', ':epi', ':m')"
        )
    return name, (celltype or None)


def _positive(value, field: str, func: str, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where(func, field)}: expected a positive number ({unit}), got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ConfigError(f"{where(func, field)}: expected a positive number ({unit}), got {value!r}")
    return v


def _check_common(grid, conductivity, stimuli, dt, t_end, func):
    if not isinstance(grid, VoxelGrid):
        raise ConfigError(f"{where(func, 'grid')}: expected a purkinfer.monodomain.VoxelGrid, got {type(grid).__name__}")
    if not isinstance(conductivity, Conductivity):
        raise ConfigError(
            f"{where(func, 'conductivity')}: expected a purkinfer.monodomain.Conductivity, got {type(conductivity).__name__}"
        )
    dt = _positive(dt, "dt", func, "ms")
    t_end = _positive(t_end, "t_end", func, "ms")
    stimuli = list(stimuli or ())
    for k, s in enumerate(stimuli):
        if not isinstance(s, Stimulus):
            raise ConfigError(f"{where(func, f'stimuli[{k}]')}: expected a purkinfer.monodomain.Stimulus, got {type(s).__name__}")
        cells = np.asarray(s.cells)
        if cells.size == 0 or cells.min() < 0 or cells.max() >= grid.n_cells:
            raise ConfigError(f"{where(func, f'stimuli[{k}]')}: cell numbers outside [0, {grid.n_cells}) ({s.name})")
    return dt, t_end, stimuli


def _num(x: float) -> str:
    return f"{float(x):.10g}"


def _ini(sections: list[tuple[str, list[tuple[str, object]]]], header: list[str]) -> str:
    out = [f"# {line}" if line else "#" for line in header]
    for name, items in sections:
        out += ["", f"[{name}]"]
        for key, value in items:
            if key.startswith("#"):
                out.append(f"; {value}")
            else:
                out.append(f"{key} = {value}")
    return "\n".join(out) + "\n"


def _labels(grid: VoxelGrid) -> np.ndarray:
    """(n,) MonoAlg3D transmural labels: 0/1/2 endo/mid/epi, 3 fast endocardium."""
    if "tm" in grid.coords:
        lab = transmural_labels(np.asarray(grid.coords["tm"], dtype=np.float64)).astype(np.int64)
    else:
        lab = np.zeros(grid.n_cells, np.int64)
    lab[np.asarray(grid.endocardium, bool)] = FAST_ENDO_LABEL
    return lab


# ---------------------------------------------------------------------------------------------- MonoAlg3D
def write_monoalg3d(
    folder,
    grid: VoxelGrid,
    conductivity: Conductivity,
    *,
    network: PurkinjeNetwork | None = None,
    purkinje_sigma: float | None = None,
    r_pmj=500.0,
    n_pmj=60,
    stimuli: Sequence[Stimulus] = (),
    his: Stimulus | None = None,
    tissue_model: str = "tor_ord",
    purkinje_model: str = "trovato2020",
    dt: float = 0.01,
    t_end: float = 200.0,
    purkinje_dx: float = 0.1,
    print_rate: int = 100,
    use_gpu: bool = True,
    name: str = "twin",
) -> dict[str, Path]:
    """Write a MonoAlg3D input set into ``folder`` (module docstring); returns ``{role: path}``
    (``ini``, ``mesh``, ``fibres``, ``stim_<k>`` and with a network ``network``, ``pmjs``).

    Args:
        folder: output folder (created if missing; it must be writable).
        grid: the tissue voxel grid (mm).
        conductivity: the tissue's conductivities (S/m) and endocardial factor.
        network: Purkinje tree (mm); needs ``purkinje_sigma`` (S/m).
        purkinje_sigma: the Purkinje cable's conductivity, S/m (needed with ``network``).
        r_pmj: PMJ resistance, kΩ (scalar or one per PMJ).
        n_pmj: tissue cells per PMJ (N_PMJ; scalar or one per PMJ; each PMJ gets its own cells).
        stimuli: tissue pulses (cells, start ms, duration ms, amplitude µA/µF, positive depolarises).
        his: a Purkinje pulse (e.g. :func:`~purkinfer.monodomain.his_stimulus`); its cell count,
            start, duration and amplitude are written (needs ``network``).
        tissue_model: purkinfer name, e.g. ``"tor_ord"`` (transmural: the mixed endo/mid/epi
            library) or ``"tor_ord:endo"``, ``"bueno_orovio"``, ``"tt06:epi"``.
        purkinje_model: purkinfer name of the Purkinje cell model, e.g. ``"trovato2020"``.
        dt: time step, ms (the PDE and ODE steps are both ``dt``).
        t_end: simulated time, ms.
        purkinje_dx: Purkinje element length MonoAlg3D resamples the network with, mm.
        print_rate: MonoAlg3D's ``print_rate``: results are saved every this many steps.
        use_gpu: run the tissue's linear and ODE solvers on the GPU (the Purkinje solvers run on
            the CPU either way).
        name: base name of the written files (``<name>.ini``, ``<name>_tissue.alg``, ...).
    """
    func = "write_monoalg3d"
    dt, t_end, stimuli = _check_common(grid, conductivity, stimuli, dt, t_end, func)
    purkinje_dx = _positive(purkinje_dx, "purkinje_dx", func, "mm")
    family, celltype = _model(tissue_model, "tissue_model", func)
    if network is not None and not isinstance(network, PurkinjeNetwork):
        raise ConfigError(
            f"{where(func, 'network')}: expected a purkinfer.conduction.PurkinjeNetwork, got {type(network).__name__}"
        )
    if network is not None:
        if purkinje_sigma is None:
            raise ConfigError(f"{where(func, 'purkinje_sigma')}: a Purkinje network needs its conductivity (S/m)")
        purkinje_sigma = _positive(purkinje_sigma, "purkinje_sigma", func, "S/m")
        p_family, _ = _model(purkinje_model, "purkinje_model", func)
        pmj = network.pmj_nodes
        if pmj.size == 0:
            raise ConfigError(f"{where(func, 'network')}: the network has no PMJ to couple")
        rp = (
            np.broadcast_to(np.asarray(r_pmj, dtype=np.float64), (pmj.size,))
            if np.ndim(r_pmj) == 0
            else np.asarray(r_pmj, dtype=np.float64)
        )
        if rp.shape != (pmj.size,) or not np.all(np.isfinite(rp) & (rp > 0)):
            raise ConfigError(
                f"{where(func, 'r_pmj')}: expected a positive resistance (kΩ) or one per PMJ ({pmj.size}), got {r_pmj!r}"
            )
        try:
            nn = np.broadcast_to(np.asarray(n_pmj, dtype=np.float64), (pmj.size,))
        except (TypeError, ValueError):
            nn = np.zeros(pmj.size)
        if not np.all(np.isfinite(nn) & (nn >= 1) & (np.mod(nn, 1) == 0)):
            raise ConfigError(
                f"{where(func, 'n_pmj')}: expected a positive whole number of cells (or one per PMJ, {pmj.size}), got {n_pmj!r}"
            )
        nn = nn.astype(np.int64)
        if nn.sum() > grid.n_cells:
            raise ConfigError(
                f"{where(func, 'n_pmj')}: {pmj.size} PMJs need {int(nn.sum())} tissue cells, the grid has "
                f"{grid.n_cells} (MonoAlg3D gives each PMJ its own cells)"
            )
    elif his is not None:
        raise ConfigError(f"{where(func, 'his')}: a His stimulus needs a Purkinje network")
    if his is not None and not isinstance(his, Stimulus):
        raise ConfigError(f"{where(func, 'his')}: expected a purkinfer.monodomain.Stimulus, got {type(his).__name__}")
    if not stimuli and his is None:
        raise ConfigError(f"{where(func, 'stimuli')}: nothing is stimulated (give tissue stimuli or a His stimulus)")

    out = _folder(folder, func)
    paths: dict[str, Path] = {}
    # MonoAlg3D finds each mesh line's cell by exact equality with its octree centres (i + ½)·h, so h
    # is rounded to 1e-6 µm (0.35 mm × 1000 is 350.00000000000006 in floating point) and the
    # centres are built from that h (exact for whole-µm edges).
    h_um = round(grid.dx * UM_PER_MM, 6)
    centres = (grid.ijk + 0.5) * h_um  # MonoAlg3D frame: purkinfer mm − origin, in µm
    labels = _labels(grid)
    tm = np.asarray(grid.coords["tm"], dtype=np.float64) if "tm" in grid.coords else np.full(grid.n_cells, -1.0)

    mesh = out / f"{name}_tissue.alg"
    half = _num(h_um / 2)
    mesh.write_text(
        "".join(
            f"{x:.17g},{y:.17g},{z:.17g},{half},{half},{half},{lab},{t:.6g}\n" for (x, y, z), lab, t in zip(centres, labels, tm)
        )
    )
    paths["mesh"] = mesh
    fibres = out / f"{name}_fibres.txt"
    frame = np.concatenate([grid.fibre, grid.sheet, grid.normal], axis=1)
    fibres.write_text("".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in frame))
    paths["fibres"] = fibres

    s = conductivity
    coupled = network is not None
    assembly = [
        ("init_function", "set_initial_conditions_coupling_fvm" if coupled else "set_initial_conditions_fvm"),
        ("#", "conductivities in mS/um (= S/m x 1e-3); fibre frame per cell from fibers_file"),
        ("sigma_l", _num(s.fibre * 1e-3)),
        ("sigma_t", _num(s.sheet * 1e-3)),
        ("sigma_n", _num(s.normal * 1e-3)),
        ("fast_endo_layer_scale", _num(s.endo_factor)),
        ("fibers_file", str(fibres)),
    ]
    if coupled:
        assembly += [
            ("sigma_purkinje", _num(purkinje_sigma * 1e-3)),
            ("library_file", "shared_libs/libpurkinje_coupling_matrix_assembly.so"),
            ("main_function", "purkinje_coupling_with_anisotropic_sigma_and_fast_endocardium_layer_assembly_matrix"),
        ]
    else:
        assembly += [
            ("library_file", "shared_libs/libdefault_matrix_assembly.so"),
            ("main_function", "anisotropic_sigma_assembly_matrix_with_fast_endocardium_layer"),
        ]
    solver = [
        ("tolerance", "1e-16"),
        ("use_preconditioner", "no"),
        ("max_iterations", "500"),
        ("library_file", "shared_libs/libdefault_linear_system_solver.so"),
        ("use_gpu", "yes" if use_gpu else "no"),
        ("main_function", "conjugate_gradient"),
        ("init_function", "init_conjugate_gradient"),
        ("end_function", "end_conjugate_gradient"),
    ]
    results = out / "outputs"
    if coupled:
        save = [
            ("print_rate", print_rate),
            ("output_dir", str(results)),
            ("save_activation_time", "true"),
            ("save_apd", "false"),
            ("save_pvd", "true"),
            ("activation_threshold_tissue", "-50.0"),
            ("activation_threshold_purkinje", "-50.0"),
            ("apd_threshold_tissue", "-70.0"),
            ("apd_threshold_purkinje", "-70.0"),
            ("file_prefix", "V_Tissue"),
            ("file_prefix_purkinje", "V_Purkinje"),
            ("library_file", "shared_libs/libdefault_save_mesh_purkinje.so"),
            ("main_function", "save_purkinje_coupling_with_activation_times"),
            ("init_function", "init_save_purkinje_coupling_with_activation_times"),
            ("end_function", "end_save_purkinje_coupling_with_activation_times"),
        ]
    else:
        save = [
            ("print_rate", print_rate),
            ("mesh_print_rate", print_rate),
            ("mesh_format", "vtk"),
            ("output_dir", str(results)),
            ("activation_threshold", "-50.0"),
            ("apd_threshold", "-70.0"),
            ("main_function", "save_with_activation_times"),
            ("init_function", "init_save_with_activation_times"),
            ("end_function", "end_save_with_activation_times"),
        ]
    if celltype is None and family in _MONOALG3D_MIXED:
        lib, extra = _MONOALG3D_MIXED[family]
    else:
        lib, extra = _MONOALG3D_LIB[family], None
    notes = _MONOALG3D_NOTES.get(family, []) + _layer_scale_note(grid)
    if family == "tor_ord" and celltype not in (None, "endo"):
        raise ConfigError(
            f"{where(func, 'tissue_model')}: MonoAlg3D ships ToR-ORd for one cell type only as "
            f"ToRORd_fkatp_endo; got {tissue_model!r} (use 'tor_ord:endo' or 'tor_ord' for the mixed library)"
        )
    sections = [
        (
            "main",
            [
                ("num_threads", 6),
                ("dt_pde", _num(dt)),
                ("simulation_time", _num(t_end)),
                ("#", "beta in 1/um, cm in uF/cm^2 (purkinfer: chi 140 1/mm, Cm 0.01 uF/mm^2)"),
                ("beta", _num(CHI / UM_PER_MM)),
                ("cm", _num(CM * 100.0)),
                ("abort_on_no_activity", "false"),
                ("use_adaptivity", "false"),
            ],
        ),
        ("update_monodomain", [("main_function", "update_monodomain_default")]),
        ("save_result", save),
        ("assembly_matrix", assembly),
        ("linear_system_solver", solver),
        (
            "domain",
            [
                ("name", f"purkinfer {grid.name}"),
                ("main_function", "initialize_grid_with_custom_mesh"),
                ("mesh_file", str(mesh)),
                ("start_discretization", _num(h_um)),
                ("maximum_discretization", _num(h_um)),
                ("number_of_points", grid.n_cells),
                ("#", "extra fields per cell: transmural label (0 endo, 1 mid, 2 epi, 3 fast endo), tm"),
                ("num_extra_fields", 2),
            ],
        ),
        (
            "ode_solver",
            [
                ("dt", _num(dt)),
                ("use_gpu", "yes" if use_gpu else "no"),
                ("gpu_id", 0),
                ("library_file", f"shared_libs/lib{lib}.so"),
            ],
        ),
    ]
    if extra is not None:
        sections.append(
            (
                "extra_data",
                [
                    (
                        "#",
                        (
                            "MonoAlg3D assigns endo/mid/epi by x here (slabs); the mesh's "
                            "labels need an extra-data function reading mesh field 0"
                        ),
                    ),
                    ("main_function", extra),
                ],
            )
        )
    for k, st in enumerate(stimuli):
        cells = np.unique(np.asarray(st.cells, dtype=np.int64))
        stim_path = out / f"{name}_stim_{k}.txt"
        stim_path.write_text(f"{cells.size}\n" + "".join(f"{x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in centres[cells]))
        paths[f"stim_{k}"] = stim_path
        sections.append(
            (
                f"stim_{k}",
                [
                    ("#", f"{st.name}: {cells.size} cells; current negative = depolarising"),
                    ("start", _num(st.start)),
                    ("duration", _num(st.duration)),
                    ("current", _num(-st.amplitude)),
                    ("stim_file", str(stim_path)),
                    ("main_function", "set_stim_from_file"),
                ],
            )
        )
    if coupled:
        shifted = dataclasses.replace(network, points=np.asarray(network.points, np.float64) - grid.origin[None, :])
        paths["network"] = write_monoalg3d_network(shifted, out / f"{name}_purkinje.vtk")
        paths["pmjs"] = write_monoalg3d_pmjs(shifted, out / f"{name}_pmjs.vtk", rpmj_kohm=rp, nmin_pmj=nn)
        sections.append(
            (
                "purkinje",
                [
                    ("name", "purkinfer network"),
                    ("dx", _num(purkinje_dx * UM_PER_MM)),
                    ("#", "rpmj kOhm (per PMJ in pmj_location_file); pmj_scale divides the PMJ current, so 1"),
                    ("rpmj", _num(float(np.mean(rp)))),
                    ("asymm_ratio", "1.0"),
                    ("pmj_scale", "1.0"),
                    ("nmin_pmj", int(nn.min())),
                    ("nmax_pmj", int(nn.max())),
                    ("retro_propagation", "true"),
                    ("network_file", str(paths["network"])),
                    ("pmj_location_file", str(paths["pmjs"])),
                    ("library_file", "shared_libs/libdefault_purkinje.so"),
                    ("main_function", "initialize_purkinje_coupling_with_custom_mesh"),
                ],
            )
        )
        sections.append(
            (
                "purkinje_ode_solver",
                [
                    ("dt", _num(dt)),
                    ("adaptive", "false"),
                    ("use_gpu", "no"),
                    ("gpu_id", 0),
                    ("library_file", f"shared_libs/lib{_MONOALG3D_LIB[p_family]}.so"),
                ],
            )
        )
        sections.append(("purkinje_linear_system_solver", [(k, v) if k != "use_gpu" else (k, "no") for k, v in solver]))
        if p_family == "trovato2020":
            sections.append(("purkinje_extra_data", [("main_function", "set_extra_data_trovato")]))
        if his is not None:
            n_his = int(np.unique(np.asarray(his.cells)).size)
            sections.append(
                (
                    "purkinje_stim_his",
                    [
                        ("#", f"{his.name}: the first {n_his} Purkinje cells"),
                        ("start", _num(his.start)),
                        ("duration", _num(his.duration)),
                        ("current", _num(-his.amplitude)),
                        ("id_limit", n_his - 1),
                        ("main_function", "stim_if_id_less_than"),
                    ],
                )
            )
    header = [
        "purkinfer twin export for MonoAlg3D (rsachetto/MonoAlg3D_C); lengths in um.",
        (
            f"grid {grid.name}: {grid.n_cells} cells, dx {grid.dx} mm; MonoAlg3D frame = purkinfer frame (mm) "
            f"- origin ({', '.join(_num(v) for v in grid.origin)}) mm, x1000"
        ),
        f"tissue model {tissue_model!r}" + (f", Purkinje model {purkinje_model!r}" if coupled else ""),
        *notes,
    ]
    ini = out / f"{name}.ini"
    ini.write_text(_ini(sections, header))
    paths["ini"] = ini
    return paths


def _layer_scale_note(grid: VoxelGrid) -> list[str]:
    """The header line saying that the grid's per-cube fast-layer factors (``endo_scale``) are not
    written (both formats take one factor for the layer), or none when the layer has one factor."""
    if grid.endo_scale is None or not grid.endocardium.any():
        return []
    scale = np.asarray(grid.endo_scale, dtype=np.float64)[np.asarray(grid.endocardium, bool)]
    if np.allclose(scale, 1.0):
        return []
    other = int((~np.isclose(scale, 1.0)).sum())
    return [
        (
            f"NOT EXPORTED: the fast layer's per-cube factors ({scale.min():.4g}-{scale.max():.4g} x the endocardial "
            f"factor on {other} of {scale.size} cubes: the sparse region, the RV's own factor); this file's layer "
            "runs at the endocardial factor throughout"
        )
    ]


# ---------------------------------------------------------------------------------------------- openCARP
def _hex_mesh(grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray]:
    """(nodes (N, 3) lattice corner indices, hexes (n, 8) node numbers in VTK order)."""
    corners = grid.ijk[:, None, :] + _HEX_CORNERS[None, :, :]  # (n, 8, 3)
    keys = np.ravel_multi_index(corners.reshape(-1, 3).T, tuple(s + 1 for s in grid.shape))
    uniq, inverse = np.unique(keys, return_inverse=True)
    nodes = np.stack(np.unravel_index(uniq, tuple(s + 1 for s in grid.shape)), 1).astype(np.int64)
    return nodes, inverse.reshape(-1, 8)


def write_opencarp(
    folder,
    grid: VoxelGrid,
    conductivity: Conductivity,
    *,
    stimuli: Sequence[Stimulus] = (),
    tissue_model: str = "tor_ord",
    dt: float = 0.01,
    t_end: float = 200.0,
    stem: str = "heart",
) -> dict[str, Path]:
    """Write the voxel mesh and a monodomain parameter file for openCARP into ``folder`` (module
    docstring); returns ``{role: path}``: ``pts``, ``elem``, ``lon``, ``par`` and ``vtx_<k>``.

    Args:
        folder: output folder (created if missing; it must be writable).
        grid: the tissue voxel grid (mm).
        conductivity: its conductivities (S/m, endocardial region × endo_factor).
        stimuli: tissue pulses (start ms, duration ms, amplitude µA/µF, positive depolarises).
        tissue_model: purkinfer cell model name (``"tt06:epi"``, ``"tor_ord"``, ...).
        dt: time step, ms (written as ``dt`` in µs).
        t_end: simulated time, ms (written as ``tend``).
        stem: base name of the mesh files.
    """
    func = "write_opencarp"
    dt, t_end, stimuli = _check_common(grid, conductivity, stimuli, dt, t_end, func)
    family, celltype = _model(tissue_model, "tissue_model", func)
    if not str(stem) or "/" in str(stem) or str(stem) != str(stem).strip():
        raise ConfigError(f"{where(func, 'stem')}: expected a plain file name, got {stem!r}")
    out = _folder(folder, func)
    nodes, hexes = _hex_mesh(grid)
    xyz = (grid.origin[None, :] + nodes * grid.dx) * UM_PER_MM
    tags = np.where(np.asarray(grid.endocardium, bool), TAG_FAST_ENDO, TAG_MYOCARDIUM)
    base = out / stem
    paths: dict[str, Path] = {}
    paths["pts"] = base.with_name(f"{stem}.pts")
    paths["pts"].write_text(f"{len(xyz)}\n" + "".join(f"{x:.10g} {y:.10g} {z:.10g}\n" for x, y, z in xyz))
    paths["elem"] = base.with_name(f"{stem}.elem")
    paths["elem"].write_text(
        f"{len(hexes)}\n" + "".join("Hx " + " ".join(str(int(v)) for v in h) + f" {int(t)}\n" for h, t in zip(hexes, tags))
    )
    paths["lon"] = base.with_name(f"{stem}.lon")
    fs = np.concatenate([grid.fibre, grid.sheet], axis=1)
    paths["lon"].write_text("2\n" + "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in fs))

    s = conductivity
    lines = [
        "# purkinfer twin export for openCARP: monodomain; lengths um, conductivities S/m, dt us, tend ms",
        f"# grid {grid.name}: {grid.n_cells} hexahedra (tag 1 myocardium, 2 fast endocardium), dx {grid.dx} mm",
        "# not exported (no openCARP equivalent): Purkinje network, PMJ coupling, His stimulus, transmural labels",
        *(f"# {line}" for line in _layer_scale_note(grid)),
        f"meshname = {base}",
        "bidomain = 0",
        "bidm_eqv_mono = 0",
        "parab_solve = 1",
        f"dt = {_num(dt * 1000.0)}",
        f"tend = {_num(t_end)}",
        "",
        "num_gregions = 2",
    ]
    for r, (label, tag, factor) in enumerate(
        (("myocardium", TAG_MYOCARDIUM, 1.0), ("fast_endocardium", TAG_FAST_ENDO, s.endo_factor))
    ):
        lines += [
            f'gregion[{r}].name = "{label}"',
            f"gregion[{r}].num_IDs = 1",
            f"gregion[{r}].ID[0] = {tag}",
            f"gregion[{r}].g_il = {_num(s.fibre * factor)}",
            f"gregion[{r}].g_it = {_num(s.sheet * factor)}",
            f"gregion[{r}].g_in = {_num(s.normal * factor)}",
        ]
    im = _OPENCARP_IM.get(family)
    lines += [
        "",
        "num_imp_regions = 1",
        'imp_region[0].name = "tissue"',
        "imp_region[0].num_IDs = 2",
        f"imp_region[0].ID[0] = {TAG_MYOCARDIUM}",
        f"imp_region[0].ID[1] = {TAG_FAST_ENDO}",
        f"imp_region[0].cellSurfVolRatio = {_num(CHI / UM_PER_MM)}",
    ]
    if im is None:
        lines.append(f"# purkinfer model {tissue_model!r} has no openCARP equivalent: set imp_region[0].im by hand")
    else:
        lines.append(f"imp_region[0].im = {im}")
        if family == "tentusscher2006":
            flag = _OPENCARP_FLAGS.get(celltype or "epi")
            if flag is None:
                raise ConfigError(f"{where(func, 'tissue_model')}: unknown ten Tusscher cell type {celltype!r}")
            lines.append(f'imp_region[0].im_param = "flags={flag}"')
        elif celltype is not None:
            lines.append(f"# cell type {celltype!r} is not set: openCARP's {im} parameters decide it")
    lines += ["", f"num_stim = {len(stimuli)}"]
    for k, st in enumerate(stimuli):
        cells = np.unique(np.asarray(st.cells, dtype=np.int64))
        vtx_nodes = np.unique(hexes[cells].ravel())
        vtx = base.with_name(f"{stem}_stim{k}.vtx")
        vtx.write_text(f"{vtx_nodes.size}\nintra\n" + "".join(f"{int(v)}\n" for v in vtx_nodes))
        paths[f"vtx_{k}"] = vtx
        lines += [
            f'stimulus[{k}].name = "{st.name}"',
            f"stimulus[{k}].stimtype = 0",
            f"stimulus[{k}].start = {_num(st.start)}",
            f"stimulus[{k}].duration = {_num(st.duration)}",
            f"stimulus[{k}].strength = {_num(st.amplitude * CM * 100.0)}",
            f"stimulus[{k}].vtx_file = {vtx.with_suffix('')}",
        ]
    paths["par"] = base.with_name(f"{stem}.par")
    paths["par"].write_text("\n".join(lines) + "\n")
    return paths
