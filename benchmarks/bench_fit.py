"""Benchmark of ``mhr fit``: single frames, warm-started sequences, and an Adam baseline on the same objective.

    python benchmarks/bench_fit.py                      # real LOD6 (../shared/reference/mhr)
    python benchmarks/bench_fit.py --assets DIR --lod 1 # any model (e.g. the default one)

Targets: at LOD6 with the reference data, SAM 3D Body's real LOD1 meshes mapped to LOD6; otherwise
synthetic meshes of the model itself (plausible random parameters, with correctives when the
model has them). Sequences are a smooth synthetic motion of one person. The baseline is MHR's
PyTorch-style fit: Adam (lr 0.01, 2500 iterations) on the same objective (squared vertex
distances + the same soft limits and priors), from the same rigid initialisation, in torch with
autograd. Reported: medians over ``--runs`` runs.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import REFERENCE, machine  # noqa: E402
from mhr_cli.fit import FitOptions, Fitter  # noqa: E402
from mhr_cli.fit.forward import FitForward as Rig  # noqa: E402
from mhr_cli.fit.solve import Problem  # noqa: E402
from mhr_cli.assets import load_model  # noqa: E402
from mhr_cli.threads import single_blas_thread  # noqa: E402


def real_targets(model) -> list[np.ndarray] | None:  # noqa: ANN001
    """SAM 3D Body's LOD1 meshes mapped to the model's LOD (needs the reference data)."""
    from mhr_cli.formats.mapping import load_mapping
    from mhr_cli.formats.mesh import read_mesh as load_mesh

    # only the real MHR rig shares SAM 3D Body's topology (the default model's meshes are its own)
    if Path(model.sources.get("assets", "")).resolve() != REFERENCE:
        return None
    lodmap = REFERENCE / "lod_mappings" / f"lod1_to_lod{model.lod}_mapping.npz"
    if model.lod == 1 or not lodmap.is_file() or model.mesh.num_vertices != len(load_mapping(lodmap).triangle_ids):
        return None
    faces = load_mesh(REFERENCE / "lod1_rest_face_mask.ply")[1]
    m = load_mapping(lodmap)
    out = []
    for name in ("img_subj00", "img_subj01"):
        with np.load(REFERENCE / "sam3d_body_outputs" / f"{name}.npz") as z:
            out.append(m.apply(faces, z["pred_vertices"] * np.array([1.0, -1.0, -1.0]) * 100.0))
    return out


def plausible(rig: Rig, rng: np.random.Generator) -> np.ndarray:
    lo, hi = np.nan_to_num(rig.lo, neginf=-0.5), np.nan_to_num(rig.hi, posinf=0.5)
    x = np.zeros(rig.N)
    x[:rig.P] = np.clip(rng.normal(0, 0.25, rig.P), lo, hi)
    x[3:6] = rng.normal(0, 0.5, 3)
    x[rig.P:rig.P + rig.NI] = rng.normal(0, 0.8, rig.NI)
    return x


def evaluate(model, x: np.ndarray) -> np.ndarray:  # noqa: ANN001
    rig_p, ni = model.num_parameters, model.mesh.identity_shapes.shape[0]
    return model.evaluate(x[..., rig_p:rig_p + ni], x[..., :rig_p], x[..., rig_p + ni:]).vertices.astype(np.float64)


def synthetic_motion(model, rig: Rig, frames: int, seed: int = 0) -> np.ndarray:  # noqa: ANN001
    """A smooth motion of one person: smoothstep between a few random poses."""
    rng = np.random.default_rng(seed)
    keys = [plausible(rig, rng) for _ in range(max(2, frames // 15 + 1))]
    scale = np.flatnonzero(model.definition.scale_mask())
    for k in keys[1:]:
        k[rig.P:] = keys[0][rig.P:]
        k[scale] = keys[0][scale]
    xs = []
    for f in range(frames):
        u = f / max(frames - 1, 1) * (len(keys) - 1)
        i = min(int(u), len(keys) - 2)
        t = u - i
        t = t * t * (3 - 2 * t)
        xs.append((1 - t) * keys[i] + t * keys[i + 1])
    return evaluate(model, np.stack(xs))


def adam_baseline(model, fitter: Fitter, target: np.ndarray, iterations: int, lr: float):  # noqa: ANN001
    """Adam in torch on the same objective; returns (seconds, mean vertex error mm, error curve)."""
    import torch

    torch.set_num_threads(1)
    rig = fitter.full
    prob = Problem(rig, target, None, fitter.opts)
    dt = torch.float64
    sk = model.skeleton
    T = torch.tensor(rig.transform, dtype=dt)
    off = torch.tensor(rig.offsets, dtype=dt)
    offsets = torch.tensor(sk.offsets, dtype=dt)
    pre = torch.tensor(sk.pre_rotations, dtype=dt)
    rest_s = torch.tensor(sk.rest_scales, dtype=dt)
    inv_bind = torch.tensor(model.inverse_bind, dtype=dt)
    levels = [torch.tensor(g) for g in sk.levels]
    parents = torch.tensor(sk.parents.astype(np.int64))
    base = torch.tensor(rig.base, dtype=dt)
    ids = torch.tensor(rig.id_shapes3, dtype=dt)
    exs = torch.tensor(rig.ex_shapes3, dtype=dt)
    sidx = torch.tensor(rig.skin_idx)
    sw = torch.tensor(rig.skin_w, dtype=dt)
    tgt = torch.tensor(target, dtype=dt)
    lo, hi = torch.tensor(np.nan_to_num(rig.lo, neginf=-1e9), dtype=dt), torch.tensor(np.nan_to_num(rig.hi, posinf=1e9), dtype=dt)
    limit_w = torch.tensor(prob.limit_w, dtype=dt)
    prior = torch.tensor(prob.prior, dtype=dt)

    def euler(a):  # Rz·Ry·Rx
        cx, cy, cz = torch.cos(a[:, 0]), torch.cos(a[:, 1]), torch.cos(a[:, 2])
        sx, sy, sz = torch.sin(a[:, 0]), torch.sin(a[:, 1]), torch.sin(a[:, 2])
        return torch.stack([cy * cz, -cx * sz + sx * sy * cz, sx * sz + cx * sy * cz,
                            cy * sz, cx * cz + sx * sy * sz, -sx * cz + cx * sy * sz,
                            -sy, sx * cy, cx * cy], -1).view(-1, 3, 3)

    def forward(x):
        jp = (T @ x[:rig.P] + off).view(-1, 7)
        lr_ = pre @ euler(jp[:, 3:6])
        lt = offsets + jp[:, :3]
        ls = torch.exp2(jp[:, 6]) * rest_s
        Rw = torch.zeros(rig.J, 3, 3, dtype=dt)
        tw = torch.zeros(rig.J, 3, dtype=dt)
        sw_ = torch.zeros(rig.J, dtype=dt)
        for g in levels:
            p = parents[g]
            if int(p[0]) < 0:
                Rw = Rw.index_copy(0, g, lr_[g])
                tw = tw.index_copy(0, g, lt[g])
                sw_ = sw_.index_copy(0, g, ls[g])
                continue
            Rw = Rw.index_copy(0, g, Rw[p] @ lr_[g])
            tw = tw.index_copy(0, g, tw[p] + sw_[p, None] * (Rw[p] @ lt[g, :, None])[..., 0])
            sw_ = sw_.index_copy(0, g, sw_[p] * ls[g])
        M = torch.zeros(rig.J, 4, 4, dtype=dt)
        M = torch.cat([torch.cat([Rw * sw_[:, None, None], tw[:, :, None]], 2),
                       torch.tensor([0, 0, 0, 1.0], dtype=dt).expand(rig.J, 1, 4)], 1)
        A = (M @ inv_bind)[:, :3]
        rest = base + torch.einsum("s,svc->vc", x[rig.P:rig.P + rig.NI], ids) + \
            torch.einsum("s,svc->vc", x[rig.P + rig.NI:], exs)
        Ak = A[sidx]
        moved = (Ak[..., :3] @ rest[:, None, :, None])[..., 0] + Ak[..., 3]
        return (sw[..., None] * moved).sum(1)

    x0 = fitter.initial_rotation(np.zeros(rig.N), target)
    x = torch.tensor(x0, dtype=dt, requires_grad=True)
    opt = torch.optim.Adam([x], lr=lr)
    curve = []
    t0 = time.perf_counter()
    for it in range(iterations):
        opt.zero_grad()
        v = forward(x)
        pose = x[:rig.P]
        viol = pose - torch.clamp(pose, lo, hi)
        loss = ((v - tgt) ** 2).sum() + (limit_w * viol * viol).sum() + (prior * x * x).sum()
        loss.backward()
        opt.step()
        if it % 50 == 49 or it == iterations - 1:
            with torch.no_grad():
                e = torch.linalg.norm(forward(x) - tgt, dim=1).mean().item() * 10
            curve.append((it + 1, time.perf_counter() - t0, e))
    seconds = time.perf_counter() - t0 - 0.0
    return seconds, curve[-1][2], curve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--assets", default=None, help="MHR assets folder (default: ../shared/reference/mhr at LOD6)")
    ap.add_argument("--lod", type=int, default=6)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--adam-iterations", type=int, default=2500)
    ap.add_argument("--adam-lr", type=float, default=0.01)
    ap.add_argument("--no-adam", action="store_true")
    args = ap.parse_args()
    assets = args.assets or (REFERENCE if (REFERENCE / f"lod{args.lod}.fbx").is_file() else None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(assets, args.lod)
    print(f"machine: {machine()}")
    print(f"model: {model.sources.get('fbx')} LOD{model.lod}, {model.mesh.num_vertices} vertices, "
          f"correctives {'yes' if model.correctives is not None else 'no'}")
    t0 = time.perf_counter()
    fitter = Fitter(model)
    setup = time.perf_counter() - t0
    rig = fitter.full
    targets = real_targets(model)
    source = "SAM 3D Body LOD1 meshes mapped to this LOD"
    if targets is None:
        rng = np.random.default_rng(1)
        targets = [evaluate(model, plausible(rig, rng))[0] for _ in range(2)]
        source = "synthetic meshes of the model (random plausible parameters)"
    print(f"targets: {source}; fitter setup {setup:.3f} s (once per model)")
    rows = []
    with single_blas_thread():
        fitter.fit_sequence(targets[0][None])  # warm caches
        for k, tgt in enumerate(targets):
            times, errs = [], []
            for _ in range(args.runs):
                t = time.perf_counter()
                res = fitter.fit_sequence(tgt[None])
                times.append(time.perf_counter() - t)
                errs.append(res.vertex_error_mm[0])
            rows.append((f"ours, single frame {k}", statistics.median(times), float(np.median(errs))))
        motion = synthetic_motion(model, rig, args.frames)
        for shared in (False, True):
            times = []
            for _ in range(max(1, args.runs // 2)):
                t = time.perf_counter()
                res = fitter.fit_sequence(motion, single_identity=shared)
                times.append(time.perf_counter() - t)
            sec = statistics.median(times)
            rows.append((f"ours, {args.frames}-frame sequence{' (single identity)' if shared else ''}",
                         sec, float(res.vertex_error_mm.mean()), args.frames / sec))
    print()
    print("| run | time (s) | mean vertex error (mm) | frames/s |")
    print("| --- | ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.3f} | {r[2]:.2f} | {r[3] if len(r) > 3 else 1 / r[1]:.1f} |")
    if args.no_adam:
        return
    print()
    print(f"Adam baseline (torch {__import__('torch').__version__}, lr {args.adam_lr}, {args.adam_iterations} iterations, "
          "same objective and initialisation):")
    print("| target | Adam time (s) | Adam error (mm) | ours time (s) | ours error (mm) | speed-up | Adam reaches our error |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | --- |")
    # the baseline's forward has no correctives: compare with our fit on that same objective
    cmp_fitter = fitter if model.correctives is None else Fitter(model, FitOptions(correctives=False))
    for k, tgt in enumerate(targets):
        sec, err, curve = adam_baseline(model, cmp_fitter, tgt, args.adam_iterations, args.adam_lr)
        if cmp_fitter is fitter:
            ours_t, ours_e = rows[k][1], rows[k][2]
        else:
            with single_blas_thread():
                times, errs = [], []
                for _ in range(args.runs):
                    t = time.perf_counter()
                    res = cmp_fitter.fit_sequence(tgt[None])
                    times.append(time.perf_counter() - t)
                    errs.append(res.vertex_error_mm[0])
            ours_t, ours_e = statistics.median(times), float(np.median(errs))
        reach = next((f"after {it} its, {t:.2f} s" for it, t, e in curve if e <= ours_e), "never")
        print(f"| {k} | {sec:.2f} | {err:.2f} | {ours_t:.3f} | {ours_e:.2f} | {sec / ours_t:.0f}× | {reach} |")


if __name__ == "__main__":
    main()
