"""Independent ECG references shared by the pseudo-ECG tests: electrodes on a sphere, the
Gima–Rudy integral evaluated directly per tetrahedron, the textbook 12-lead definitions."""

import numpy as np


def standard_electrodes(centre, radius=150.0):
    """RA, LA, LL and V1..V6 on a sphere around ``centre`` (directions roughly anatomical)."""
    dirs = {
        "RA": [-1, 1, 0.3],
        "LA": [1, 1, 0.3],
        "LL": [0.3, -1, 0.0],
        "V1": [-0.3, 0, 1],
        "V2": [0, 0, 1],
        "V3": [0.3, 0, 1],
        "V4": [0.6, -0.2, 0.8],
        "V5": [0.9, -0.2, 0.4],
        "V6": [1, -0.2, 0],
    }
    return {k: np.asarray(centre) + radius * np.asarray(v, float) / np.linalg.norm(v) for k, v in dirs.items()}


def direct_tet_integral(nodes, tets, vm, electrode):
    """phi = Σ_k V_k ∇Vm_k · (c_k - e)/|c_k - e|³ with ∇Vm_k from a 3×3 solve (independent of the
    face-normal formula the library uses)."""
    p = nodes[tets]
    m = p[:, 1:] - p[:, :1]  # rows: edge vectors
    dv = vm[tets[:, 1:]] - vm[tets[:, :1]]
    grad = np.linalg.solve(m, dv[..., None])[..., 0]
    vol = np.abs(np.linalg.det(m)) / 6.0
    d = p.mean(1) - electrode
    g = d / np.linalg.norm(d, axis=1, keepdims=True) ** 3
    return float(np.sum(vol * np.einsum("md,md->m", grad, g)))


# ----------------------------------------------------------------------------- lead field


def textbook_leads(phi):
    ra, la, ll = phi["RA"], phi["LA"], phi["LL"]
    wct = (ra + la + ll) / 3
    out = {
        "I": la - ra,
        "II": ll - ra,
        "III": ll - la,
        "aVR": ra - (la + ll) / 2,
        "aVL": la - (ra + ll) / 2,
        "aVF": ll - (ra + la) / 2,
    }
    out.update({f"V{i}": phi[f"V{i}"] - wct for i in range(1, 7)})
    return out
