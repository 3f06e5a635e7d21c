"""The examples of README.md and docs/*.md as data: code blocks, their tags, setup lines, fixtures.

A block may be tagged by an HTML comment on the line before it:

* ``<!-- doc-test: slow -->``: run only by the ``slow`` doc test (it must not need what earlier
  blocks of its document write);
* ``<!-- doc-test: file NAME -->``: not run; written to NAME in the document's folder before any
  block runs (a manifest shown in the text, used by a command of the same document);
* ``<!-- doc-test: no-run REASON -->``: not run (e.g. needs a cluster); Python is still compiled.

Setup lines (``pip install``, ``.ci/run``, ``npm ci``, ``git clone``, ``python -m pytest``) are
checked (the files and extras they name exist), not run. Every other ``sh``/``bash``/``console``
and ``python`` block runs, in order, in one temporary folder per document, holding the files the
documents use (:func:`make_fixtures`, in the documented formats).
"""
from __future__ import annotations

import json
import re
import shlex
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
SHELL = ("sh", "bash", "console")
RUN = SHELL + ("python",)

_BLOCK = re.compile(r"(?:<!--\s*doc-test:\s*(?P<tag>[^>]*?)\s*-->\n)?```(?P<lang>[\w-]*)\n(?P<code>.*?)```", re.S)


@dataclass(frozen=True)
class Block:
    doc: Path
    line: int
    lang: str
    code: str
    tag: str  # "", "slow", "file NAME", "no-run REASON"

    @property
    def name(self) -> str:
        return f"{self.doc.name}:{self.line}"

    @property
    def runs(self) -> bool:
        return self.lang in RUN and not self.tag.startswith(("file", "no-run"))


def blocks(doc: Path) -> list[Block]:
    """Every fenced block of ``doc`` with its tag."""
    text = doc.read_text(encoding="utf-8")
    out = []
    for m in _BLOCK.finditer(text):
        out.append(Block(doc, text.count("\n", 0, m.start("lang")) + 1, m.group("lang"), m.group("code"),
                         (m.group("tag") or "").strip()))
    return out


# -- setup lines --------------------------------------------------------------------------------

_SETUP = re.compile(r"^\s*(pip install|python -m pip install|\.ci/run|npm ci|git clone|python -m pytest)\b")


def split_setup(code: str) -> tuple[str, list[str]]:
    """``code`` with its setup commands replaced by ``true``, and those commands."""
    setup: list[str] = []
    lines = []
    for line in code.splitlines():
        body, _, comment = line.partition(" #")
        parts = [p.strip() for p in body.split("&&")]
        kept = []
        for p in parts:
            if _SETUP.match(p):
                setup.append(p)
                kept.append("true")
            elif p:
                kept.append(p)
        lines.append(" && ".join(kept))
    return "\n".join(lines) + "\n", setup


def check_setup(command: str) -> None:
    """What a setup command names exists: the project, its extras, the CI script, test files."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    words = command.split()
    if command.startswith(("pip install", "python -m pip install")):
        for w in words[2:]:
            w = w.strip("'\"")
            if w in (".", "-e", "-q", "-U", "--upgrade"):
                continue
            m = re.fullmatch(r"(\.|mhr)\[([\w,-]+)\]", w)
            assert m, f"unexpected pip argument {w!r} in {command!r}"
            for extra in m.group(2).split(","):
                assert extra in project["optional-dependencies"], f"{command}: no extra '{extra}' in pyproject.toml"
        assert (ROOT / "pyproject.toml").is_file()
    elif command.startswith(".ci/run"):
        script = ROOT / ".ci" / "run"
        assert script.is_file() and script.stat().st_mode & 0o111, ".ci/run is missing or not executable"
    elif command.startswith("npm ci"):
        assert (ROOT / "tests" / "tools" / "package-lock.json").is_file()
    elif command.startswith("python -m pytest"):
        for w in words[3:]:
            if w.startswith("tests"):
                assert (ROOT / w.split("::")[0]).exists(), f"{command}: {w} does not exist"
        args = shlex.split(command.split("#")[0])
        if "-m" in args[3:]:   # a marker expression: every name in it is a registered marker
            expression = args[args.index("-m", 3) + 1]
            text = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
            for marker in re.findall(r"\w+", expression):
                if marker not in ("and", "or", "not"):
                    assert f'"{marker}:' in text, f"{command}: marker '{marker}' is not registered"
    else:  # git clone: nothing to check offline
        pass


# -- fixtures: the files the examples name, in the documented formats -----------------------------

def _pose_frames(names: list[str], frames: int) -> np.ndarray:
    """A small smooth motion: elbows and knees bending, a slow turn."""
    pose = np.zeros((frames, len(names)))
    t = np.linspace(0, 1, frames)
    for name, amp in (("l_elbow_bend", 1.0), ("r_elbow_bend", 0.8), ("l_knee_bend", 0.6), ("root_ry", 0.5)):
        if name in names:
            pose[:, names.index(name)] = amp * np.sin(np.pi * t)
    return pose


def make_fixtures(folder: Path, reference: Path | None, text: str | None = None) -> None:
    """Write the input files the documented examples name into ``folder`` (those ``text``
    mentions, or all).

    ``reference``: the real MHR reference folder (its SAM 3D Body outputs are copied), or None
    (a synthetic SAM 3D Body-style output is written instead).
    """
    def needs(*names: str) -> bool:
        return text is None or any(n in text for n in names)

    import warnings

    from mhr_cli.assets import load_model
    from tests import smpl_synth

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m1 = load_model(None, 1)
        m6 = load_model(None, 6)
    names = list(m1.parameter_names)
    sam = reference / "sam3d_body_outputs" / "img_subj00.npz" if reference else None
    for name in ("sam3d_output.npz", "subject.npz"):
        if sam is not None and sam.is_file():
            shutil.copyfile(sam, folder / name)
        else:
            rng = np.random.default_rng(0)
            np.savez(folder / name, mhr_model_params=_pose_frames(names, 3)[1] + rng.normal(0, 0.01, len(names)),
                     shape_params=rng.normal(0, 0.3, 45), expr_params=rng.normal(0, 0.1, 72))
    np.savez(folder / "walk.npz", pose=_pose_frames(names, 10), fps=np.array(30.0))
    np.savez(folder / "frames.npz", pose=_pose_frames(names, 3))
    (folder / "pose.json").write_text(json.dumps({"pose": {"l_elbow_bend": 1.2, "r_knee_bend": 0.4}}))
    # "a list of such objects, one per frame"
    (folder / "walk.json").write_text(json.dumps(
        [{"pose": {"l_elbow_bend": 0.3 * k, "r_elbow_bend": 0.2 * k}} for k in range(4)]))
    # a manifest and the parameter files it names (docs/export.md's example)
    takes = folder / "takes"
    takes.mkdir()
    np.savez(takes / "walk.npz", pose=_pose_frames(names, 4), fps=np.array(30.0))
    (takes / "pose.json").write_text(json.dumps({"pose": {"l_elbow_bend": 1.2}, "identity": [0.5] + [0.0] * 44}))
    (takes / "other.json").write_text(json.dumps({"pose": {"r_elbow_bend": 0.7}}))
    export_doc = (ROOT / "docs" / "export.md").read_text(encoding="utf-8")
    manifest = re.search(r"```yaml\n(defaults:.*?)```", export_doc, re.S)
    if manifest:
        (folder / "jobs.yaml").write_text(manifest.group(1))
    poses = folder / "poses"
    poses.mkdir()
    (poses / "a.json").write_text(json.dumps({"pose": {"l_elbow_bend": 0.9}}))
    np.savez(poses / "b.npz", pose=_pose_frames(names, 2))
    if needs("--camera"):
        _moving_camera(m1, folder)
    if not needs("scans.npz", "seq.npy", "SMPL", "smpl", "mhr_rest"):
        return
    # targets in MHR topology for mhr fit: LOD1 meshes, a LOD6 sequence, a vertex mask
    v1 = m1.evaluate(np.zeros((1, 45)), _pose_frames(names, 4)[1:3], np.zeros((1, 72))).vertices
    np.savez(folder / "scans.npz", vertices=v1)
    v6 = m6.evaluate(np.zeros((1, 45)), _pose_frames(names, 5), np.zeros((1, 72))).vertices
    np.save(folder / "seq.npy", v6)
    mask = np.ones(m1.mesh.num_vertices)
    mask[m1.mesh.vertices[:, 1] > np.percentile(m1.mesh.vertices[:, 1], 90)] = 0.0  # no head
    np.savez(folder / "head_hand_mask.npz", body_mask=mask)
    if not needs("SMPL", "smplx", "mhr_rest"):
        return
    # SMPL-family files (synthetic, the licensed ones are never available): an SMPL-X model on the
    # default LOD1 surface, an SMPL .pkl, AMASS and per-part motions, and the rest meshes and
    # mappings the examples build
    rest = m1.mesh.vertices
    # on the LOD6 surface (595 vertices): fits and conversions stay quick
    smplx = smpl_synth.smplx_arrays_from_mhr(m1, m6.mesh.vertices, m6.faces)
    smpl_synth.write_npz(folder / "SMPLX_NEUTRAL.npz", smplx)
    smpl = smpl_synth.synthetic_arrays("smpl", template=smplx["v_template"], faces=smplx["f"])
    smpl_synth.write_chumpy_pkl(folder / "SMPL_MALE.pkl", smpl)
    rng = np.random.default_rng(3)
    np.savez(folder / "walk_poses.npz", poses=rng.normal(0, 0.05, (3, 165)), betas=np.zeros(16),
             trans=np.zeros((3, 3)), gender=np.array("neutral"), mocap_framerate=np.array(30.0))
    import pickle

    (folder / "fit.pkl").write_bytes(pickle.dumps({"global_orient": np.zeros((1, 3)), "body_pose": rng.normal(
        0, 0.05, (1, 69)), "betas": np.zeros((1, 10)), "transl": np.zeros((1, 3))}))
    _write_obj(folder / "smplx_rest.obj", smplx["v_template"] * 100, smplx["f"])
    np.savez(folder / "mhr_rest.npz", vertices=rest[None].astype(np.float32), faces=m1.faces)
    from mhr_cli.formats.mapping import build_mapping, save_mapping

    sv = smplx["v_template"] * 100
    save_mapping(build_mapping(sv, smplx["f"], rest)[0], folder / "smplx2mhr.npz")
    save_mapping(build_mapping(rest, m1.faces, sv)[0], folder / "mhr2smplx.npz")
    save_mapping(build_mapping(smpl["v_template"] * 100, smpl["f"], m6.mesh.vertices)[0], folder / "smpl2mhr.npz")


def _moving_camera(model, folder: Path) -> None:  # noqa: ANN001
    """A person standing still seen by a camera that slides 2 m sideways and pans 30° (tests/motion_synth.py's
    ``moving`` clip) as per-frame files in ``moving/``, and the camera's poses in the three documented
    formats: ``trajectory.txt`` (TUM, metres), ``slam_trajectory.txt`` (TUM, 1.7 units a metre, as monocular
    SLAM may give), ``sparse/images.txt`` (COLMAP, world-to-camera, frames by the number in the image name)
    and ``cameras.npz`` (``poses`` (F, 4, 4) camera-to-world)."""
    from mhr_cli.rotations import matrix_to_quaternion
    from tests import motion_synth as ms

    clip = ms.clip(model, "moving")
    (folder / "moving").mkdir()
    ms.write_frames(folder / "moving", clip.est)
    ms.write_tum(folder / "trajectory.txt", clip.R, clip.c, 30.0)
    ms.write_tum(folder / "slam_trajectory.txt", clip.R, clip.c, 30.0, scale=1.7)
    R_cv = ms.D @ clip.R @ ms.D                       # camera-to-world, OpenCV axes
    t_cv = clip.c @ ms.D / 100.0                      # metres
    M = np.tile(np.eye(4), (len(R_cv), 1, 1))
    M[:, :3, :3], M[:, :3, 3] = R_cv, t_cv
    np.savez(folder / "cameras.npz", poses=M)
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for k, (R, t) in enumerate(zip(R_cv, t_cv)):
        R_wc = R.T
        qx, qy, qz, qw = matrix_to_quaternion(R_wc)
        tx, ty, tz = -R_wc @ t
        lines += [f"{k + 1} {qw:.12f} {qx:.12f} {qy:.12f} {qz:.12f} {tx:.12f} {ty:.12f} {tz:.12f} 1 "
                  f"frame_{k:04d}.jpg", ""]
    (folder / "sparse").mkdir()
    (folder / "sparse" / "images.txt").write_text("\n".join(lines) + "\n")


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """An OBJ with UVs split at a seam, as exporters write them (vt indices differ from v indices)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vt {u:.4f} {v:.4f}" for u, v in np.stack([np.arange(len(vertices)) % 7 / 7.0,
                                                           np.arange(len(vertices)) % 5 / 5.0], 1)]
    lines.append("vt 0.5 0.5")  # an extra UV: the seam
    seam = len(vertices) + 1
    for k, (a, b, c) in enumerate(np.asarray(faces) + 1):
        ta = seam if k % 3 == 0 else a
        lines.append(f"f {a}/{ta} {b}/{b} {c}/{c}")
    path.write_text("\n".join(lines) + "\n")
