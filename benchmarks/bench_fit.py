"""Benchmark of ``mhr fit``: the fitter beside its recorded figures before issue 11's speed work, and Adam.

    python benchmarks/bench_fit.py                      # real LOD6 (../shared/reference/mhr)
    python benchmarks/bench_fit.py --lod 1              # the embedded default model at LOD1
    python benchmarks/bench_fit.py --assets DIR --lod N # any model

Targets: at LOD6 with the reference data, SAM 3D Body's real LOD1 meshes mapped to LOD6; otherwise
synthetic meshes of the model itself (plausible random parameters, with correctives when the
model has them). Sequences (30 frames): a smooth synthetic motion of one person (exact meshes of
the model), and with the reference data a "real" one: img_subj00's person moving from its own
pose to img_subj01's with a small per-frame jitter of the pose parameters, carrying img_subj00's
real departure from the model (its residual, moved by the skinning); each fitted with per-frame
and with one shared identity.

The fitter before the speed work is no longer in the tree; its figures, measured interleaved with
today's fitter on the machine the README names, are data (``benchmarks/fit_baseline.json``) and
printed beside the new numbers (a ratio against them compares different days: read it with the
load line). Reported: medians over ``--runs`` runs, wall time, one BLAS thread. The Adam baseline is MHR's PyTorch-style fit: Adam (lr 0.01, 2500 iterations) on
the same objective (squared vertex distances + the same soft limits and priors), from the
same rigid initialisation, in torch with autograd.
"""
from __future__ import annotations

import argparse
import json
import os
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


SAM3D = ("img_subj00", "img_subj01")
BASELINE = json.loads((Path(__file__).with_name("fit_baseline.json")).read_text(encoding="utf-8"))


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
    for name in SAM3D:
        with np.load(REFERENCE / "sam3d_body_outputs" / f"{name}.npz") as z:
            out.append(m.apply(faces, z["pred_vertices"] * np.array([1.0, -1.0, -1.0]) * 100.0))
    return out


def sam3d_output(name: str) -> dict[str, np.ndarray]:
    with np.load(REFERENCE / "sam3d_body_outputs" / f"{name}.npz") as z:
        return {k: z[k] for k in z.files}


def true_parameters(o: dict[str, np.ndarray]) -> np.ndarray:
    """SAM 3D Body's own MHR parameters of an output as one fitter vector (pose ‖ identity ‖ expression)."""
    return np.concatenate([o["mhr_model_params"], o["shape_params"], o["expr_params"]]).astype(np.float64)


def real_motion(model, rig: Rig, targets: list[np.ndarray], frames: int, jitter: float = 0.003,  # noqa: ANN001
                seed: int = 0) -> np.ndarray:
    """One person (img_subj00) moving from its pose to img_subj01's, with its real residual and jitter.

    The pose parameters (not the skeleton scale) go from SAM 3D Body's own for img_subj00 to those for
    img_subj01 (smoothstep), with per-frame Gaussian jitter (``jitter`` rad or cm: an estimate per
    video frame is noisy). The real mesh's departure from its own parameters' mesh is taken to the
    rest pose through each vertex's blended skinning transform L_i and carried along:
    target_f = M(x_f) + L_i(x_f) L_i(x_0)⁻¹ r_i. Frame 0 is the real mesh itself.
    """
    x0, x1 = (true_parameters(sam3d_output(n)) for n in SAM3D)
    pose = np.zeros(rig.N, bool)
    pose[:rig.P] = ~model.definition.scale_mask()   # the person (identity, skeleton scale, expression) stays
    u = np.linspace(0.0, 1.0, frames)
    u = u * u * (3 - 2 * u)
    xs = np.repeat(x0[None], frames, 0)
    xs[:, pose] += u[:, None] * (x1[pose] - x0[pose])
    xs[1:, pose] += np.random.default_rng(seed).normal(0.0, jitter, (frames - 1, int(pose.sum())))
    c0 = rig.forward(x0)
    rest_residual = np.linalg.solve(rig.blended_linear(c0), (targets[0] - c0["verts"])[..., None])

    def carried(x: np.ndarray) -> np.ndarray:
        c = rig.forward(x)
        return c["verts"] + (rig.blended_linear(c) @ rest_residual)[..., 0]

    return np.stack([carried(x) for x in xs])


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


def interleaved(jobs: dict, runs: int) -> dict:
    """Median wall time and the last result of each job, running them in turn ``runs`` times (so a
    change in the machine's load hits every job alike)."""
    times: dict = {name: [] for name in jobs}
    last: dict = {}
    for _ in range(runs):
        for name, fn in jobs.items():
            t = time.perf_counter()
            last[name] = fn()
            times[name].append(time.perf_counter() - t)
    return {name: (statistics.median(times[name]), last[name]) for name in jobs}


def joint_error_cm(model, res, k: int) -> float:  # noqa: ANN001
    """Mean world-joint distance (cm) of fit ``res`` to SAM 3D Body's own joints of output ``k``."""
    fitted = model.evaluate(res.identity, res.pose, res.expression).joints[0]
    truth = sam3d_output(SAM3D[k])["pred_joint_coords"] * np.array([1.0, -1.0, -1.0]) * 100.0
    return float(np.linalg.norm(fitted - truth, axis=1).mean())


def _recorded(real: bool, lod: int) -> dict | None:
    """The recorded figures of the fitter before the speed work for this case (None: none recorded)."""
    return BASELINE["lod6_real"] if real and lod == 6 else BASELINE["lod1_default"] if lod == 1 and not real else None


def compare_fitters(model, fitter, targets: list[np.ndarray], sequences: dict, runs: int,  # noqa: ANN001
                    real: bool) -> None:
    """Tables of the current fitter beside the recorded one: single frames, then sequences."""
    rec = _recorded(real, model.lod) or {}
    na = "n/a"
    print("| single frame | before, recorded (s) | now (s) | ratio | vertex error before → now (mm) |"
          + (" joint error now (cm) |" if real else ""))
    print("| --- | ---: | ---: | ---: | --- |" + (" ---: |" if real else ""))
    for k, tgt in enumerate(targets):
        name = SAM3D[k] if real else str(k)
        tn, rn = interleaved({"now": lambda: fitter.fit_sequence(tgt[None])}, runs)["now"]
        tb = rec.get("single_frame_s", {}).get(name)
        eb = rec.get("single_frame_vertex_error_mm", {}).get(name)
        row = (f"| {name} | {tb if tb is not None else na} | {tn:.3f} | "
               f"{f'{tb / tn:.2f}×' if tb else na} | {eb if eb is not None else na} → {rn.vertex_error_mm[0]:.2f} |")
        if real:
            row += f" {joint_error_cm(model, rn, k):.2f} |"
        print(row)
    print()
    print("| sequence | before, recorded (frames/s) | now (frames/s) | ratio | mean (max) vertex error now (mm) |")
    print("| --- | ---: | ---: | ---: | --- |")
    for name, frames in sequences.items():
        for shared in (False, True):
            tn, rn = interleaved({"now": lambda: fitter.fit_sequence(frames, single_identity=shared)},
                                 max(1, runs // 2))["now"]
            F = len(frames)
            label = f"{name}{', single identity' if shared else ''}"
            fb = rec.get("sequence_frames_per_s", {}).get(label)
            print(f"| {name}, {F} frames{', single identity' if shared else ''} | {fb if fb is not None else na} | "
                  f"{F / tn:.1f} | {f'{F / tn / fb:.2f}×' if fb else na} | "
                  f"{rn.vertex_error_mm.mean():.2f} ({rn.vertex_error_mm.max():.2f}) |")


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
    print(f"machine: {machine()}; load average {os.getloadavg()[0]:.2f} at the start")
    print(f"model: {model.sources.get('fbx')} LOD{model.lod}, {model.mesh.num_vertices} vertices, "
          f"correctives {'yes' if model.correctives is not None else 'no'}")
    t0 = time.perf_counter()
    fitter = Fitter(model)
    setup = time.perf_counter() - t0
    rig = fitter.full
    targets = real_targets(model)
    real = targets is not None
    source = "SAM 3D Body LOD1 meshes mapped to this LOD"
    if not real:
        rng = np.random.default_rng(1)
        targets = [evaluate(model, plausible(rig, rng))[0] for _ in range(2)]
        source = "synthetic meshes of the model (random plausible parameters)"
    print(f"targets: {source}")
    sequences = {"synthetic motion": synthetic_motion(model, rig, args.frames)}
    if real:
        sequences["SAM 3D Body person in motion"] = real_motion(model, rig, targets, args.frames)
    with single_blas_thread():
        t0 = time.perf_counter()
        fitter.fit_sequence(targets[0][None])   # the first fit also builds the per-stage caches
        print(f"setup + first fit (cold caches): {setup:.3f} + {time.perf_counter() - t0:.3f} s")
        print(f"before = the fitter before issue 11's speed work, recorded ({BASELINE['what']}); now: medians of "
              f"{args.runs} runs (sequences: half as many), wall time, one BLAS thread")
        print()
        compare_fitters(model, fitter, targets, sequences, args.runs, real)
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
        with single_blas_thread():
            ours_t, res = interleaved({"now": lambda: cmp_fitter.fit_sequence(tgt[None])}, args.runs)["now"]
        ours_e = float(res.vertex_error_mm[0])
        reach = next((f"after {it} its, {t:.2f} s" for it, t, e in curve if e <= ours_e), "never")
        print(f"| {k} | {sec:.2f} | {err:.2f} | {ours_t:.3f} | {ours_e:.2f} | {sec / ours_t:.0f}× | {reach} |")


if __name__ == "__main__":
    main()
