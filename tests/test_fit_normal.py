"""The fitter's fast paths against their dense references: block-sparse normal equations, doubling FK,
the driven-channel derivatives, the Cholesky and arrow (Schur) solves; and deterministic fits."""
from __future__ import annotations

import numpy as np
import pytest

from mhr_cli.fit import FitOptions, Fitter
from mhr_cli.fit.forward import FitForward
from mhr_cli.fit.normal import cluster_patterns
from mhr_cli.fit.solve import arrow_step, solve_damped


def _random_x(rig: FitForward, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros(rig.N)
    x[:rig.P] = rng.normal(0, 0.3, rig.P)
    x[rig.P:] = rng.normal(0, 0.5, rig.N - rig.P)
    return x


def _dense_products(rig: FitForward, c: dict, free: np.ndarray, w: np.ndarray, r: np.ndarray):
    sw = np.repeat(np.sqrt(w), 3)
    J = rig.jacobian(c, free) * sw[:, None]
    return J.T @ J, J.T @ (r.reshape(-1) * sw)


def _free_sets(fitter: Fitter, rng: np.random.Generator) -> dict[str, np.ndarray]:
    rig = fitter.rig
    some = rng.choice(rig.N, 150, replace=False)          # unsorted, mixing pose, identity, expression
    return {"all": fitter.all_free, "body level": fitter.body_levels[3][0], "rigid": fitter.rigid,
            "last body level": fitter.body_levels[-1][0], "random order": some,
            "identity and expression": np.concatenate([rig.identity_indices, rig.expression_indices])}


@pytest.fixture(scope="module", params=["lod6", "default lod1"])
def fitter(request, lod6_model, default_model):
    return Fitter(lod6_model if request.param == "lod6" else default_model)


def test_block_normal_equations_equal_the_dense_products(fitter):
    rng = np.random.default_rng(0)
    for rig in (fitter.rig, fitter.rig.restrict(np.sort(rng.choice(fitter.rig.V, fitter.rig.V // 3, replace=False)))):
        c = rig.forward(_random_x(rig, 1))
        w = rng.uniform(0.0, 1.0, rig.V) * (rng.uniform(size=rig.V) > 0.1)   # IRLS-like, some zero
        r = rng.normal(size=(rig.V, 3))
        for name, free in _free_sets(fitter, rng).items():
            H, g = rig.normal_products(c, free, w, r)
            Hd, gd = _dense_products(rig, c, free, w, r)
            assert np.abs(H - Hd).max() <= 1e-10 * np.abs(Hd).max(), name
            assert np.abs(g - gd).max() <= 1e-10 * np.abs(gd).max(), name
            assert np.array_equal(H, H.T), name  # exactly symmetric (each block product is)


def test_blocks_cover_the_jacobian_and_save_most_of_the_work(fitter):
    rig = fitter.rig
    c = rig.forward(_random_x(rig, 2))
    free = fitter.all_free
    layout = rig.layout(free)
    covered = np.zeros((rig.V, len(free)), bool)
    seen = np.zeros(rig.V, np.int64)
    for grp in layout.groups:
        verts = grp.rows3[::3] // 3
        seen[verts] += 1
        covered[np.ix_(verts, grp.cols)] = True
    assert np.all(seen <= 1)                        # groups partition the vertices (unmoved ones in none)
    nonzero = np.abs(rig.jacobian(c, free).reshape(rig.V, 3, -1)).sum(1) > 0
    assert not np.any(nonzero & ~covered)           # every nonzero of J is in its vertex's block
    assert np.all(seen[nonzero.any(1)] == 1)
    dense = 3.0 * rig.V * len(free) ** 2
    assert layout.flops < 0.2 * dense               # MHR: a vertex sees about a sixth of the columns


def test_cluster_patterns_groups_supersets_cheaply():
    rng = np.random.default_rng(3)
    base = rng.uniform(size=(6, 40)) < 0.3
    patterns = np.concatenate([base, base & (rng.uniform(size=(6, 40)) < 0.7)])   # subsets of the bases
    patterns[:, :5] = True                                                        # shared columns
    counts = rng.integers(1, 50, len(patterns)).astype(float)
    masks, group = cluster_patterns(patterns, counts, overhead=1e3)
    assert np.all(patterns <= masks[group])         # each pattern within its group's columns

    def work(m, g):
        return sum(3 * counts[g == k].sum() * m[k].sum() ** 2 + 1e3 for k in range(len(m)))

    alone = work(patterns, np.arange(len(patterns)))
    together = work(patterns.any(0, keepdims=True), np.zeros(len(patterns), np.int64))
    assert work(masks, group) <= min(alone, together)
    again = cluster_patterns(patterns, counts, overhead=1e3)
    assert np.array_equal(again[0], masks) and np.array_equal(again[1], group)


def test_world_transforms_and_skinning_match_the_engine(lod6_model):
    rig = FitForward(lod6_model)
    x = _random_x(rig, 4) * 2
    c = rig.forward(x)
    state = lod6_model.skeleton_state(c["jp"][None])
    assert np.abs(c["R"] - state.rotation[0]).max() < 1e-12
    assert np.abs(c["t"] - state.translation[0]).max() < 1e-10   # cm
    assert np.abs(c["s"] - state.scale[0]).max() < 1e-12
    # LBS as one blended transform per vertex equals the sum over its skinning slots
    slots = rig.slot_positions(c).reshape(rig.V, -1, 3)
    assert np.abs(c["verts"] - np.einsum("vk,vka->va", rig.skin_w, slots)).max() < 1e-10


def test_channel_values_are_the_channel_jacobian(lod6_model):
    rig = FitForward(lod6_model)
    c = rig.forward(_random_x(rig, 5))
    full = rig.channel_jacobian(c)                                    # (pairs, 7, 3)
    rng = np.random.default_rng(5)
    pairs = rng.integers(0, len(rig.pv), 3000)
    channels = rng.integers(0, 7, 3000)
    cs, rows = rig.channel_set(pairs, channels)
    sw = rng.uniform(0.5, 1.0, rig.V)
    values = rig.channel_values(c, cs, sw)
    expected = full[pairs, channels] * sw[rig.pv[pairs]][:, None]
    assert np.abs(values[rows] - expected).max() < 1e-12 * np.abs(full).max()
    assert np.array_equal(cs.vertex[rows], rig.pv[pairs])


def test_damped_cholesky_solve():
    rng = np.random.default_rng(6)
    B = rng.normal(size=(50, 20))
    H, b, d = B.T @ B, rng.normal(size=20), rng.uniform(0.1, 1, 20)
    x = solve_damped(H, d, b)
    assert np.allclose(x, np.linalg.solve(H + np.diag(d), b), rtol=1e-12, atol=1e-12)
    assert solve_damped(-H, d, b) is None                             # not positive definite


def test_arrow_step_solves_the_whole_damped_system():
    rng = np.random.default_rng(7)
    nl, ns, frames = 12, 5, 3
    blocks, damping = [], []
    for _ in range(frames):
        B = rng.normal(size=(40, nl + ns))
        blocks.append((B.T @ B, rng.normal(size=nl + ns)))
        damping.append(np.diag(B.T @ B).copy())
    lam = 0.01
    steps = arrow_step(blocks, damping, lam, nl)
    # the same system assembled: frames' local blocks on the diagonal, the shared block summed
    n = frames * nl + ns
    A, g = np.zeros((n, n)), np.zeros(n)
    sh = slice(frames * nl, n)
    for f, ((H, gf), d) in enumerate(zip(blocks, damping)):
        lo = slice(f * nl, (f + 1) * nl)
        Hd = H + np.diag(lam * d + 1e-9)
        A[lo, lo] = Hd[:nl, :nl]
        A[lo, sh] = H[:nl, nl:]
        A[sh, lo] = H[nl:, :nl]
        A[sh, sh] += Hd[nl:, nl:]
        g[lo], g[sh] = gf[:nl], g[sh] + gf[nl:]
    full = np.linalg.solve(A, -g)
    for f, st in enumerate(steps):
        assert np.allclose(st[:nl], full[f * nl:(f + 1) * nl], rtol=1e-10, atol=1e-12)
        assert np.allclose(st[nl:], full[sh], rtol=1e-10, atol=1e-12)


def test_fits_are_deterministic(lod6_model):
    rig = FitForward(lod6_model)
    rng = np.random.default_rng(8)
    x = _random_x(rig, 8) * 0.5
    xs = np.stack([x + rng.normal(0, 0.01, rig.N) * f for f in range(3)])
    targets = np.stack([rig.forward(v)["verts"] for v in xs])
    a = Fitter(lod6_model).fit_sequence(targets, single_identity=True)
    b = Fitter(lod6_model, FitOptions()).fit_sequence(targets, single_identity=True)
    for field in ("identity", "pose", "expression", "vertex_error_mm", "iterations"):
        assert getattr(a, field).tobytes() == getattr(b, field).tobytes(), field
