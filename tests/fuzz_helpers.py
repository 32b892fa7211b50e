"""Mutation fuzzing of the readers of user files: a valid document is mutated (wrong types,
missing and extra keys, out-of-range and non-finite numbers, huge values, truncation, other
encodings, random bytes) and the reader must either succeed or raise exactly one
:class:`~purkinfer.errors.PurkinferError` whose one-line message names the file and a field.

Two Hypothesis profiles: ``fuzz`` (the default suite: a few hundred cases per reader,
derandomized so every run draws the same cases) and ``fuzz-slow`` (thousands, behind ``-m slow``).
:data:`PROFILES` parametrizes a test over both.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import traceback
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from purkinfer.errors import PurkinferError

_COMMON = {
    "deadline": None,
    "derandomize": True,
    "database": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
}
settings.register_profile("fuzz", max_examples=150, **_COMMON)
settings.register_profile("fuzz-slow", max_examples=3000, **_COMMON)

#: Parametrize a fuzz test over the default-suite profile and the thorough one (``-m slow``).
PROFILES = [pytest.param("fuzz", id="default"), pytest.param("fuzz-slow", id="thorough", marks=pytest.mark.slow)]

#: Seconds one reader call may take before the case counts as a hang.
HANG_S = 20.0

#: Cases run per reader and profile in this process (reported by the tests' summary line).
COUNTS: dict[str, int] = {}


def run_cases(profile: str, strategy, check, name: str, examples: int | None = None) -> int:
    """Run ``check(case)`` on ``strategy``'s cases under ``profile``; returns the number of cases.

    With ``PURKINFER_FUZZ_SURVEY=1`` in the environment the cases are only generated (no
    shrinking) and every distinct failure site is collected and reported together, which is
    quicker when fixing a reader with several bugs.
    """
    count = [0]
    base = settings.get_profile(profile)
    chosen = settings(base, max_examples=examples if examples and profile == "fuzz" else base.max_examples)
    survey = os.environ.get("PURKINFER_FUZZ_SURVEY") == "1"
    sites: dict = {}
    if survey:
        chosen = settings(chosen, phases=[Phase.generate])

    @chosen
    @given(strategy)
    def prop(case):
        count[0] += 1
        if not survey:
            check(case)
            return
        try:
            check(case)
        except Exception as exc:  # noqa: BLE001 -- the survey collects every failure
            frames = traceback.extract_tb(exc.__traceback__)
            own = [f for f in frames if "/purkinfer/" in f.filename] or frames
            key = (type(exc).__name__, own[-1].filename.rsplit("/", 2)[-1], own[-1].lineno)
            if "/purkinfer/" not in own[-1].filename:  # a test's own assertion: its message's head tells sites apart
                key += (str(exc).split(":", 1)[0][:120],)
            sites.setdefault(key, (str(exc)[:300], repr(case)[:800]))

    prop()
    COUNTS[f"{name}[{profile}]"] = count[0]
    if sites:
        text = "\n\n".join(f"{k}: {msg}\n  case: {case}" for k, (msg, case) in sites.items())
        raise AssertionError(f"{len(sites)} failure sites in {count[0]} cases:\n{text}")
    return count[0]


class Hang(Exception):
    """A reader call ran past :data:`HANG_S`."""


@contextlib.contextmanager
def time_limit(seconds: float = HANG_S):
    """Raise :class:`Hang` in the main thread when the block runs longer than ``seconds``."""

    def on_alarm(signum, frame):
        raise Hang(f"reader ran past {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def outcome(call, names, *, field: bool = True):
    """Run ``call()``: return its result, or the :class:`PurkinferError` it raised after checking that
    the message is one line, names one of ``names`` (file paths or sources) and, if ``field``, a
    field (``field '...'``). Any other exception (a traceback to the user) propagates."""
    with time_limit():
        try:
            return call()
        except PurkinferError as exc:
            check_message(exc, names, field=field)
            return exc


def check_message(exc: BaseException, names, *, field: bool = True) -> None:
    """The checks of :func:`outcome` on an error already caught."""
    text = str(exc)
    assert text.strip(), f"empty message from {type(exc).__name__}"
    assert "\n" not in text and "\r" not in text, f"message spans several lines: {text!r}"
    names = [str(n) for n in ([names] if isinstance(names, (str, Path)) else names)]
    assert any(n in text for n in names), f"message names none of {names}: {text!r}"
    if field:
        assert "field '" in text, f"message names no field: {text!r}"


# ---------------------------------------------------------------------------------- TOML / JSON text
def toml_key(key: str) -> str:
    """A TOML key, always quoted (any string is a valid quoted key)."""
    return toml_string(key)


def toml_string(text: str) -> str:
    """A TOML basic string holding ``text`` (every control character escaped)."""
    out = []
    for ch in text:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_value(value) -> str:
    """``value`` (str, bool, int, float incl. nan/inf, list, dict) as an inline TOML value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value))


def dump_toml(data: dict) -> str:
    """A TOML document of ``data``: top-level scalars first, then one ``[table]`` per top-level dict
    (nested dicts inline)."""
    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for key, value in data.items():
        if isinstance(value, dict):
            lines.append(f"[{toml_key(key)}]")
            lines += [f"{toml_key(str(k))} = {toml_value(v)}" for k, v in value.items()]
    return "\n".join(lines) + "\n"


def dump_json(data) -> str:
    """JSON text of ``data`` (NaN and Infinity written as Python's json does)."""
    return json.dumps(data)


# ---------------------------------------------------------------------------------- mutations
#: Values that break a field: wrong types, non-finite, negative, zero, huge, empty, odd strings.
NASTY_SCALARS = [
    0,
    -1,
    1,
    2**31,
    2**63 - 1,
    2**64,
    10**30,
    -(10**30),
    0.0,
    -0.0,
    -1.5,
    1e-300,
    1e300,
    1.7976931348623157e308,
    math.nan,
    math.inf,
    -math.inf,
    True,
    False,
    "",
    " ",
    "nan",
    "inf",
    "1.0",
    "-1",
    "é",
    "\u00e9\u00e8\u2603",
    "<script>alert(1)</script>",
    "$(touch /tmp/pwned); `id` | rm -rf ~",
    "../../../../etc/passwd",
    "a" * 5000,
    "\\x00",
    "rules/none.toml",
    "synthetic:0",
    "synthetic:-1",
    "synthetic:nan",
]


def nasty_values(depth: int = 2):
    """A strategy of bad values: :data:`NASTY_SCALARS`, random scalars, and small lists / tables of them."""
    text = st.text(st.characters(exclude_categories=("Cs",)), max_size=12)
    scalar = st.one_of(
        st.sampled_from(NASTY_SCALARS),
        st.integers(min_value=-(10**40), max_value=10**40),
        st.floats(allow_nan=True, allow_infinity=True),
        text,
        st.booleans(),
    )
    if depth <= 0:
        return scalar
    inner = nasty_values(depth - 1)
    return st.one_of(
        scalar,
        st.lists(inner, max_size=4),
        st.dictionaries(text, inner, max_size=3),
    )


def _paths(data, prefix=()):
    """Every path (tuple of keys / indices) into nested dicts and lists."""
    out = []
    if isinstance(data, dict):
        for k, v in data.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


def _copy(data):
    return json.loads(json.dumps(data, allow_nan=True)) if data is not None else None


def _parent(data, path):
    node = data
    for key in path[:-1]:
        node = node[key]
    return node


@st.composite
def mutated(draw, valid: dict, max_mutations: int = 3, extra_key_names=("unknown_key", "Name", "")):
    """``(document, kinds)``: ``valid`` with 1..``max_mutations`` structural mutations (delete a key,
    replace a value by a bad one, add an unknown key, wrap / unwrap a value in a list);
    ``kinds`` lists ``(kind, path)`` of what was done."""
    data = _copy(valid)
    kinds = []
    for _ in range(draw(st.integers(1, max_mutations))):
        paths = _paths(data)
        kind = draw(st.sampled_from(["delete", "replace", "replace", "extra", "wrap"]))
        if kind == "extra" or not paths:
            tables = [()] + [p for p in paths if isinstance(_get(data, p), dict)]
            where = draw(st.sampled_from(tables))
            table = _get(data, where)
            key = draw(st.one_of(st.sampled_from(extra_key_names), st.text(max_size=8)))
            if key in table:
                continue
            table[key] = draw(nasty_values(1))
            kinds.append(("extra", (*where, key)))
            continue
        path = draw(st.sampled_from(paths))
        parent = _parent(data, path)
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "wrap":
            parent[path[-1]] = [parent[path[-1]]] if not isinstance(parent[path[-1]], list) else (parent[path[-1]] or [None])[0]
            if parent[path[-1]] is None:
                del parent[path[-1]]
        else:
            parent[path[-1]] = draw(nasty_values())
        kinds.append((kind, path))
    return data, kinds


def _get(data, path):
    node = data
    for key in path:
        node = node[key]
    return node


@st.composite
def corrupted_bytes(draw, valid: bytes):
    """``valid`` bytes truncated, with bytes flipped, inserted or deleted, re-encoded (latin-1,
    UTF-16, UTF-8 BOM), or replaced by random bytes."""
    kind = draw(
        st.sampled_from(["truncate", "flip", "insert", "delete", "latin-1", "utf-16", "bom", "random", "empty", "repeat"])
    )
    n = len(valid)
    if kind == "truncate":
        return valid[: draw(st.integers(0, max(n - 1, 0)))]
    if kind == "flip":
        data = bytearray(valid)
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, n - 1))
            data[i] = draw(st.integers(0, 255))
        return bytes(data)
    if kind == "insert":
        i = draw(st.integers(0, n))
        return valid[:i] + draw(st.binary(min_size=1, max_size=16)) + valid[i:]
    if kind == "delete":
        i = draw(st.integers(0, max(n - 1, 0)))
        return valid[:i] + valid[i + draw(st.integers(1, 32)) :]
    if kind == "latin-1":
        text = valid.decode("utf-8", "replace")
        i = draw(st.integers(0, len(text)))
        return (text[:i] + "\u00e9\u00b5" + text[i:]).encode("latin-1", "replace")
    if kind == "utf-16":
        return valid.decode("utf-8", "replace").encode("utf-16")
    if kind == "bom":
        return b"\xef\xbb\xbf" + valid
    if kind == "random":
        return draw(st.binary(min_size=1, max_size=256))
    if kind == "empty":
        return b""
    return valid * 2


@st.composite
def mutated_lines(draw, valid: str, tokens=None):
    """Line-level mutations of a text table (``valid``): replace a token by a bad one, delete,
    duplicate or swap lines, change the first line's count, drop or add a column."""
    lines = valid.splitlines()
    bad = tokens or ["nan", "inf", "-inf", "1e999", "-1", "0", "x", "", "1.5", "99999999999999999999", "-99999999999", ",", "é"]
    for _ in range(draw(st.integers(1, 3))):
        if not lines:
            break
        kind = draw(st.sampled_from(["token", "token", "delete", "duplicate", "count", "drop", "add", "swap"]))
        i = draw(st.integers(0, len(lines) - 1))
        sep = "," if "," in lines[i] else " "
        words = lines[i].split(sep)
        if kind == "token":
            j = draw(st.integers(0, len(words) - 1))
            words[j] = draw(st.one_of(st.sampled_from(bad), st.text(max_size=6)))
            lines[i] = sep.join(words)
        elif kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "count":
            lines[0] = draw(st.sampled_from(["0", "-1", "1", "2", "999999999999", "x", str(len(lines)), str(len(lines) - 2)]))
        elif kind == "drop" and len(words) > 1:
            del words[draw(st.integers(0, len(words) - 1))]
            lines[i] = sep.join(words)
        elif kind == "add":
            lines[i] = lines[i] + sep + draw(st.sampled_from(bad))
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------- tiny meshes
def tiny_box(shape=(2, 1, 1), spacing=1.0):
    """Nodes (N, 3) mm, tetrahedra (M, 4) (Kuhn split) and node fields of a small box 'heart':
    ab rt tm tv, fibre along x, sheet along y, normal along z, LV 'endocardium' at x = 0 and RV
    at x = max."""
    from box_meshes import box_tets

    nodes, tets = box_tets(shape, spacing)
    lo, hi = nodes.min(0), nodes.max(0)
    unit = (nodes - lo) / (hi - lo)
    n = len(nodes)
    fields = {
        "ab": unit[:, 2],
        "rt": unit[:, 1],
        "tm": unit[:, 0],
        "tv": np.where(unit[:, 0] > 0.5, 1.0, 0.0),
        "fibre": np.tile([1.0, 0.0, 0.0], (n, 1)),
        "sheet": np.tile([0.0, 1.0, 0.0], (n, 1)),
        "normal": np.tile([0.0, 0.0, 1.0], (n, 1)),
    }
    lv = np.flatnonzero(np.isclose(nodes[:, 0], lo[0]))
    rv = np.flatnonzero(np.isclose(nodes[:, 0], hi[0]))
    return nodes, tets, fields, lv, rv


ELECTRODES = {
    "RA": [-50.0, 50.0, 0.0],
    "LA": [50.0, 50.0, 0.0],
    "LL": [0.0, -80.0, 0.0],
    "V1": [-10.0, 20.0, 40.0],
    "V2": [0.0, 20.0, 40.0],
    "V3": [10.0, 20.0, 40.0],
    "V4": [20.0, 20.0, 40.0],
    "V5": [30.0, 20.0, 30.0],
    "V6": [40.0, 20.0, 20.0],
}


def write_vtx(path: Path, ids) -> Path:
    """An openCARP ``.vtx`` list of 0-based node indices."""
    path.write_text(f"{len(ids)}\nintra\n" + "".join(f"{int(i)}\n" for i in ids))
    return path
