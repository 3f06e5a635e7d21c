"""The generator: deterministic pieces, topology of the meshing, and (slow) a full byte-identical rerun."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from mhr_cli.sample.body import body_primitives
from mhr_cli.sample.implicit import mesh_field
from mhr_cli.sample.lods import loop_subdivide, simplify_to
from mhr_cli.sample.skeleton import build_skeleton
from mhr_cli.sample.topology import is_closed_sphere


@pytest.fixture(scope="module")
def hand_prims():
    S = build_skeleton()
    return [p for p in body_primitives(S) if p.bounds()[0][0] > 42]


def test_meshing_is_deterministic_and_closed(hand_prims):
    a = mesh_field(hand_prims, 0.4)
    b = mesh_field(hand_prims, 0.4)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    assert is_closed_sphere(a[1])
    v, f = simplify_to(*a, 400)
    assert abs(len(v) - 400) <= 4 and is_closed_sphere(f)
    v2, f2 = loop_subdivide(v, f)
    assert len(v2) == 4 * len(v) - 6 and is_closed_sphere(f2)


def test_hand_has_five_separate_fingers():
    """The middle of each digit's middle segment is inside the body, and between any two digits
    the straight line leaves the body: five separate fingers (thumb included), on both hands."""
    from itertools import combinations

    from mhr_cli.sample.implicit import field

    S = build_skeleton()
    prims = body_primitives(S)
    for side in ("l", "r"):
        mids = {d: 0.5 * (S.position(f"{side}_{d}2") + S.position(f"{side}_{d}3"))
                for d in ("thumb", "index", "middle", "ring", "pinky")}
        inside = field(np.stack(list(mids.values())), prims)
        assert np.all(inside < 0), dict(zip(mids, inside))
        t = np.linspace(0.0, 1.0, 401)[:, None]
        separated = {(a, b) for a, b in combinations(mids, 2)
                     if field(mids[a] + t * (mids[b] - mids[a]), prims).max() > 0}
        assert separated == set(combinations(mids, 2)), set(combinations(mids, 2)) - separated


@pytest.mark.slow
def test_full_regeneration_matches_the_committed_files(tmp_path):
    """``python -m mhr_cli.sample`` (numeric kernels pinned, 5–12 minutes) writes exactly the bytes of
    sample_assets/."""
    from mhr_cli.assets import default_assets_dir
    from mhr_cli.sample.generate import run_pinned

    assert run_pinned(tmp_path, quiet=True) == 0
    written = sorted(p.name for p in tmp_path.iterdir())
    committed = sorted(p.name for p in default_assets_dir().iterdir() if p.suffix in (".model", ".npz", ".fbx"))
    assert written == committed
    for name in written:
        got = hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
        want = hashlib.sha256((default_assets_dir() / name).read_bytes()).hexdigest()
        assert got == want, name
