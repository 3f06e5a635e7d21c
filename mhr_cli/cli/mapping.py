"""``mhr mapping build``: a barycentric topology mapping between two meshes in a common rest pose."""
from __future__ import annotations

import time
from pathlib import Path

import click

from mhr_cli.cli.shared import SafePath, output_option


@click.group("mapping")
def mapping_group() -> None:
    """Barycentric topology mappings between meshes."""


@mapping_group.command("build")
@click.argument("src", type=SafePath(dir_okay=False, path_type=Path))
@click.argument("dst", type=SafePath(dir_okay=False, path_type=Path))
@output_option("Mapping .npz (triangle_ids, baryc_coords): one SRC triangle per DST vertex.")
def mapping_build(src: Path, dst: Path, output: Path) -> None:
    """Map DST's vertices onto SRC's surface (closest point); both meshes in one rest pose and unit.

    SRC and DST are .obj/.ply/.npz meshes (an .npz with vertices/faces, or an SMPL-family
    model's v_template/f). The result transfers any per-vertex quantity from SRC to DST.
    """
    import numpy as np

    from mhr_cli.formats.mapping import build_mapping, save_mapping
    from mhr_cli.formats.mesh import read_mesh
    from mhr_cli.outputs import OutputRun, check_output

    check_output(output, "output", (".npz",), inputs=(src, dst))
    sv, sf = read_mesh(src, need_faces=True)
    dv, _ = read_mesh(dst, need_faces=False)
    t0 = time.perf_counter()
    mapping, dist = build_mapping(sv, sf, dv)
    with OutputRun().guard() as run:
        run.folder_for(output)
        save_mapping(mapping, output)
    diag = float(np.linalg.norm(sv.max(0) - sv.min(0)))
    far = int((dist > 0.02 * diag).sum())
    click.echo(f"wrote {output}: {len(dv)} target vertices onto {len(sf)} source triangles "
               f"in {time.perf_counter() - t0:.2f} s")
    click.echo(f"distance to the source surface (mesh units): mean {dist.mean():.4g}, median "
               f"{np.median(dist):.4g}, 95% {np.percentile(dist, 95):.4g}, max {dist.max():.4g} "
               f"(vertex {int(dist.argmax())}); {far} vertex(es) farther than 2% of the source size ({0.02 * diag:.4g})")
    if far:
        click.echo("warning: some target vertices are far from the source surface: are both meshes in the "
                   "same rest pose, unit and frame?", err=True)


COMMANDS = [mapping_group]
