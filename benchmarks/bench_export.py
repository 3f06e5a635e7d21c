"""Benchmark ``mhr export``: rigged GLB with 117 morph targets, FBX with 117 blendshape channels, USD,
``--lod all``, a 1000-frame animation (GLB and FBX), against writing the same static mesh with trimesh's own GLB exporter.

    python benchmarks/bench_export.py                      # embedded default model, LOD1
    python benchmarks/bench_export.py --assets DIR --lod 6

Each row is the median of ``--runs`` runs (the model is loaded once beforehand; every row
includes building the file's data and writing it to disk). Budgets are the issue's.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import machine  # noqa: E402


def timed(fn, runs: int) -> tuple[float, object]:  # noqa: ANN001
    times, out = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def without_morphs(model):  # noqa: ANN001, ANN201
    """The same model with no blendshapes (rig and skin only)."""
    from mhr_cli.model import LodMesh, Model

    m = model.mesh
    mesh = LodMesh(m.lod, m.vertices, m.faces, m.skin_indices, m.skin_weights, m.identity_shapes[:0],
                   m.expression_shapes[:0], [], [], m.uvs, m.uv_faces)
    return Model(model.definition, model.skeleton, mesh, model.bind_world, None, model.sources, model.notes)


def animation_params(model, frames: int, seed: int = 0):  # noqa: ANN001, ANN201
    from mhr_cli.params import Params

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, frames)[:, None]
    pose = 0.3 * np.sin(t * rng.uniform(0.5, 2, (1, model.num_parameters)) + rng.uniform(0, 6, (1, model.num_parameters)))
    pose[:, model.definition.scale_mask()] = 0.0
    expr = np.abs(0.5 * np.sin(t * rng.uniform(0.5, 2, (1, 72))))
    return Params(rng.normal(0, 1, (1, 45)), pose, expr, 30.0, f"synthetic {frames}-frame animation")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", type=Path, default=None, help="assets folder (default: the embedded model)")
    ap.add_argument("--lod", type=int, default=1)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--frames", type=int, default=1000)
    args = ap.parse_args()

    from mhr_cli.assets import load_model, resolve_assets
    from mhr_cli.evaluate import RigOptions
    from mhr_cli.export import Options, plan_export, run_plan, write_export
    from mhr_cli.formats import format_for
    from mhr_cli.params import load_params

    def export(path: Path, mdl, params, fmt: str | None = None, **opts) -> Path:  # noqa: ANN001
        """Evaluate and encode one file, as ``mhr export`` does."""
        return write_export(path, mdl, params, format_for(path, fmt), RigOptions(**opts))[0]

    warnings.simplefilter("ignore")
    assets = resolve_assets(args.assets)
    model = load_model(assets, args.lod)
    label = f"LOD{args.lod} of {assets}"
    neutral = load_params(None, model)
    rows: list[tuple[str, float, float | None, str, float | None]] = []  # name, seconds, MB, budget, ratio
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        # the peer: trimesh writing the same static mesh (rest vertices, normals, UVs) as GLB
        import trimesh
        from trimesh.visual import TextureVisuals
        from trimesh.visual.material import PBRMaterial

        from mhr_cli.formats.meshdata import split_uv_seams, vertex_normals

        m = model.mesh
        topo = split_uv_seams(m.faces, m.num_vertices, m.uvs, m.uv_faces)
        v = topo.expand(m.vertices) * 0.01
        n = topo.expand(vertex_normals(m.vertices, m.faces))

        def peer() -> Path:
            visual = TextureVisuals(uv=topo.uvs, material=PBRMaterial(baseColorFactor=[200, 160, 140, 255])) \
                if topo.uvs is not None else None
            mesh = trimesh.Trimesh(v, topo.faces, vertex_normals=n, visual=visual, process=False)
            out = tmp / "peer.glb"
            out.write_bytes(mesh.export(file_type="glb", include_normals=True))
            return out

        t_peer, p = timed(peer, args.runs)
        rows.append(("trimesh GLB, static mesh (peer)", t_peer, p.stat().st_size / 1e6, "", 1.0))

        t, p = timed(lambda: export(tmp / "static.glb", model, neutral, "mesh-glb"), args.runs)
        rows.append(("mhr mesh-glb, static posed mesh", t, p.stat().st_size / 1e6, "", t / t_peer))

        bare = without_morphs(model)
        bare_neutral = load_params(None, bare)
        t, p = timed(lambda: export(tmp / "skin.glb", bare, bare_neutral), args.runs)
        rows.append(("mhr glb, rig + skin, no morph targets", t, p.stat().st_size / 1e6, "", t / t_peer))

        t, p = timed(lambda: export(tmp / "full.glb", model, neutral), args.runs)
        ntargets = len(m.identity_shapes) + len(m.expression_shapes)
        rows.append((f"mhr glb, rig + {ntargets} sparse morph targets", t, p.stat().st_size / 1e6,
                     "<= 1.0 s, <= 15 MB", t / t_peer))

        t, p = timed(lambda: export(tmp / "full.fbx", model, neutral), args.runs)
        rows.append((f"mhr fbx, rig + {ntargets} blendshape channels", t, p.stat().st_size / 1e6, "<= 1.0 s",
                     t / t_peer))

        t, p = timed(lambda: export(tmp / "full.usdc", model, neutral), args.runs)
        rows.append(("mhr usd (.usdc), rig + morph targets", t, p.stat().st_size / 1e6, "<= 2 s", t / t_peer))

        anim = animation_params(model, args.frames)
        t, p = timed(lambda: export(tmp / "anim.glb", model, anim, fps=30.0), max(1, args.runs // 2))
        rows.append((f"mhr glb, {args.frames}-frame animation", t, p.stat().st_size / 1e6, "<= 5 s", t / t_peer))
        t, p = timed(lambda: export(tmp / "anim.fbx", model, anim, fps=30.0), max(1, args.runs // 2))
        rows.append((f"mhr fbx, {args.frames}-frame animation", t, p.stat().st_size / 1e6, "<= 5 s", t / t_peer))
        if model.correctives is not None:
            from mhr_cli.correctives import pose_features

            hidden = model.correctives.hidden(pose_features(model.joint_parameters(anim.pose)))
            active = int((hidden.max(axis=0) > 0).sum())
            t, p = timed(lambda: export(tmp / "anim_corr.glb", model, anim, fps=30.0, bake_correctives=True), 1)
            rows.append((f"  + --bake-correctives ({active} of {model.correctives.num_hidden} units)", t,
                         p.stat().st_size / 1e6, "", t / t_peer))

        if assets is not None:
            def lod_all() -> list[Path]:
                out = tmp / "all"
                out.mkdir(exist_ok=True)
                plan = plan_export(None, out / "body.glb", assets, Options(lod="all"))
                (res,) = run_plan(plan)
                assert res.ok, res.error
                return [Path(o["path"]) for o in res.outputs]

            t, files = timed(lod_all, max(1, args.runs // 2))
            rows.append((f"mhr export --lod all glb ({len(files)} LODs)", t,
                         sum(f.stat().st_size for f in files) / 1e6, "<= 10 s", t / t_peer))

    print(f"# mhr export benchmark: {label}, {m.num_vertices} vertices, {len(m.faces)} triangles")
    print(f"# machine: {machine()}; median of {args.runs} runs")
    print(f"| {'case':<46} | {'seconds':>8} | {'MB':>7} | {'vs trimesh':>10} | budget |")
    print(f"|{'-' * 48}|{'-' * 10}|{'-' * 9}|{'-' * 12}|--------|")
    for name, t, mb, budget, ratio in rows:
        mb_s = f"{mb:7.2f}" if mb is not None else "      -"
        r_s = f"{ratio:9.2f}x" if ratio is not None else "         -"
        print(f"| {name:<46} | {t:8.3f} | {mb_s} | {r_s} | {budget} |")


if __name__ == "__main__":
    main()
