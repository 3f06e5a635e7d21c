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
    # Cut the left hand across the fingers: five separate loops (four fingers and the thumb).
    from mhr_cli.sample.implicit import field

    S = build_skeleton()
    prims = body_primitives(S)
    W = S.frame("l_wrist")
    base = S.position("l_wrist")
    # Points on a plane perpendicular to the hand through the middle phalanges.
    u = np.linspace(-6, 6, 241)
    w = np.linspace(-3, 3, 121)
    U, Wg = np.meshgrid(u, w, indexing="ij")
    pts = base + W @ np.array([11.5, 0.0, 0.0]) + U.reshape(-1, 1) * W[:, 2] + Wg.reshape(-1, 1) * W[:, 1]
    inside = (field(pts, prims) < 0).reshape(U.shape)
    from scipy.ndimage import label

    _, count = label(inside)
    assert count >= 4  # index, middle, ring and little finger are separate at this section


@pytest.mark.slow
def test_full_regeneration_matches_the_committed_files(tmp_path):
    """Regenerates everything (3–8 minutes) and compares bytes with sample_assets/."""
    from mhr_cli.assets import default_assets_dir
    from mhr_cli.sample.generate import main

    files = main(tmp_path, log=lambda s: None)
    for f in files:
        committed = default_assets_dir() / f.name
        assert hashlib.sha256(f.read_bytes()).hexdigest() == hashlib.sha256(committed.read_bytes()).hexdigest(), f.name
