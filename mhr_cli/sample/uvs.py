"""UV layout of the sample model: charts along natural seams, flattened, packed into [0, 1]².

On LOD1:

1. **Charts.** Every face goes to the body part whose (dense, heat-diffused)
   skin weights dominate at its corners: head, torso, and per side upper arm,
   forearm, hand, thigh, shin, foot. Parts that would not flatten well are
   split in two by a plane through their own bones: the head into face and
   back of the head (behind the ears), the torso into front and back (through
   the shoulder and hip joints), each hand into palm and back (through the
   finger bones, so the seam runs along the sides of the fingers) and each
   foot into inner and outer half. Stray islands join their neighbours.
2. **Cuts.** A chart with more than one boundary loop (a limb is a tube) is
   cut open along the cheapest edge path between its loops, where edges on the
   hidden side (the inside of the arms and legs) are cheap, so every chart is
   a topological disk.
3. **Flattening.** Least-squares conformal maps (Lévy et al. 2002) give a
   flip-free start; as-rigid-as-possible local/global steps (Liu et al. 2008)
   then trade the conformal map's area distortion for near-isometry, with a
   line search that never lets a triangle flip.
4. **Packing.** All charts share one scale (the face chart is enlarged), are
   turned to their minimal bounding rectangle and placed on a raster of
   [0, 1]², largest first, at the lowest-leftmost free spot that keeps a
   margin; the largest scale that fits is found by bisection.

UVs are per face corner (``uv_faces`` (T, 3) into ``uvs`` (U, 2)), v up (FBX).
Other LODs get their UVs from LOD1 in ``transfer_uvs`` / ``subdivided_uvs``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from mhr_cli.formats.mapping import build_mapping
from mhr_cli.render import rasterize
from mhr_cli.sample.lods import split_faces
from mhr_cli.sample.topology import face_areas

FACE_SCALE = 1.4  # the face chart's texel density relative to the body (linear)


# -- charts ------------------------------------------------------------------------

def _group_of(joint: str) -> str | None:
    """Body part (chart group) of a skinned joint."""
    if joint in ("c_head", "c_jaw", "l_eye", "r_eye"):
        return "head"
    if joint.startswith("c_") or joint in ("root", "l_clavicle", "r_clavicle"):
        return "torso"
    s, rest = joint[:2], joint[2:]
    if rest.startswith("uparm"):
        return s + "uparm"
    if rest.startswith("lowarm") or rest == "wrist_twist":
        return s + "lowarm"
    if rest == "wrist" or rest.startswith(("thumb", "index", "middle", "ring", "pinky")):
        return s + "hand"
    if rest.startswith("upleg"):
        return s + "upleg"
    if rest.startswith("lowleg") or rest == "foot":
        return s + "lowleg"
    if rest in ("talocrural", "subtalar", "transversetarsal", "ball"):
        return s + "foot"
    return None


def _segment_point(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest points on the segment ``a``–``b`` to ``p`` (N, 3)."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return a + t[:, None] * ab


def _hand_child(joint: str) -> str:
    s, rest = joint[:2], joint[2:]
    if rest == "wrist":
        return s + "middle1"
    if rest.startswith("thumb"):
        k = int(rest[5:])
        return s + (f"thumb{k + 1}" if k < 3 else "thumb_null")
    finger, k = rest[:-1], int(rest[-1])
    return s + (f"{finger}{k + 1}" if k < 3 else f"{finger}_null")


def _split_sides(skel, groups: list[str], group: np.ndarray, centroids: np.ndarray, weights_f: np.ndarray
                 ) -> list[tuple[str, np.ndarray]]:
    """Per face, the chart name (group, plus a side where the group is split in two)."""
    P = skel.position
    names = np.array(groups, dtype=object)[group]
    out = names.copy()
    # Thigh tops: the seam runs along the groin crease and the gluteal fold (the heat weights give the
    # buttocks to the thigh), i.e. an oblique plane below each hip joint.
    for side, sign in (("l_", 1.0), ("r_", -1.0)):
        q = P(side + "upleg") + np.array([0.0, -2.5, 0.0])
        n = np.array([-0.25 * sign, 1.0, -0.5])
        below = (centroids - q) @ n < 0
        mine = centroids[:, 0] * sign > 0
        leg = (names == side + "upleg") | (names == "torso")
        names[leg & mine & below] = side + "upleg"
        names[(names == side + "upleg") & ~below] = "torso"
    out = names.copy()
    # Head: the face chart ends behind the ears; the back of the head is a cap from the nape over the
    # crown (seam depth z as a function of height, from the skull's design in body.py).
    head = names == "head"
    top = P("c_head_null")[1]
    z_seam = np.interp(centroids[:, 1], [top - 21.0, top - 15.0, top - 7.0, top], [2.5, -3.5, -3.5, 4.0])
    out[head & (centroids[:, 2] > z_seam)] = "face"
    out[head & (centroids[:, 2] <= z_seam)] = "head_back"
    # Torso: front and back of a surface through the hip joints, shoulder joints and the neck.
    torso = names == "torso"
    knots_y = [P("l_upleg")[1], P("l_uparm")[1], P("c_neck")[1] + 2.0, P("c_head")[1] + 2.0]
    knots_z = [P("l_upleg")[2], P("l_uparm")[2], P("c_neck")[2] - 1.2, P("c_head")[2] - 1.0]
    zs = np.interp(centroids[:, 1], knots_y, knots_z)
    out[torso & (centroids[:, 2] > zs)] = "torso_front"
    out[torso & (centroids[:, 2] <= zs)] = "torso_back"
    up = np.array([0.0, 1.0, 0.0])
    for side, sign in (("l_", 1.0), ("r_", -1.0)):
        # Hand: palm and back halves, split through each face's own bone (seam along the finger sides).
        sel = np.flatnonzero(names == side + "hand")
        hand_joints = [j for j in skel.names if _group_of(j) == side + "hand" and j[2:] != "wrist_twist"]
        cols = [skel.index(j) for j in hand_joints]
        dom = np.asarray(hand_joints, dtype=object)[np.argmax(weights_f[sel][:, cols], axis=1)]
        s = np.zeros(len(sel))
        for j in sorted(set(dom)):
            k = dom == j
            c = _segment_point(centroids[sel[k]], P(j), P(_hand_child(j)))
            s[k] = ((centroids[sel[k]] - c) @ skel.frame(j)[:, 1]) * sign
        out[sel[s > 0]] = side + "palm"
        out[sel[s <= 0]] = side + "hand_back"
        # Foot: outer and inner half, split by the vertical plane through the ankle and the ball.
        sel = np.flatnonzero(names == side + "foot")
        a, b = P(side + "talocrural"), P(side + "ball")
        lat = np.cross(up, b - a)
        lat[1] = 0.0
        lat *= sign / np.linalg.norm(lat)
        s = (centroids[sel] - a) @ lat
        out[sel[s > 0]] = side + "foot_outer"
        out[sel[s <= 0]] = side + "foot_inner"
    return out


def face_charts(vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, skel) -> tuple[np.ndarray, list[str]]:
    """Chart index per face and the chart names (sorted), from dense skin weights ``(V, J)``."""
    groups = sorted({g for g in map(_group_of, skel.names) if g is not None})
    G = np.zeros((weights.shape[1], len(groups)))
    for j, name in enumerate(skel.names):
        g = _group_of(name)
        if g is not None:
            G[j, groups.index(g)] = 1.0
    wf = weights[faces].sum(1)  # (T, J)
    group = np.argmax(wf @ G, axis=1)
    centroids = vertices[faces].mean(1)
    names = _split_sides(skel, groups, group, centroids, wf)
    charts = sorted(set(names))
    index = {c: i for i, c in enumerate(charts)}
    return np.array([index[c] for c in names], np.int64), charts


# -- topology: twins, corners, seams, boundary loops ---------------------------------

def twin_half_edges(faces: np.ndarray) -> np.ndarray:
    """For half-edge ``h = k·T + t`` (face ``t``, from corner ``k`` to ``k+1``), its opposite half-edge."""
    f = np.asarray(faces, np.int64)
    V = int(f.max()) + 1
    a, b = f.T.ravel(), np.roll(f, -1, axis=1).T.ravel()
    key, rkey = a * V + b, b * V + a
    order = np.argsort(key, kind="stable")
    pos = np.minimum(np.searchsorted(key[order], rkey), len(key) - 1)
    twin = order[pos]
    if not np.array_equal(key[twin], rkey):
        raise ValueError("UV layout needs a closed, consistently oriented mesh")
    return twin


def number_corner_groups(comp: np.ndarray, vert: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ids for groups of corners (``comp`` per corner), numbered by (mesh vertex, first corner).

    Returns each corner's id and each id's mesh vertex (``vert`` per corner); deterministic.
    """
    n = len(comp)
    first = np.full(comp.max() + 1, n, np.int64)
    np.minimum.at(first, comp, np.arange(n))
    order = np.lexsort((first, vert[first]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[comp], vert[first][order]


def corner_vertices(faces: np.ndarray, twin: np.ndarray, seam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """UV vertex per corner: corners around a vertex join unless a seam half-edge separates them.

    Returns ``uv_faces`` (T, 3) and each UV vertex's mesh vertex. Numbered in order of
    (mesh vertex, first corner), so the result is deterministic.
    """
    f = np.asarray(faces, np.int64)
    T = len(f)
    h = np.flatnonzero(~seam)
    t, k = h % T, h // T
    tw = twin[h]
    t2, k2 = tw % T, tw // T
    # corner (t, k) ~ corner (t2, k2 + 1) (same vertex a); corner (t, k + 1) ~ corner (t2, k2) (vertex b)
    rows = np.concatenate([k * T + t, ((k + 1) % 3) * T + t])
    cols = np.concatenate([((k2 + 1) % 3) * T + t2, k2 * T + t2])
    G = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * T, 3 * T))
    _, comp = connected_components(G, directed=False)
    uvid, owner = number_corner_groups(comp, f.T.ravel())
    return uvid.reshape(3, T).T, owner


def boundary_loops(uv_faces: np.ndarray, seam: np.ndarray, face_mask: np.ndarray) -> list[np.ndarray]:
    """Boundary loops (UV vertex ids, in order) of the faces in ``face_mask``."""
    T = len(uv_faces)
    h = np.flatnonzero(seam & np.tile(face_mask, 3))
    t, k = h % T, h // T
    a, b = uv_faces[t, k], uv_faces[t, (k + 1) % 3]
    nxt = dict(zip(a.tolist(), b.tolist()))
    if len(nxt) != len(a):
        raise ValueError("a chart boundary is not a simple curve")
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        x = nxt[start]
        while x != start:
            loop.append(x)
            seen.add(x)
            x = nxt[x]
        loops.append(np.array(loop, np.int64))
    return loops


def face_neighbours(faces: np.ndarray, twin: np.ndarray) -> np.ndarray:
    """(T, 3): the face across edge k of each face."""
    T = len(faces)
    return (twin % T).reshape(3, T).T


def clean_charts(labels: np.ndarray, neighbours: np.ndarray, passes: int = 10) -> np.ndarray:
    """Smooth jagged chart borders and merge stray islands into their neighbours.

    A face whose other two neighbours agree on another chart joins it (removes
    saw teeth); then every chart keeps only its largest connected piece, the
    others join the chart they share most edges with.
    """
    lab = labels.copy()
    T = len(lab)
    for _ in range(passes):
        n = lab[neighbours]
        agree = np.where(n[:, 0] == n[:, 1], n[:, 0], np.where(n[:, 1] == n[:, 2], n[:, 1],
                         np.where(n[:, 0] == n[:, 2], n[:, 0], -1)))
        change = (agree >= 0) & (agree != lab)
        if not change.any():
            break
        lab = np.where(change, agree, lab)
    for _ in range(50):
        t = np.repeat(np.arange(T), 3)
        nb = neighbours.ravel()
        same = lab[t] == lab[nb]
        G = sp.coo_matrix((np.ones(same.sum()), (t[same], nb[same])), shape=(T, T))
        ncomp, comp = connected_components(G, directed=False)
        size = np.bincount(comp, minlength=ncomp)
        # Largest piece per chart (ties: lowest component id).
        best = {}
        for c in np.argsort(-size, kind="stable"):
            best.setdefault(int(lab[np.flatnonzero(comp == c)[0]]), int(c))
        stray = ~np.isin(comp, list(best.values()))
        if not stray.any():
            break
        # Each stray piece joins the other chart it shares most edges with.
        for c in np.unique(comp[stray]):
            members = np.flatnonzero(comp == c)
            other = lab[neighbours[members].ravel()]
            other = other[other != lab[members[0]]]
            lab[members] = np.bincount(other).argmax()
    return lab


LIMB_AXES = {"uparm": ("uparm", "lowarm"), "lowarm": ("lowarm", "wrist"), "upleg": ("upleg", "lowleg"),
             "lowleg": ("lowleg", "foot")}


def _cut_cost_factor(chart: str, points: np.ndarray, skel) -> np.ndarray:
    """Cost factor per point for cut paths: low on the inner (medial) side of a limb, 1 elsewhere."""
    side, part = chart[:2], chart[2:]
    if part not in LIMB_AXES:
        return np.ones(len(points))
    a, b = (skel.position(side + j) for j in LIMB_AXES[part])
    axis = (b - a) / np.linalg.norm(b - a)
    medial = np.array([-1.0 if side == "l_" else 1.0, 0.0, 0.0])
    medial -= (medial @ axis) * axis
    medial /= np.linalg.norm(medial)
    r = points - a
    r -= np.outer(r @ axis, axis)
    cos = (r @ medial) / np.maximum(np.linalg.norm(r, axis=1), 1e-9)
    return 1.0 + 4.0 * (1.0 - cos)


def cut_to_disks(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, charts: list[str], skel,
                 twin: np.ndarray) -> np.ndarray:
    """Seam flags per half-edge: chart borders plus cuts that open every chart into a disk.

    A chart with several boundary loops (a limb segment is a tube) is cut along
    the cheapest interior edge path from one loop to the nearest other loop,
    repeatedly, until one loop is left.
    """
    from scipy.sparse.csgraph import dijkstra

    f = np.asarray(faces, np.int64)
    T = len(f)
    tface = np.tile(np.arange(T), 3)
    seam = labels[tface] != labels[twin % T]
    for c, name in enumerate(charts):
        mask = labels == c
        for _ in range(20):
            uv_faces, src = corner_vertices(f, twin, seam)
            loops = boundary_loops(uv_faces, seam, mask)
            if len(loops) <= 1:
                break
            # Interior edges of this chart as a graph on UV vertices.
            h = np.flatnonzero(~seam & mask[tface])
            t, k = h % T, h // T
            a, b = uv_faces[t, k], uv_faces[t, (k + 1) % 3]
            pa, pb = vertices[src[a]], vertices[src[b]]
            w = np.linalg.norm(pa - pb, axis=1) * _cut_cost_factor(name, 0.5 * (pa + pb), skel)
            U = len(src)
            G = sp.csr_matrix((w, (a, b)), shape=(U, U))
            dist, pred, _ = dijkstra(G, directed=False, indices=loops[0], min_only=True, return_predecessors=True)
            others = np.concatenate(loops[1:])
            end = int(others[np.argmin(dist[others])])
            if not np.isfinite(dist[end]):
                raise ValueError(f"chart {name}: boundary loops are not connected")
            path = [end]
            while pred[path[-1]] >= 0:
                path.append(int(pred[path[-1]]))
            # Mark the path's half-edges (both directions) as seams.
            pair = {(int(x), int(y)) for x, y in zip(path[:-1], path[1:])}
            pair |= {(y, x) for x, y in pair}
            hit = np.array([(int(x), int(y)) in pair for x, y in zip(a, b)])
            seam[h[hit]] = True
            seam[twin[h[hit]]] = True
        else:
            raise ValueError(f"chart {name}: could not cut it into a disk")
    return seam


# -- flattening --------------------------------------------------------------------

def _local_triangles(X: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle in its own plane: corner coordinates ``(m, 3, 2)`` (counter-clockwise) and areas."""
    p = X[F]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n = np.cross(e1, e2)
    area2 = np.linalg.norm(n, axis=1)
    l1 = np.linalg.norm(e1, axis=1)
    ex = e1 / l1[:, None]
    ey = np.cross(n / area2[:, None], ex)
    loc = np.zeros((len(F), 3, 2))
    loc[:, 1, 0] = l1
    loc[:, 2, 0] = np.einsum("ij,ij->i", e2, ex)
    loc[:, 2, 1] = np.einsum("ij,ij->i", e2, ey)
    return loc, 0.5 * area2


def signed_areas(uv: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Signed UV areas (positive: counter-clockwise, i.e. not flipped)."""
    p = uv[F]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def lscm(X: np.ndarray, F: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """Least-squares conformal map of a disk ``(X, F)``, two far-apart boundary vertices pinned."""
    from scipy.sparse.linalg import spsolve

    n, m = len(X), len(F)
    loc, area = _local_triangles(X, F)
    w = loc[:, :, 0] + 1j * loc[:, :, 1]
    # ∂U/∂z̄ of the linear interpolant, scaled by √area: Σ_j U_j · i (w_{j+2} − w_{j+1}) / (4 √A).
    c = 1j * (np.roll(w, -2, axis=1) - np.roll(w, -1, axis=1)) / (4.0 * np.sqrt(area))[:, None]
    rows = np.repeat(np.arange(m), 3)
    cols = F.ravel()
    cr, ci = c.real.ravel(), c.imag.ravel()
    M = sp.vstack([sp.hstack([sp.csr_matrix((cr, (rows, cols)), (m, n)), sp.csr_matrix((-ci, (rows, cols)), (m, n))]),
                   sp.hstack([sp.csr_matrix((ci, (rows, cols)), (m, n)), sp.csr_matrix((cr, (rows, cols)), (m, n))])]
                  ).tocsc()
    b = X[boundary]
    p = int(boundary[np.argmax(np.linalg.norm(b - b[0], axis=1))])
    q = int(boundary[np.argmax(np.linalg.norm(b - X[p], axis=1))])
    pinned = np.array([p, q, n + p, n + q])
    values = np.array([0.0, np.linalg.norm(X[q] - X[p]), 0.0, 0.0])
    free = np.setdiff1d(np.arange(2 * n), pinned)
    Mf = M[:, free]
    rhs = -(M[:, pinned] @ values)
    x = np.zeros(2 * n)
    x[pinned] = values
    x[free] = spsolve((Mf.T @ Mf).tocsc(), Mf.T @ rhs)
    uv = np.stack([x[:n], x[n:]], 1)
    return uv if signed_areas(uv, F).sum() > 0 else uv * [1.0, -1.0]


def tutte(X: np.ndarray, F: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """Tutte embedding (uniform weights, boundary on a circle): always flip-free; the fallback start."""
    from scipy.sparse.linalg import spsolve

    n = len(X)
    seg = np.linalg.norm(X[np.roll(boundary, -1)] - X[boundary], axis=1)
    ang = 2 * np.pi * np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    r = seg.sum() / (2 * np.pi)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(float)
    L = (sp.diags(np.asarray(A.sum(1)).ravel()) - A).tocsr()
    inner = np.setdiff1d(np.arange(n), boundary)
    uv = np.zeros((n, 2))
    uv[boundary] = r * np.stack([np.cos(ang), np.sin(ang)], 1)
    rhs = -(L[inner][:, boundary] @ uv[boundary])
    uv[inner] = np.stack([spsolve(L[inner][:, inner].tocsc(), rhs[:, k]) for k in range(2)], 1)
    return uv if signed_areas(uv, F).sum() > 0 else uv * [1.0, -1.0]


def _max_step(uv: np.ndarray, d: np.ndarray, F: np.ndarray) -> float:
    """Largest step ``α`` along ``d`` before some triangle's signed area reaches zero."""
    P, D = uv[F], d[F]
    p1, p2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    d1, d2 = D[:, 1] - D[:, 0], D[:, 2] - D[:, 0]
    cross = lambda x, y: x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]  # noqa: E731
    a0, a1, a2 = cross(p1, p2), cross(p1, d2) + cross(d1, p2), cross(d1, d2)
    roots = np.full(len(F), np.inf)
    lin = np.abs(a2) < 1e-14 * np.maximum(np.abs(a0), 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = -a0 / a1
        roots[lin & (a1 < 0)] = r[lin & (a1 < 0)]
        disc = a1 * a1 - 4 * a2 * a0
        ok = ~lin & (disc >= 0)
        s = np.sqrt(np.where(ok, disc, 0.0))
        r1, r2 = (-a1 - s) / (2 * a2), (-a1 + s) / (2 * a2)
        r1 = np.where(r1 > 0, r1, np.inf)
        r2 = np.where(r2 > 0, r2, np.inf)
        roots[ok] = np.minimum(r1, r2)[ok]
    return float(roots.min(initial=np.inf))


def arap(X: np.ndarray, F: np.ndarray, uv: np.ndarray, iterations: int = 40) -> np.ndarray:
    """As-rigid-as-possible relaxation from a flip-free ``uv``; every step keeps it flip-free."""
    from scipy.sparse.linalg import splu

    n, m = len(X), len(F)
    loc, area = _local_triangles(X, F)
    E = np.stack([loc[:, 1] - loc[:, 0], loc[:, 2] - loc[:, 0]], 2)  # (m, 2, 2) columns = edges
    Einv = np.linalg.inv(E)
    grad = np.concatenate([-Einv.sum(1, keepdims=True), Einv], 1)  # (m, 3, 2): ∇φ_j per corner
    rows = np.repeat(np.arange(m), 3)
    Gx = sp.csr_matrix((grad[:, :, 0].ravel(), (rows, F.ravel())), (m, n))
    Gy = sp.csr_matrix((grad[:, :, 1].ravel(), (rows, F.ravel())), (m, n))
    A = sp.diags(area)
    K = (Gx.T @ A @ Gx + Gy.T @ A @ Gy).tocsc()
    eps = 1e-9 * K.diagonal().mean()
    lu = splu((K + eps * sp.identity(n)).tocsc())
    uv = uv.copy()
    for _ in range(iterations):
        J = np.stack([Gx @ uv, Gy @ uv], 2)  # (m, 2 uv, 2 local)
        U, _, Vt = np.linalg.svd(J)
        R = U @ Vt
        neg = np.linalg.det(R) < 0
        U[neg, :, 1] *= -1
        R[neg] = U[neg] @ Vt[neg]
        rhs = np.stack([Gx.T @ (area * R[:, c, 0]) + Gy.T @ (area * R[:, c, 1]) for c in range(2)], 1)
        target = lu.solve(rhs + eps * uv)
        d = target - uv
        alpha = min(1.0, 0.8 * _max_step(uv, d, F))
        uv = uv + alpha * d
        if alpha * np.abs(d).max() < 1e-6 * np.ptp(uv):
            break
    return uv


def flatten_chart(X: np.ndarray, F: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """Flip-free, near-isometric UVs of a disk: LSCM (Tutte if LSCM flips a triangle), then ARAP."""
    uv = lscm(X, F, boundary)
    if (signed_areas(uv, F) <= 0).any():
        uv = tutte(X, F, boundary)
    return arap(X, F, uv)


# -- packing -----------------------------------------------------------------------

def _min_rectangle(uv: np.ndarray) -> np.ndarray:
    """``uv`` turned so that its bounding rectangle is smallest (taller than wide), moved to the origin."""
    from scipy.spatial import ConvexHull

    hull = uv[ConvexHull(uv).vertices]
    edges = np.roll(hull, -1, axis=0) - hull
    best, best_area = np.eye(2), np.inf
    for a in np.unique(np.round(np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2), 12)):
        c, s = np.cos(a), np.sin(a)
        R = np.array([[c, s], [-s, c]])
        p = hull @ R.T
        area = float(np.prod(np.ptp(p, axis=0)))
        if area < best_area - 1e-9:
            best, best_area = R, area
    out = uv @ best.T
    if np.ptp(out[:, 0]) > np.ptp(out[:, 1]):
        out = out @ np.array([[0.0, -1.0], [1.0, 0.0]]).T  # a quarter turn keeps the orientation
    return out - out.min(0)


def _footprint(uv: np.ndarray, F: np.ndarray, px_per_unit: float, margin: int) -> np.ndarray:
    """Raster cells covered by a chart (``uv`` from the origin), dilated by ``margin`` cells."""
    from scipy.ndimage import binary_dilation, binary_fill_holes


    p = uv * px_per_unit + margin
    w, h = (np.ceil(p.max(0)).astype(int) + margin + 1)
    px, py, _, _ = rasterize(p[:, 0], p[:, 1], F, np.arange(len(F)), int(w), int(h))
    mask = np.zeros((int(h), int(w)), bool)
    mask[py, px] = True
    # Sub-cell triangles may hold no cell centre: their corners and centroids count too.
    pts = np.concatenate([p, p[F].mean(1)])
    mask[pts[:, 1].astype(int), pts[:, 0].astype(int)] = True
    mask = binary_fill_holes(mask)
    return binary_dilation(mask, iterations=margin) if margin else mask


def _place(footprints: list[np.ndarray], grid: int) -> list[tuple[int, int, bool]] | None:
    """Bottom-left placement (row, column, turned) of each footprint on a ``grid``² raster, or None."""
    from scipy.signal import fftconvolve

    occupied = np.zeros((grid, grid))
    out = []
    for fp in footprints:
        best = None
        for turned, m in ((False, fp), (True, np.rot90(fp))):
            h, w = m.shape
            if h > grid or w > grid:
                continue
            overlap = fftconvolve(occupied, m[::-1, ::-1].astype(float), mode="valid")
            free = np.argwhere(overlap < 0.5)
            if not len(free):
                continue
            score = free[:, 0] + h  # lowest top edge first, then leftmost
            k = np.lexsort((free[:, 1], score))[0]
            cand = (int(score[k]), int(free[k, 1]), int(free[k, 0]), turned)
            if best is None or cand[:2] < best[:2]:
                best = cand
        if best is None:
            return None
        _, col, row, turned = best
        m = np.rot90(fp) if turned else fp
        occupied[row:row + m.shape[0], col:col + m.shape[1]] += m
        out.append((row, col, turned))
    return out


def pack_charts(charts: list[tuple[np.ndarray, np.ndarray]], density: list[float], grid: int = 512,
                margin: int = 2) -> list[np.ndarray]:
    """Place flattened charts ``(uv, faces)`` without overlap in [0, 1]², as large as fits.

    All charts share one texel density (times ``density`` per chart); the largest
    scale that fits is found by bisection on the raster placement.
    """
    shaped = [_min_rectangle(uv * d) for (uv, _), d in zip(charts, density)]
    areas = [float(np.abs(signed_areas(u, F)).sum()) for u, (_, F) in zip(shaped, charts)]
    order = np.argsort(-np.asarray(areas), kind="stable")
    hi = grid / np.sqrt(sum(areas))  # cells per unit if the charts filled the square exactly
    lo, placed = 0.0, None
    for _ in range(14):
        s = 0.5 * (lo + hi)
        fps = [_footprint(shaped[i], charts[i][1], s, margin) for i in order]
        p = _place(fps, grid)
        if p is None:
            hi = s
        else:
            lo, placed, best_fps = s, p, fps
    if placed is None:
        raise ValueError("UV charts could not be packed")
    out: list[np.ndarray] = [np.zeros(0)] * len(charts)
    for (row, col, turned), i, fp in zip(placed, order, best_fps):
        p = shaped[i] * lo + margin  # cell coordinates inside the footprint
        if turned:  # np.rot90 turns the raster (rows = v) a quarter turn counter-clockwise
            p = np.stack([p[:, 1], fp.shape[1] - p[:, 0]], 1)
        out[i] = (p + [col, row]) / grid
    return out


# -- the whole layout and its transfer to other LODs --------------------------------

@dataclass(frozen=True)
class UvLayout:
    """Per-corner UVs of a mesh: ``uv_faces`` (T, 3) into ``uvs`` (U, 2); ``chart`` per face."""

    uvs: np.ndarray
    uv_faces: np.ndarray
    chart: np.ndarray
    chart_names: list[str]


def uv_layout(vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, skel, grid: int = 512) -> UvLayout:
    """Charts, cuts, flattening and packing of a closed mesh with dense skin weights ``(V, J)``."""
    X = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    labels, names = face_charts(X, f, weights, skel)
    twin = twin_half_edges(f)
    labels = clean_charts(labels, face_neighbours(f, twin))
    seam = cut_to_disks(X, f, labels, names, skel, twin)
    uv_faces, src = corner_vertices(f, twin, seam)
    present = [c for c in range(len(names)) if (labels == c).any()]
    flat, ids_of = [], []
    for c in present:
        mask = labels == c
        ids, inv = np.unique(uv_faces[mask], return_inverse=True)
        Fc = inv.reshape(-1, 3)
        loops = boundary_loops(uv_faces, seam, mask)
        boundary = np.searchsorted(ids, loops[0])
        flat.append((flatten_chart(X[src[ids]], Fc, boundary), Fc))
        ids_of.append(ids)
    density = [FACE_SCALE if names[c] == "face" else 1.0 for c in present]
    packed = pack_charts(flat, density, grid)
    uvs = np.zeros((len(src), 2))
    for ids, p in zip(ids_of, packed):
        uvs[ids] = p
    return UvLayout(uvs.astype(np.float32), uv_faces.astype(np.int32), labels.astype(np.int32), list(names))


def subdivided_uvs(layout: UvLayout) -> tuple[np.ndarray, np.ndarray]:
    """UVs of the mesh from ``lods.loop_subdivide``: corners keep theirs, edge points take midpoints."""

    uf = layout.uv_faces.astype(np.int64)
    T = len(uf)
    pairs = np.sort(np.concatenate([uf[:, [0, 1]], uf[:, [1, 2]], uf[:, [2, 0]]]), axis=1)
    e, inv = np.unique(pairs, axis=0, return_inverse=True)
    U = len(layout.uvs)
    mid = 0.5 * (layout.uvs[e[:, 0]].astype(np.float64) + layout.uvs[e[:, 1]])
    new_f = split_faces(uf, U + inv.ravel().reshape(3, T).T)
    return np.concatenate([layout.uvs, mid.astype(np.float32)]), new_f.astype(np.int32)


def plane_barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of ``p`` (N, 3) projected onto the planes of ``tri`` (N, 3, 3), unclamped.

    Unclamped, so a corner beyond its chart's border continues the chart's map
    (into the gutter) instead of collapsing onto the border.
    """
    e1, e2, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    r1, r2 = (d * e1).sum(1), (d * e2).sum(1)
    det = np.maximum(d11 * d22 - d12 * d12, 1e-300)
    b1 = (d22 * r1 - d12 * r2) / det
    b2 = (d11 * r2 - d12 * r1) / det
    return np.stack([1.0 - b1 - b2, b1, b2], 1)


def transfer_uvs(layout: UvLayout, vertices1: np.ndarray, faces1: np.ndarray, vertices: np.ndarray,
                 faces: np.ndarray, tolerance: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """UVs of another LOD of the same surface (``vertices``, ``faces``) from the layout of LOD1.

    Each face takes the chart of the LOD1 face nearest its centroid; each corner
    is projected onto that chart and gets the UV of the affine map of the
    triangle it lands on; where that lands on the other side of a cut (a jump
    far larger than the corner's distance to the centroid) or the corner's
    vertex lies in another chart, the corner takes the affine map of the
    triangle under the face's centroid instead. Corners
    of one vertex whose UVs agree within ``tolerance`` share a UV vertex.
    """
    from scipy.spatial import cKDTree


    v1, f1 = np.asarray(vertices1, np.float64), np.asarray(faces1, np.int64)
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    cent = v[f].mean(1)
    nearest = layout.chart[build_mapping(v1, f1, np.concatenate([cent, v]))[0].triangle_ids]
    face_chart, vertex_chart = nearest[:len(f)], nearest[len(f):]

    def affine_uv(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """UVs of ``points`` under the affine maps of LOD1 triangles ``tri``."""
        return np.einsum("nk,nkc->nc", plane_barycentric(points, v1[f1[tri]]),
                         layout.uvs[layout.uv_faces[tri]].astype(np.float64))

    corner_uv = np.zeros((len(f), 3, 2))
    for c in np.unique(face_chart):
        mine = np.flatnonzero(layout.chart == c)
        sel = np.flatnonzero(face_chart == c)
        p = v[f[sel]]                                   # (n, 3, 3) corners
        t = mine[build_mapping(v1, f1[mine], np.concatenate([p.reshape(-1, 3), cent[sel]]))[0].triangle_ids]
        plain = affine_uv(p.reshape(-1, 3), t[:3 * len(sel)]).reshape(-1, 3, 2)
        # The face's own side of any cut: the affine map of the LOD1 triangle under its centroid.
        own = affine_uv(p.reshape(-1, 3), np.repeat(t[3 * len(sel):], 3)).reshape(-1, 3, 2)
        # Texels per cm of this chart, to tell a jump across a cut from ordinary curvature.
        uva = np.abs(signed_areas(layout.uvs.astype(np.float64), layout.uv_faces[mine])).sum()
        k = np.sqrt(uva / face_areas(v1, f1[mine]).sum())
        reach = np.linalg.norm(p - cent[sel][:, None], axis=2) * k
        across = (np.linalg.norm(plain - own, axis=2) > 2.0 * reach + 1e-4) | (vertex_chart[f[sel]] != c)
        corner_uv[sel] = np.where(across[..., None], own, plain)
    # Merge corners of one vertex that agree (vertex ids spread far apart so only same-vertex corners pair).
    flat_uv = corner_uv.reshape(-1, 2)
    vert = f.ravel()
    pts = np.column_stack([vert * 10.0, flat_uv])
    pairs = cKDTree(pts).query_pairs(tolerance, output_type="ndarray")
    n = len(pts)
    G = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else \
        sp.coo_matrix((n, n))
    _, comp = connected_components(G, directed=False)
    uvid, owner = number_corner_groups(comp, vert)
    uvs = np.zeros((len(owner), 2))
    np.add.at(uvs, uvid, flat_uv)
    uvs /= np.bincount(uvid)[:, None]
    # Extrapolated corners may reach past the square's edge (into the margin, never into another chart).
    return np.clip(uvs, 0.0, 1.0).astype(np.float32), uvid.reshape(-1, 3).astype(np.int32)
