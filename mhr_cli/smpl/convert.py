"""SMPL-family ⇄ MHR conversion: evaluate one model, map its meshes to the other topology, fit.

``smpl2mhr``: SMPL(-X) parameters → SMPL(-X) meshes (metres) → barycentric map to
MHR's topology (cm) → :class:`mhr_cli.fit.fitter.Fitter`. ``mhr2smpl``: MHR parameters →
MHR meshes → map to the SMPL(-X) topology → :class:`mhr_cli.smpl.fitter.SmplFitter`.

Mappings are MHR's files (``smpl2mhr``, ``smplx2mhr``: per MHR LOD1 vertex an
SMPL(-X) triangle; ``mhr2smpl``, ``mhr2smplx``: per SMPL(-X) vertex an MHR LOD1
triangle) or any built with ``mhr mapping build``. A mapping to LOD1 is
chained with ``lod_mappings/lod1_to_lod{N}_mapping.npz`` when fitting another LOD.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from mhr_cli.constants import LOD1_VERTICES
from mhr_cli.errors import FitError
from mhr_cli.files import write_result
from mhr_cli.fit.fitter import Fitter
from mhr_cli.fit.options import FitOptions
from mhr_cli.fit.lodmap import VertexMap, assets_folder, check_mapping, lod1_faces
from mhr_cli.formats.mapping import Mapping, load_mapping
from mhr_cli.model import Model
from mhr_cli.smpl.body import SmplModel, SmplParams, forward, split_full_pose
from mhr_cli.smpl.fitter import SmplFitter

CM = 100.0


def _topology(kind: str) -> str:
    return "smplx" if kind == "smplx" else "smpl"  # SMPL and SMPL+H share a mesh


def _default_mapping(folder: Path | None, stem: str, what: str, build_args: str) -> Path:
    """The assets folder's ``smpl_mappings/{stem}_mapping.npz`` (or one beside the LODs)."""
    cands = [] if folder is None else [folder / "smpl_mappings" / f"{stem}_mapping.npz",
                                       folder / f"{stem}_mapping.npz"]
    for c in cands:
        if c.is_file():
            return c
    raise FitError(f"no {what} mapping in the assets folder: pass --mapping FILE "
                   f"(build one with: mhr mapping build {build_args} -o FILE)")


def _open_mapping(model: Model, smpl: SmplModel, mapping: str | Path | None, to_mhr: bool
                  ) -> tuple[Path | None, Path, Mapping]:
    """The assets folder, the mapping's path (given, or the folder's own) and the mapping, checked
    against its source mesh (SMPL's for ``to_mhr``, else the model's)."""
    folder = assets_folder(model)
    topo = _topology(smpl.kind)
    if to_mhr:
        stem, what, args = f"{topo}2mhr", f"{topo.upper()}→MHR", "SMPL_REST_MESH MHR_REST_MESH"
        faces, mesh = smpl.faces, f"the {smpl.kind.upper()} mesh"
    else:
        stem, what, args = f"mhr2{topo}", f"MHR→{topo.upper()}", "MHR_REST_MESH SMPL_REST_MESH"
        faces, mesh = model.faces, f"the LOD{model.lod} MHR mesh"
    path = Path(mapping) if mapping is not None else _default_mapping(folder, stem, what, args)
    return folder, path, check_mapping(load_mapping(path), path, len(faces), mesh)


def smpl_to_mhr_map(model: Model, smpl: SmplModel, mapping: str | Path | None = None) -> VertexMap:
    """The map from ``smpl``'s vertices (m) to ``model``'s (cm, at its LOD)."""
    folder, path, m = _open_mapping(model, smpl, mapping, to_mhr=True)
    V = model.mesh.num_vertices
    steps = [(m, smpl.faces)]
    desc = f"{path.name}"
    if m.num_targets != V:
        if m.num_targets != LOD1_VERTICES or model.lod == 1 or folder is None:
            raise FitError(f"{path}: maps onto {m.num_targets} vertices but the LOD{model.lod} model has {V}")
        chain = folder / "lod_mappings" / f"lod1_to_lod{model.lod}_mapping.npz"
        if not chain.is_file():
            raise FitError(f"{path}: maps onto LOD1; fitting LOD{model.lod} needs {chain}")
        faces1 = lod1_faces(folder)
        steps.append((check_mapping(load_mapping(chain), chain, len(faces1), "LOD1"), faces1))
        desc += f" + {chain.name}"
        if steps[-1][0].num_targets != V:
            raise FitError(f"{chain}: maps onto {steps[-1][0].num_targets} vertices, the LOD{model.lod} model has {V}")
    return VertexMap(steps, CM, desc)


def mhr_to_smpl_map(model: Model, smpl: SmplModel, mapping: str | Path | None = None) -> VertexMap:
    """The map from ``model``'s vertices (cm) to ``smpl``'s (m)."""
    _, path, m = _open_mapping(model, smpl, mapping, to_mhr=False)
    if m.num_targets != smpl.num_vertices:
        raise FitError(f"{path}: maps onto {m.num_targets} vertices but {smpl.source} has {smpl.num_vertices}")
    return VertexMap([(m, model.faces)], 1.0 / CM, path.name)


def smpl_meshes(smpl: SmplModel, params: SmplParams, chunk: int = 64) -> np.ndarray:
    """Posed SMPL-family vertices ``(F, V, 3)`` metres, evaluated in chunks of frames."""
    out = []
    F = params.num_frames
    pick = lambda a, s: None if a is None else (a if a.shape[0] == 1 else a[s])  # noqa: E731
    for f0 in range(0, F, chunk):
        s = slice(f0, min(F, f0 + chunk))
        sub = SmplParams(pick(params.betas, s), params.full_pose[s], params.transl[s], pick(params.expression, s))
        out.append(forward(smpl, sub).vertices)
    return np.concatenate(out)


def smpl_to_mhr(model: Model, smpl: SmplModel, params: SmplParams, mapping: str | Path | None = None,
                single_identity: bool = True, options: FitOptions | None = None,
                progress: Callable[[int], None] | None = None):
    """SMPL(-X) parameters → MHR :class:`FitResult` (and the map used)."""
    vmap = smpl_to_mhr_map(model, smpl, mapping)
    targets = vmap(smpl_meshes(smpl, params))
    res = Fitter(model, options).fit_sequence(targets, single_identity=single_identity, progress=progress)
    return res, vmap


def mhr_to_smpl(model: Model, smpl: SmplModel, identity: np.ndarray, pose: np.ndarray, expression: np.ndarray,
                mapping: str | Path | None = None, single_shape: bool = True, options: FitOptions | None = None,
                num_betas: int | None = None, progress: Callable[[int], None] | None = None):
    """MHR parameters → SMPL-family :class:`SmplParams`, per-frame errors (mm) and the map used."""
    vmap = mhr_to_smpl_map(model, smpl, mapping)
    posed = model.evaluate(identity, pose, expression)
    targets = vmap(posed.vertices)
    params, err = SmplFitter(smpl, options, num_betas).fit_sequence(targets, single_shape, progress)
    return params, err, vmap


def write_smpl_params(path: str | Path, smpl: SmplModel, params: SmplParams, errors_mm: np.ndarray,
                      fps: float | None = None) -> None:
    """SMPL-family parameters as per-part fields plus AMASS's ``poses``/``trans`` (npz or json)."""
    F = params.num_frames
    arrays: dict[str, np.ndarray] = {}
    betas = params.betas[0] if params.betas.shape[0] == 1 else params.betas
    arrays["betas"] = np.asarray(betas, np.float64)
    for k, v in split_full_pose(smpl, params.full_pose).items():
        arrays[k] = np.asarray(v, np.float64)
    arrays["transl"] = np.asarray(params.transl, np.float64)
    if params.expression is not None:
        arrays["expression"] = np.broadcast_to(params.expression, (F, params.expression.shape[1])).astype(np.float64)
    arrays["poses"] = params.full_pose.reshape(F, -1).astype(np.float64)
    arrays["trans"] = arrays["transl"]
    arrays["gender"] = np.asarray(smpl.gender)
    arrays["model_type"] = np.asarray(smpl.kind)
    arrays["flat_hand_mean"] = np.asarray(True)
    if fps:
        arrays["mocap_framerate"] = np.asarray(float(fps))
    arrays["vertex_error_mm"] = np.asarray(errors_mm, np.float64)
    write_result(path, arrays)
