"""Momentum model definition (``.model``) reader.

The text format (as momentum's ``parameter_transform_io.cpp`` reads it)::

    Momentum Model Definition V1.0
    [ParameterTransform]
    joint.channel = c * param + c * param + c      # channels tx ty tz rx ry rz sc
    [ParameterSets]
    parameterset NAME p1 p2 ...
    [Limits]
    limit NAME minmax [lo, hi] weight
    [PoseConstraints]
    poseconstraints NAME p1=v1 p2=v2 ...

Parameters are numbered in order of first appearance; repeated assignments to
one joint channel add up; a term may reference a joint channel defined
earlier (``0.5 * l_uparm.rx``), which copies that channel's terms scaled; a
bare number is a constant offset of the channel.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mhr_cli.constants import JOINT_CHANNELS as CHANNELS
from mhr_cli.constants import PARAMS_PER_JOINT
from mhr_cli.errors import InvalidAsset
from mhr_cli.safeload import clip, read_text
HEADER = "Momentum Model Definition V1.0"
_KNOWN_SECTIONS = ("ParameterTransform", "ParameterSets", "Limits", "PoseConstraints")
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_SECTION = re.compile(r"\[(\w+)\]")
# Caps far above MHR's (204 parameters, 31 KB): a hostile file cannot make the dense transform huge.
MAX_PARAMETERS = 4096
MAX_NUMBER = 1e6   # coefficients, offsets and limits (MHR's own are at most 10)
MAX_TEXT_BYTES = 16 << 20
# Limit kinds momentum knows beyond minmax; kept verbatim so nothing is lost.
_OTHER_LIMITS = ("minmax_joint", "minmax_passive", "linear", "linear_joint", "halfplane", "ellipsoid", "elliptic")


@dataclass(frozen=True)
class Limit:
    """A ``minmax`` limit on one model parameter (or one joint channel)."""

    name: str
    lo: float
    hi: float
    weight: float
    kind: str = "minmax"
    line: int = 0


@dataclass
class ModelDefinition:
    """Parsed ``.model``: parameter transform, sets, limits, pose constraints.

    ``transform`` is dense (7·J, P) float64: joint parameters = transform @ model
    parameters + ``offsets``. It is small (889 × 204 for MHR) so dense wins.
    """

    joint_names: list[str]
    parameter_names: list[str]
    transform: np.ndarray
    offsets: np.ndarray
    parameter_sets: dict[str, list[str]] = field(default_factory=dict)
    limits: list[Limit] = field(default_factory=list)
    other_limits: list[tuple[int, str]] = field(default_factory=list)
    pose_constraints: dict[str, dict[str, float]] = field(default_factory=dict)
    source: str = ""

    @property
    def num_parameters(self) -> int:
        return len(self.parameter_names)

    def index(self, name: str) -> int:
        """Index of a model parameter by name (``KeyError`` when unknown)."""
        try:
            return self._index[name]
        except AttributeError:
            self._index = {n: i for i, n in enumerate(self.parameter_names)}
            return self._index[name]

    def scale_mask(self) -> np.ndarray:
        """Boolean mask of the skeleton-scale parameters (the ``scale`` set, else ``scale_*``)."""
        names = set(self.parameter_sets.get("scale", [])) or {n for n in self.parameter_names if n.startswith("scale_")}
        return np.array([n in names for n in self.parameter_names], dtype=bool)

    def limit_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo, hi, weight) per model parameter; unlimited parameters get ∓inf and weight 0."""
        lo = np.full(self.num_parameters, -np.inf)
        hi = np.full(self.num_parameters, np.inf)
        w = np.zeros(self.num_parameters)
        for lim in self.limits:
            if lim.kind != "minmax":
                continue
            i = self.index(lim.name)
            lo[i], hi[i], w[i] = lim.lo, lim.hi, lim.weight
        return lo, hi, w


class _Err:
    def __init__(self, path: str):
        self.path = path

    def __call__(self, line: int, msg: str, text: str = "") -> InvalidAsset:
        tail = f": {clip(text.strip(), 120)}" if text else ""
        return InvalidAsset(f"{self.path}:{line}: {msg}{tail}")


def _number(tok: str, err: _Err, line: int, text: str, what: str) -> float:
    tok = tok.strip()
    if len(tok) > 64 or not _NUMBER.match(tok):
        raise err(line, f"expected a number for {what}, got '{clip(tok, 64)}'", text)
    v = float(tok)
    if not math.isfinite(v):  # 1e999 parses as inf: refuse it rather than write NaN later
        raise err(line, f"{what} {tok} is not a finite number", text)
    if abs(v) > MAX_NUMBER:  # 1e308 is finite, but its products overflow into NaN vertices
        raise err(line, f"{what} {tok} is outside ±{MAX_NUMBER:g}", text)
    return v


def _minmax(rest: str, err: _Err, line: int, text: str) -> tuple[str, str, str]:
    """``[lo, hi] weight`` → the three tokens (weight may be empty), in linear time."""
    rest = rest.strip()
    close = rest.find("]")
    inner = rest[1:close] if rest.startswith("[") and close > 0 else None
    tail = rest[close + 1:].split() if inner is not None else []
    if inner is None or inner.count(",") != 1 or "[" in inner or len(tail) > 1:
        raise err(line, "expected 'minmax [lo, hi] weight'", text)
    lo, hi = inner.split(",")
    if not lo.strip() or not hi.strip():
        raise err(line, "expected 'minmax [lo, hi] weight'", text)
    return lo, hi, tail[0] if tail else ""


def _sections(text: str, err: _Err) -> dict[str, list[tuple[int, str]]]:
    lines = text.splitlines()
    n = 0
    for n, raw in enumerate(lines, 1):
        s = raw.split("#", 1)[0].strip()
        if not s:
            continue
        if s != HEADER:
            raise err(n, f"expected the header '{HEADER}'", s)
        break
    else:
        raise err(max(n, 1), f"empty file: expected the header '{HEADER}'")
    out: dict[str, list[tuple[int, str]]] = {}
    current: str | None = None
    for i in range(n, len(lines)):
        s = lines[i].split("#", 1)[0].strip()
        if not s:
            continue
        m = _SECTION.fullmatch(s)
        if m:
            current = m.group(1)
            if current not in _KNOWN_SECTIONS:
                raise err(i + 1, f"unknown section [{clip(current, 40)}] (expected one of {', '.join(_KNOWN_SECTIONS)})")
            out.setdefault(current, [])
            continue
        if current is None:
            raise err(i + 1, "line outside any [Section]", s)
        out[current].append((i + 1, s))
    return out


def _assignment(line: int, s: str, jindex: dict[str, int], err: _Err) -> tuple[int, str]:
    """A ``joint.channel = expression`` line: the transform row it assigns and the expression."""
    if s.count("=") != 1:
        raise err(line, "expected 'joint.channel = expression'", s)
    lhs, rhs = (t.strip() for t in s.split("="))
    if lhs.count(".") != 1:
        raise err(line, f"left side '{clip(lhs, 64)}' is not 'joint.channel'", s)
    jname, ch = lhs.split(".")
    if jname not in jindex:
        raise err(line, f"unknown joint '{clip(jname, 64)}'", s)
    if ch not in CHANNELS:
        raise err(line, f"unknown channel '{clip(ch, 64)}' (expected one of {' '.join(CHANNELS)})", s)
    return jindex[jname] * PARAMS_PER_JOINT + CHANNELS.index(ch), rhs


def _parameter_transform(rows: list[tuple[int, str]], jindex: dict[str, int], num_joints: int, err: _Err
                         ) -> tuple[list[str], dict[str, int], np.ndarray, np.ndarray]:
    """``[ParameterTransform]``: the parameter names (in order of first use), their index, the
    (joints × 7, parameters) transform and the constant offsets."""
    nrows = num_joints * PARAMS_PER_JOINT
    names: list[str] = []
    pindex: dict[str, int] = {}
    # row → {parameter column: coefficient}; bounded by rows × parameters whatever the references
    terms: dict[int, dict[int, float]] = {}
    offsets = np.zeros(nrows)

    def add(row: int, col: int, coef: float) -> None:
        r = terms.setdefault(row, {})
        r[col] = r.get(col, 0.0) + coef

    for line, s in rows:
        row, rhs = _assignment(line, s, jindex, err)
        if not rhs:
            raise err(line, "empty expression", s)
        for term in rhs.split("+"):
            term = term.strip()
            parts = [p.strip() for p in term.split("*")]
            if len(parts) == 1:
                offsets[row] += _number(parts[0], err, line, s, "a constant offset")
                continue
            if len(parts) != 2:
                raise err(line, f"term '{clip(term, 64)}' is not 'coefficient * name'", s)
            coef = _number(parts[0], err, line, s, f"the coefficient of '{clip(parts[1], 64)}'")
            pname = parts[1]
            if pname in pindex:
                add(row, pindex[pname], coef)
                continue
            if "." in pname:
                rj, _, rch = pname.partition(".")
                if rj not in jindex or rch not in CHANNELS:
                    raise err(line, f"'{clip(pname, 64)}' is neither a parameter nor a known joint channel", s)
                ref = jindex[rj] * PARAMS_PER_JOINT + CHANNELS.index(rch)
                for c, v in list(terms.get(ref, {}).items()):  # a snapshot: the row may be ref itself
                    add(row, c, v * coef)
                offsets[row] += coef * offsets[ref]
                if not math.isfinite(offsets[row]) or not all(map(math.isfinite, terms.get(row, {}).values())):
                    raise err(line, f"copying '{clip(pname, 64)}' overflows (repeated self-references)", s)
                continue
            if not _IDENT.match(pname):
                raise err(line, f"invalid parameter name '{clip(pname, 64)}'", s)
            if len(names) >= MAX_PARAMETERS:
                raise err(line, f"more than {MAX_PARAMETERS} model parameters", s)
            pindex[pname] = len(names)
            names.append(pname)
            add(row, pindex[pname], coef)
        if not math.isfinite(offsets[row]):
            raise err(line, "the constant offset overflows", s)

    transform = np.zeros((nrows, len(names)))
    for r, cols in terms.items():
        for c, v in cols.items():
            transform[r, c] += v

    return names, pindex, transform, offsets


def _parameter_sets(rows: list[tuple[int, str]], pindex: dict[str, int], err: _Err) -> dict[str, list[str]]:
    """``[ParameterSets]``: named lists of known parameters."""
    psets: dict[str, list[str]] = {}
    for line, s in rows:
        toks = s.split()
        if toks[0] != "parameterset" or len(toks) < 2:
            raise err(line, "expected 'parameterset NAME param ...'", s)
        for t in toks[2:]:
            if t not in pindex:
                raise err(line, f"parameter set '{clip(toks[1], 64)}' names unknown parameter '{clip(t, 64)}'", s)
        psets[toks[1]] = toks[2:]

    return psets


def _limits(rows: list[tuple[int, str]], jindex: dict[str, int], pindex: dict[str, int], err: _Err
            ) -> tuple[list[Limit], list[tuple[int, str]]]:
    """``[Limits]``: min/max limits on parameters and joint channels, and the other kinds kept as text."""
    limits: list[Limit] = []
    other: list[tuple[int, str]] = []
    for line, s in rows:
        # str.split, not a regular expression: no backtracking on long runs of spaces
        toks = s.split(None, 3)
        if len(toks) < 3 or toks[0] != "limit":
            raise err(line, "expected 'limit NAME TYPE ...'", s)
        lname, kind, rest = toks[1], toks[2], (toks[3] if len(toks) > 3 else "")
        if kind in _OTHER_LIMITS:
            other.append((line, s))
            continue
        if kind != "minmax":
            raise err(line, f"unknown limit type '{clip(kind, 40)}'", s)
        lo_tok, hi_tok, w_tok = _minmax(rest, err, line, s)
        lo = _number(lo_tok, err, line, s, "the lower limit")
        hi = _number(hi_tok, err, line, s, "the upper limit")
        w = _number(w_tok, err, line, s, "the weight") if w_tok else 1.0
        if lo > hi:
            raise err(line, f"lower limit {lo} is above upper limit {hi}", s)
        if "." in lname:
            jn, _, chn = lname.partition(".")
            if jn not in jindex or chn not in CHANNELS:
                raise err(line, f"unknown joint channel '{clip(lname, 64)}'", s)
            limits.append(Limit(lname, lo, hi, w, "minmax_joint", line))
            continue
        if lname not in pindex:
            raise err(line, f"limit on unknown parameter '{clip(lname, 64)}'", s)
        limits.append(Limit(lname, lo, hi, w, "minmax", line))

    return limits, other


def _pose_constraints(rows: list[tuple[int, str]], pindex: dict[str, int], err: _Err) -> dict[str, dict[str, float]]:
    """``[PoseConstraints]``: named sets of parameter values."""
    constraints: dict[str, dict[str, float]] = {}
    for line, s in rows:
        toks = s.split()
        if toks[0] != "poseconstraints" or len(toks) < 2:
            raise err(line, "expected 'poseconstraints NAME param=value ...'", s)
        values: dict[str, float] = {}
        for t in toks[2:]:
            if t.count("=") != 1:
                raise err(line, f"'{clip(t, 64)}' is not 'param=value'", s)
            k, v = t.split("=")
            if k not in pindex:
                raise err(line, f"pose constraint names unknown parameter '{clip(k, 64)}'", s)
            values[k] = _number(v, err, line, s, f"the value of '{k}'")
        constraints[toks[1]] = values

    return constraints


def parse_model_definition(text: str, joint_names: list[str], path: str = "<model>") -> ModelDefinition:
    """Parse ``.model`` text against a skeleton's joint names."""
    err = _Err(path)
    sec = _sections(text, err)
    jindex = {n: i for i, n in enumerate(joint_names)}
    names, pindex, transform, offsets = _parameter_transform(sec.get("ParameterTransform", []), jindex,
                                                              len(joint_names), err)
    psets = _parameter_sets(sec.get("ParameterSets", []), pindex, err)
    limits, other = _limits(sec.get("Limits", []), jindex, pindex, err)
    constraints = _pose_constraints(sec.get("PoseConstraints", []), pindex, err)
    return ModelDefinition(joint_names=list(joint_names), parameter_names=names, transform=transform,
                           offsets=offsets, parameter_sets=psets, limits=limits, other_limits=other,
                           pose_constraints=constraints, source=path)


def load_model_definition(path: str | Path, joint_names: list[str]) -> ModelDefinition:
    """Read a ``.model`` file."""
    p = Path(path)
    text = read_text(p, InvalidAsset, "model definition", MAX_TEXT_BYTES)
    return parse_model_definition(text, joint_names, str(p))
