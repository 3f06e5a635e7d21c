"""Conformance with the real MHR release: LOD6 evaluated with real SAM 3D Body outputs."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from mhr_cli.formats.mapping import load_mapping
from mhr_cli.cli import main
from tests.conftest import SAM3D, camera_to_model


@pytest.fixture(scope="module")
def lod1_faces(reference_dir) -> np.ndarray:
    mesh = trimesh.load(reference_dir / "lod1_rest_face_mask.ply", process=False)
    return np.asarray(mesh.faces)


@pytest.mark.parametrize("name", SAM3D)
def test_joints_equal_sam3d_body(lod6_model, sam3d_outputs, name) -> None:
    o = sam3d_outputs[name]
    posed = lod6_model.evaluate(o["shape_params"], o["mhr_model_params"], o["expr_params"])
    pred = posed.state.translation[0] * np.array([1, -1, -1]) / 100.0  # model cm -> camera metres
    err = np.abs(pred - o["pred_joint_coords"]).max()
    assert err <= 1e-5, f"max joint error {err:.3g} m"


@pytest.mark.parametrize("name", SAM3D)
def test_vertices_match_sam3d_body(lod6_model, sam3d_outputs, reference_dir, lod1_faces, name) -> None:
    o = sam3d_outputs[name]
    posed = lod6_model.evaluate(o["shape_params"], o["mhr_model_params"], o["expr_params"])
    mapping = load_mapping(reference_dir / "lod_mappings" / "lod1_to_lod6_mapping.npz")
    target = mapping.apply(lod1_faces, camera_to_model(o["pred_vertices"]))
    err_mm = np.linalg.norm(posed.vertices[0] - target, axis=1) * 10
    assert np.median(err_mm) <= 2.0, f"median vertex error {np.median(err_mm):.3f} mm"


def test_rest_mesh_matches_lod1_rest(lod6_model, reference_dir, lod1_faces) -> None:
    """The LOD6 rest mesh is the LOD1 rest mesh through MHR's own (lossy, ~3 mm) LOD mapping: same frame and units."""
    lod1 = np.asarray(trimesh.load(reference_dir / "lod1_rest_face_mask.ply", process=False).vertices)
    mapped = load_mapping(reference_dir / "lod_mappings" / "lod1_to_lod6_mapping.npz").apply(lod1_faces, lod1)
    assert np.median(np.linalg.norm(mapped - lod6_model.mesh.vertices, axis=1)) < 0.5  # cm


def test_cli_eval_on_a_sam3d_file(reference_dir, sam3d_outputs, tmp_path) -> None:
    src = reference_dir / "sam3d_body_outputs" / "img_subj01.npz"
    r = CliRunner().invoke(main, ["eval", "--assets", str(reference_dir), "--lod", "6", "--params", str(src),
                                  "-o", str(tmp_path / "o.npz")])
    assert r.exit_code == 0, r.output
    assert "without pose correctives" in r.output  # said once, as a warning
    with np.load(tmp_path / "o.npz") as z:
        joints = z["joints"][0] * np.array([1, -1, -1]) / 100
    assert np.abs(joints - sam3d_outputs["img_subj01"]["pred_joint_coords"]).max() <= 1e-5


def test_the_official_unzipped_assets_folder_works_as_assets(reference_dir, tmp_path) -> None:
    """facebookresearch/MHR's release: ``unzip assets.zip`` makes ``assets/`` (lod?.fbx,
    compact_v6_1.model, corrective_*.npz, mhr_model.pt) in the current folder, which its
    ``mhr.io.get_default_asset_folder`` expects beside the package; both that folder and the one
    it was unzipped in work as ``--assets``. Laid out with symlinks to the reference files."""
    official = tmp_path / "MHR" / "assets"
    official.mkdir(parents=True)
    for name in ("lod6.fbx", "compact_v6_1.model", "corrective_activation.npz"):
        (official / name).symlink_to(reference_dir / name)
    (official / "mhr_model.pt").write_bytes(b"PK\x03\x04 torchscript, never read")
    out = {}
    for n, assets in enumerate((official, official.parent)):
        out[n] = tmp_path / f"o{n}.npz"
        r = CliRunner().invoke(main, ["eval", "--assets", str(assets), "--lod", "6", "-o", str(out[n])])
        assert r.exit_code == 0, r.output
    assert out[0].read_bytes() == out[1].read_bytes()
    r = CliRunner().invoke(main, ["info", "--assets", str(official.parent), "--json"])
    assert r.exit_code == 0 and str(official) in r.output, r.output
    empty = tmp_path / "empty"
    (empty / "assets").mkdir(parents=True)
    r = CliRunner().invoke(main, ["info", "--assets", str(empty)])
    assert r.exit_code == 3 and "nor in its assets/ folder" in r.output, r.output
