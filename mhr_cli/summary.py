"""``mhr info``: what a model holds."""
from __future__ import annotations

from pathlib import Path
from typing import Any


from mhr_cli.model import available_lods, load_model, resolve_assets


def model_summary(assets: str | Path | None, lod: int | None = None) -> dict[str, Any]:
    """A JSON-able summary of the model's LODs, skeleton, parameters, shapes and sources."""
    folder = resolve_assets(assets)
    lods = available_lods(folder) if lod is None else [lod]
    out: dict[str, Any] = {"assets": str(folder), "lods": {}}
    model = None
    for n in lods:
        model = load_model(folder, n)
        m = model.mesh
        out["lods"][str(n)] = {
            "vertices": m.num_vertices, "faces": int(m.faces.shape[0]),
            "max_influences": m.max_influences, "uvs": m.uvs is not None,
            "correctives": model.correctives is not None,
            "corrective_hidden_units": model.correctives.num_hidden if model.correctives else 0,
            "fbx": model.sources["fbx"],
        }
    assert model is not None
    d = model.definition
    scale = d.scale_mask()
    s = model.skeleton
    out.update({
        "joints": s.num_joints, "root": s.names[0],
        "parameters": {"total": d.num_parameters, "pose": int((~scale).sum()), "scale": int(scale.sum()),
                       "sets": {k: len(v) for k, v in sorted(d.parameter_sets.items())},
                       "limits": len(d.limits), "pose_constraints": sorted(d.pose_constraints)},
        "identity_blendshapes": int(model.mesh.identity_shapes.shape[0]),
        "expression_blendshapes": int(model.mesh.expression_shapes.shape[0]),
        "model_definition": model.sources["model"],
        "notes": model.notes,
    })
    return out


def format_summary(s: dict[str, Any]) -> str:
    """Human-readable form of :func:`model_summary`."""
    p = s["parameters"]
    lines = [f"assets: {s['assets']}",
             f"skeleton: {s['joints']} joints (root '{s['root']}')",
             f"parameters: {p['total']} ({p['pose']} pose + {p['scale']} skeleton scale), "
             f"{p['limits']} limits, sets: {', '.join(f'{k} ({v})' for k, v in p['sets'].items())}",
             f"blendshapes: {s['identity_blendshapes']} identity, {s['expression_blendshapes']} expression",
             f"model definition: {s['model_definition']}",
             "LOD  vertices   faces  influences  UVs  correctives"]
    for n, l in s["lods"].items():
        corr = f"yes ({l['corrective_hidden_units']} hidden)" if l["correctives"] else "no"
        lines.append(f"{n:>3}  {l['vertices']:>8}  {l['faces']:>6}  {l['max_influences']:>10}  "
                     f"{'yes' if l['uvs'] else 'no':>3}  {corr}")
    for note in s.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)
