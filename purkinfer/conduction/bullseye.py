"""Bull's-eye segments: 17 AHA-like endocardial segments per ventricle from Cobiveco (ab, rt).

The paper (appendix 8.2, Fig. A1) maps the AHA 17-segment model (Cerqueira et al. 2002) onto
Cobiveco's coordinates, symmetrically for LV and RV; the figure gives no numbers, so the layout
below is ours and follows the AHA construction on the Cobiveco conventions:

- Rings along ``ab`` (apex 0 -> base 1): basal ``[0.7, 1]``, mid ``[0.4, 0.7)``, apical
  ``[0.1, 0.4)``, apex cap ``[0, 0.1)``. The mid/apical boundary is the LV "apical" threshold of
  the routing rules (ab 0.4).
- Sectors along ``rt``: Cobiveco's septum spans rt 2/3 -> 1 (anterior -> posterior junction) and
  the free wall 0 -> 2/3 (posterior -> anterior), so six sectors of width 1/6 starting at rt 0
  are, in AHA terms, inferior [0, 1/6), inferolateral [1/6, 2/6), anterolateral [2/6, 3/6),
  anterior [3/6, 4/6), anteroseptal [4/6, 5/6), inferoseptal [5/6, 1). The apical ring has four
  90-degree sectors centred on the septum (rt 5/6): septal, inferior, lateral, anterior.

Numbering follows AHA: basal 1 anterior, 2 anteroseptal, 3 inferoseptal, 4 inferior,
5 inferolateral, 6 anterolateral; mid 7-12 in the same order; apical 13 anterior, 14 septal,
15 inferior, 16 lateral; 17 apex.
"""

from __future__ import annotations

import numpy as np

#: Segment number -> AHA name.
BULLSEYE_SEGMENTS = {
    1: "basal anterior",
    2: "basal anteroseptal",
    3: "basal inferoseptal",
    4: "basal inferior",
    5: "basal inferolateral",
    6: "basal anterolateral",
    7: "mid anterior",
    8: "mid anteroseptal",
    9: "mid inferoseptal",
    10: "mid inferior",
    11: "mid inferolateral",
    12: "mid anterolateral",
    13: "apical anterior",
    14: "apical septal",
    15: "apical inferior",
    16: "apical lateral",
    17: "apex",
}
#: ab ring boundaries: apex cap < RING_AB[0] <= apical < RING_AB[1] <= mid < RING_AB[2] <= basal.
RING_AB = (0.1, 0.4, 0.7)
# sector k = floor(6 rt) -> AHA position within a 6-sector ring (0 = anterior ... 5 = anterolateral)
_SIX = np.array([3, 4, 5, 0, 1, 2])  # inferior, inferolateral, anterolateral, anterior, anteroseptal, inferoseptal
# apical: quarter k of (rt - (5/6 - 1/8)) mod 1 -> septal, inferior, lateral, anterior
_FOUR = np.array([14, 15, 16, 13])


def bullseye_segments(ab, rt) -> np.ndarray:
    """(n,) int8 segment 1..17 for coordinates ``ab``, ``rt`` of shape (n,).

    Combine with the ventricle (``tv`` or the endocardial masks) to get the 17 x 2 chart.
    """
    ab = np.asarray(ab, dtype=np.float64)
    rt = np.asarray(rt, dtype=np.float64) % 1.0
    six = np.minimum((rt * 6.0).astype(np.int64), 5)
    pos = _SIX[six]  # 0 anterior, 1 anteroseptal, ..., 5 anterolateral
    quarter = np.minimum((((rt - (5.0 / 6.0 - 0.125)) % 1.0) * 4.0).astype(np.int64), 3)
    seg = np.where(ab >= RING_AB[2], 1 + pos, np.where(ab >= RING_AB[1], 7 + pos, _FOUR[quarter]))
    seg = np.where(ab < RING_AB[0], 17, seg)
    return seg.astype(np.int8)
