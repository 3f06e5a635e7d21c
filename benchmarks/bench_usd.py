"""USD export speed and size: ``python benchmarks/bench_usd.py [--assets DIR] [--lod N] [--runs 5]``.

Writes the model's UsdSkel asset (117 live blendshapes) as usdc / usda / usdz, an animation, a
bake-identity avatar and, where the model has pose correctives, an animation with the correctives
as blendshapes; median of ``--runs`` runs each. Named peer: usd-core writing the same posed mesh
as a plain static ``UsdGeom.Mesh`` (points + faces, no rig), the least any USD exporter does.
Target (issue 4): LOD1 USD ≤ 2 s.

Without ``--assets`` the embedded default model is used. A model without corrective files gets
MHR-sized synthetic ones (``benchmarks.common.mhr_sized_correctives``) for the corrective case.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.common import REFERENCE, machine, median_time, mhr_sized_correctives, real_first_layer  # noqa: E402
TARGET_S = 2.0


def sam3d_params(model, frames: int = 1):  # noqa: ANN001, ANN201
    from mhr_cli.params import Params

    npz = REFERENCE / "sam3d_body_outputs" / "img_subj00.npz"
    if npz.is_file():
        with np.load(npz) as z:
            ident, pose, expr = z["shape_params"][None], z["mhr_model_params"][None], z["expr_params"][None]
    else:
        rng = np.random.default_rng(0)
        ident, pose, expr = rng.normal(0, 1, (1, 45)), np.zeros((1, model.num_parameters)), np.zeros((1, 72))
    s = np.linspace(0, 1, frames)[:, None] if frames > 1 else np.ones((1, 1))
    pose = pose * s
    mask = model.definition.scale_mask()
    pose[:, mask] = pose[-1:, mask]
    expr = np.random.default_rng(1).uniform(0, 0.8, (frames, 72))
    return Params(ident.astype(np.float64), pose.astype(np.float64), expr, fps=30.0)


def peer_static_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """usd-core, minimal: one static UsdGeom.Mesh (what a mesh-only USD export writes)."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    mesh = UsdGeom.Mesh.Define(stage, "/Body")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(vertices, np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, np.int32).ravel()))
    stage.GetRootLayer().Export(str(path))


def active_correctives(model, frames: int) -> str:  # noqa: ANN001
    """How many of the corrective network's hidden units a real pose / animation activates."""
    import scipy.sparse as sp

    from mhr_cli.correctives import Correctives, pose_features

    corr = model.correctives
    if corr is None:
        first = real_first_layer()
        if first is None:
            return "no corrective first layer available"
        corr = Correctives(first, sp.csr_matrix((first.shape[0], 3)))
    h1 = corr.hidden(pose_features(model.joint_parameters(sam3d_params(model, 1).pose)))
    hF = corr.hidden(pose_features(model.joint_parameters(sam3d_params(model, frames).pose)))
    return (f"{int((h1 > 0).sum())} of {corr.num_hidden} hidden units active in the real SAM 3D Body pose; "
            f"{int((hF.max(0) > 0).sum())} over a {frames}-frame rest→pose animation (= extra BlendShapes "
            "written by bake_correctives)")


def bench(model, label: str, runs: int, frames: int, density: float) -> list[tuple]:  # noqa: ANN001
    from mhr_cli.evaluate import RigOptions
    from mhr_cli.export import write_export

    rows = []
    one = sam3d_params(model, 1)
    anim = sam3d_params(model, frames)
    with tempfile.TemporaryDirectory(prefix="bench-usd-") as d:
        d = Path(d)
        posed = model.evaluate(one.identity, one.pose, one.expression).vertices[0]
        peer_path = d / "peer.usdc"
        peer = median_time(lambda: peer_static_mesh(peer_path, posed, model.faces), runs)
        rows.append((label, "peer: usd-core static mesh (usdc)", peer, peer_path.stat().st_size, None))
        cases = [("usdc, 1 pose, 117 blendshapes", "x.usdc", one, {}),
                 ("usda, 1 pose", "x.usda", one, {}),
                 ("usdz, 1 pose", "x.usdz", one, {}),
                 (f"usdc, {frames}-frame animation", "a.usdc", anim, {}),
                 ("usdc, bake-identity (72 shapes)", "b.usdc", one, {"bake_identity": True})]
        cases = [c + (model,) for c in cases]
        if model.correctives is not None:
            cases.append((f"usdc, {frames} frames, correctives as blendshapes", "c.usdc", anim,
                          {"bake_correctives": True}, model))
        else:
            from mhr_cli.model import Model

            synth = Model(model.definition, model.skeleton, model.mesh, model.bind_world,
                          mhr_sized_correctives(model, density), model.sources)
            cases.append((f"usdc, {frames} frames, correctives as blendshapes (synthetic MHR-sized 2nd layer, "
                          f"{density:.0%} of vertices per unit)", "c.usdc", anim, {"bake_correctives": True}, synth))
        for name, fname, params, opts, mdl in cases:
            path = d / fname
            options = RigOptions(fps=30.0, **opts)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t = median_time(lambda: write_export(path, mdl, params, options=options), runs)
            rows.append((label, name, t, path.stat().st_size, t / peer))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--assets", help="MHR assets folder (default: the embedded model)")
    ap.add_argument("--lod", type=int, default=1)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--corrective-density", type=float, default=0.10,
                    help="vertices per hidden unit of the synthetic corrective layer used when the model has none")
    args = ap.parse_args()

    from mhr_cli.errors import MhrError
    from mhr_cli.assets import load_model

    models = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            m = load_model(args.assets, lod=args.lod)
            models.append((m, f"LOD{args.lod} ({m.mesh.num_vertices} v)"))
        except MhrError as e:
            if args.assets:
                raise SystemExit(f"error: {e}")
            print(f"note: {e}\n      using the real LOD6 from {REFERENCE}")
            m = load_model(REFERENCE, lod=6)
            models.append((m, f"LOD6 real ({m.mesh.num_vertices} v)"))
    print(f"machine: {machine()}; runs: {args.runs} (median)")
    rows = []
    for model, label in models:
        rows += bench(model, label, args.runs, args.frames, args.corrective_density)
    w = max(len(r[1]) for r in rows)
    print(f"\n{'model':<24} {'case':<{w}} {'median s':>9} {'MB':>8} {'× peer':>7}")
    for label, name, t, size, ratio in rows:
        print(f"{label:<24} {name:<{w}} {t:>9.3f} {size / 1e6:>8.2f} {'' if ratio is None else f'{ratio:7.1f}'}")
    print(f"\ntarget: LOD1 USD ≤ {TARGET_S} s")
    for model, label in models:
        print(f"correctives ({label}): {active_correctives(model, args.frames)}")


if __name__ == "__main__":
    main()
