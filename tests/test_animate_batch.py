"""``mhr animate`` over many clips on the batch engine: one job per clip, the same bytes serially, in
local processes and on a real Dask LocalCluster; shards that make the whole; ``--resume`` that
skips exactly the finished clips (input SHA-256 of every frame file, options, version); a corrupt
clip reported while the others succeed; input detection with one clear error for ambiguity."""
from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mhr_cli.cli import main
from mhr_cli.distributed.job import fingerprint, shard_of
from mhr_cli.errors import InvalidParameters
from mhr_cli.files import write_result
from mhr_cli.motion.clips import find_clips
from tests.motion_synthetic import noisy_estimates, procedural_walk, write_frames
from tests.distributed_helpers import hidden, outputs_of

# synthetic walks (one with a gap that --max-gap 2 turns into two segments) and clips made of the
# real SAM 3D Body outputs (each a short clip of its frame with a little motion)
SYNTHETIC = {"alpha": (36, 0, 0), "bravo": (30, 1, 0), "gapped": (40, 2, 5)}   # frames, seed, gap
REAL = {"real00": "img_subj00", "real01": "img_subj01"}
ARGS = ("--lod", "6", "--max-gap", "2")


def _cli(*args: object):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def _real_clip(folder: Path, arrays: dict[str, np.ndarray], frames: int, seed: int) -> None:
    """``frames`` per-frame files with every key of a real SAM 3D Body output; the pose drifts a little."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    drift = np.cumsum(rng.normal(0, 0.01, (frames, arrays["mhr_model_params"].shape[-1])), axis=0)
    for f in range(frames):
        a = dict(arrays)
        a["mhr_model_params"] = (arrays["mhr_model_params"] + drift[f]).astype(np.float32)
        a["pred_cam_t"] = (arrays["pred_cam_t"] + np.array([0.004 * f, 0.0, 0.0])).astype(np.float32)
        write_result(folder / f"frame_{f:04d}.npz", a)


@pytest.fixture(scope="module")
def clips(tmp_path_factory, sam3d_outputs) -> Path:  # noqa: ANN001
    """A folder of 5 clip folders: 3 synthetic walks on the default LOD6, 2 from real SAM 3D Body outputs."""
    from mhr_cli.assets import load_model

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = load_model(None, 6)
    root = tmp_path_factory.mktemp("clips") / "clips"
    for name, (frames, seed, gap) in SYNTHETIC.items():
        truth = procedural_walk(model, frames, seed=seed)
        est = noisy_estimates(model, truth, seed=seed + 1, spikes=1, flips=1 if gap else 0, gap=gap)
        (root / name).mkdir(parents=True)
        write_frames(root / name, est)
    for i, (name, source) in enumerate(REAL.items()):
        _real_clip(root / name, sam3d_outputs[source], 12, seed=10 + i)
    return root


@pytest.fixture(scope="module")
def sequential(clips: Path, tmp_path_factory) -> dict[str, bytes]:  # noqa: ANN001
    """The batch run serially: the reference bytes."""
    out = tmp_path_factory.mktemp("sequential")
    done = _cli("animate", clips, "-o", out, *ARGS, "--report", out.parent / "seq.json")
    assert done.exit_code == 0, done.output
    files = outputs_of(out)
    assert sorted(files) == ["alpha.npz", "bravo.npz", "gapped_seg0.npz", "gapped_seg1.npz", "real00.npz",
                             "real01.npz"]
    report = json.loads((out.parent / "seq.json").read_text())
    assert report["format"] == "mhr-animate-report/1" and report["ok"] and report["summary"]["jobs"] == 5
    entry = next(e for e in report["jobs"] if e["key"] == "gapped.npz")
    assert entry["segments"] == 2 and entry["animate"]["segments"] == 2 and len(entry["outputs"]) == 2
    assert list(entry["fingerprint"]["inputs"])[0] == "gapped (35 files)"   # one digest for every frame file
    return files


def test_two_local_workers_give_the_sequential_bytes(clips: Path, sequential: dict, tmp_path: Path) -> None:
    done = _cli("animate", clips, "-o", tmp_path, *ARGS, "--jobs", "2")
    assert done.exit_code == 0, done.output
    assert "5 jobs: 5 ok, 0 failed; 6 files" in done.output
    assert outputs_of(tmp_path) == sequential
    assert hidden(tmp_path) == []


def test_a_dask_local_cluster_gives_the_sequential_bytes(clips: Path, sequential: dict, tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the Dask engine needs mhr-cli[distributed]")
    out = tmp_path / "out"
    out.mkdir()
    done = _cli("animate", clips, "-o", out, *ARGS, "--scheduler", "local:2", "--report", tmp_path / "r.json")
    assert done.exit_code == 0, done.output
    assert outputs_of(out) == sequential
    assert hidden(out) == []
    assert json.loads((tmp_path / "r.json").read_text())["batch"]["engine"] == "dask (local:2)"


def test_two_shards_are_the_whole_batch(clips: Path, sequential: dict, tmp_path: Path) -> None:
    keys = [f"{name}.npz" for name in (*SYNTHETIC, *REAL)]
    assert {shard_of(k, 2) for k in keys} == {1, 2}          # both shards have work
    out = tmp_path / "out"
    out.mkdir()
    for i in (1, 2):
        done = _cli("animate", clips, "-o", out, *ARGS, "--shard", f"{i}/2", "--report", tmp_path / f"s{i}.json")
        assert done.exit_code == 0, done.output
    assert outputs_of(out) == sequential
    done = _cli("report", "merge", tmp_path / "s1.json", tmp_path / "s2.json", "-o", tmp_path / "all.json")
    assert done.exit_code == 0, done.output
    merged = json.loads((tmp_path / "all.json").read_text())
    assert merged["batch"]["complete"] and merged["summary"]["jobs"] == 5 and merged["summary"]["files"] == 6


def test_resume_skips_finished_clips_and_redoes_exactly_the_changed_ones(clips: Path, sequential: dict,
                                                                         tmp_path: Path) -> None:
    src = tmp_path / "clips"
    shutil.copytree(clips, src)
    out = tmp_path / "out"
    out.mkdir()
    report = tmp_path / "r.json"
    run = ("animate", src, "-o", out, *ARGS, "--report", report)
    assert _cli(*run).exit_code == 0
    again = _cli(*run, "--resume")
    assert again.exit_code == 0 and "5 finished earlier (--resume)" in again.output
    assert json.loads(report.read_text())["summary"]["skipped"] == 5
    # a deleted output (one segment of the split clip): that clip only
    (out / "gapped_seg1.npz").unlink()
    again = _cli(*run, "--resume")
    assert again.exit_code == 0 and "4 finished earlier (--resume)" in again.output
    doc = json.loads(report.read_text())
    assert [e["key"] for e in doc["jobs"] if not e["skipped"]] == ["gapped.npz"]
    assert outputs_of(out) == sequential
    # one changed frame file: that clip only (its SHA-256 covers every frame file)
    frame = src / "bravo" / "frame_0003.npz"
    with np.load(frame) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["pred_cam_t"] = arrays["pred_cam_t"] + np.float32(0.001)
    write_result(frame, arrays)
    again = _cli(*run, "--resume")
    assert again.exit_code == 0 and "4 finished earlier (--resume)" in again.output
    doc = json.loads(report.read_text())
    assert [e["key"] for e in doc["jobs"] if not e["skipped"]] == ["bravo.npz"]


def test_the_fingerprint_holds_every_frame_file_and_the_options(clips: Path, tmp_path: Path) -> None:
    from mhr_cli.motion.jobs import AnimateSpec, plan_animate
    from mhr_cli.motion import AnimateOptions

    found = find_clips([clips])
    outs = [tmp_path / f"{c.name}.npz" for c in found.clips]
    spec = AnimateSpec(clips, tmp_path, None, 6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        jobs = plan_animate(list(found.clips), outs, spec)
        other = plan_animate(list(found.clips), outs, replace(spec, options=AnimateOptions(plant=False)))
    assert [j.kind for j in jobs] == ["animate"] * 5 and [j.key for j in jobs] == [o.name for o in outs]
    a, b = fingerprint(jobs[0]), fingerprint(other[0])
    assert a["inputs"] == b["inputs"] and a["options"] != b["options"]
    assert len(a["inputs"]) == 4     # the clip's frames as one digest; lod6.fbx, the .model, the correctives


def test_a_corrupt_clip_fails_alone(clips: Path, sequential: dict, tmp_path: Path) -> None:
    src = tmp_path / "clips"
    shutil.copytree(clips, src)
    (src / "bravo" / "frame_0004.npz").write_bytes(b"not a zip")
    out = tmp_path / "out"
    out.mkdir()
    done = _cli("animate", src, "-o", out, *ARGS, "--jobs", "2", "--report", tmp_path / "r.json")
    assert done.exit_code == 4, done.output
    assert "frame_0004.npz: not a readable .npz" in done.output and "1 of 5 jobs failed" in done.output
    assert outputs_of(out) == {k: v for k, v in sequential.items() if not k.startswith("bravo")}
    assert hidden(out) == []
    doc = json.loads((tmp_path / "r.json").read_text())
    assert not doc["ok"] and doc["summary"]["failed"] == 1 and doc["summary"]["succeeded"] == 4
    bad = next(e for e in doc["jobs"] if e["status"] == "failed")
    assert bad["key"] == "bravo.npz" and bad["exit_code"] == 4 and "frame_0004.npz" in bad["error"]


def test_several_frames_arguments_and_formats(clips: Path, sequential: dict, tmp_path: Path) -> None:
    done = _cli("animate", clips / "real00", clips / "real01", "-o", tmp_path, *ARGS)
    assert done.exit_code == 0, done.output
    assert outputs_of(tmp_path) == {k: sequential[k] for k in ("real00.npz", "real01.npz")}
    glb = tmp_path / "glb"
    glb.mkdir()
    done = _cli("animate", clips / "real00", clips / "real01", "-o", glb, *ARGS, "--format", "glb")
    assert done.exit_code == 0, done.output
    assert sorted(outputs_of(glb)) == ["real00.glb", "real01.glb"]


def test_one_clip_with_batch_options_is_a_batch_of_one(clips: Path, sequential: dict, tmp_path: Path) -> None:
    run = ("animate", clips / "real00", "-o", tmp_path / "one.npz", *ARGS, "--report", tmp_path / "r.json")
    done = _cli(*run, "--jobs", "2")
    assert done.exit_code == 0 and "1 jobs: 1 ok" in done.output, done.output
    assert (tmp_path / "one.npz").read_bytes() == sequential["real00.npz"]
    assert "1 finished earlier (--resume)" in _cli(*run, "--resume").output


# -- input detection ----------------------------------------------------------------------------

def _frames(folder: Path, n: int = 2) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        (folder / f"frame_{i:04d}.npz").write_bytes(b"")
    return folder


def test_input_detection(tmp_path: Path) -> None:
    one = _frames(tmp_path / "one")
    (one / "previews").mkdir()                                   # a clip's folder may hold other folders
    (one / "previews" / "x.png").write_bytes(b"")
    s = find_clips([one])
    assert not s.batch and [c.name for c in s.clips] == ["one"] and len(s.clips[0].files) == 2
    videos = tmp_path / "videos"
    _frames(videos / "b")
    _frames(videos / "a", 3)
    (videos / "empty").mkdir()
    _frames(videos / ".hidden")
    s = find_clips([videos])
    assert s.batch and [(c.name, len(c.files)) for c in s.clips] == [("a", 3), ("b", 2)]
    _frames(videos / "out")
    assert [c.name for c in find_clips([videos], output=videos / "out").clips] == ["a", "b"]
    (tmp_path / "stacked.npz").write_bytes(b"")
    s = find_clips([one, tmp_path / "stacked.npz"])
    assert s.batch and [c.name for c in s.clips] == ["one", "stacked"]
    stacked = tmp_path / "stacked_clips"
    stacked.mkdir()
    for name in ("walk", "run"):
        (stacked / f"{name}.npz").write_bytes(b"")
    assert not find_clips([stacked]).batch                       # without --clips: one clip of 2 frames
    s = find_clips([stacked], clips_flag=True)
    assert s.batch and [c.name for c in s.clips] == ["run", "walk"]
    _frames(stacked / "jump")
    with pytest.raises(InvalidParameters, match=r"holds both \.npz files and clip folders \(jump\); give --clips"):
        find_clips([stacked])
    assert [c.name for c in find_clips([stacked], clips_flag=True).clips] == ["jump", "run", "walk"]
    with pytest.raises(InvalidParameters, match="clip name 'one' is also"):
        find_clips([one, _frames(tmp_path / "x" / "one")])
    with pytest.raises(InvalidParameters, match="the same clip is given twice"):
        find_clips([one, one])
    with pytest.raises(InvalidParameters, match="'one_seg1' is the name of a segment of clip 'one'"):
        find_clips([one, _frames(tmp_path / "y" / "one_seg1")])
    with pytest.raises(InvalidParameters, match="--clips takes folders"):
        find_clips([tmp_path / "stacked.npz"], clips_flag=True)
    with pytest.raises(InvalidParameters, match="no .npz files .* and no clip folders"):
        find_clips([videos / "empty"])


def test_batch_errors_are_one_line_before_any_work(clips: Path, tmp_path: Path) -> None:
    mixed = tmp_path / "mixed"
    shutil.copytree(clips / "real00", mixed / "real00")
    shutil.copy(clips / "alpha" / "frame_0000.npz", mixed)
    done = _cli("animate", mixed, "-o", tmp_path, *ARGS)
    assert done.exit_code == 4 and done.output.count("\n") == 1 and "give --clips" in done.output
    done = _cli("animate", clips, "-o", tmp_path / "missing", *ARGS)
    assert done.exit_code == 5 and done.output.startswith("error:") and "output folder does not exist" in done.output
    done = _cli("animate", clips, "-o", tmp_path, *ARGS, "--format", "obj")
    assert done.exit_code == 5 and "holds posed meshes, not an animation" in done.output
    done = _cli("animate", clips / "alpha", "-o", tmp_path, *ARGS)
    assert done.exit_code == 5 and "-o is a folder, but" in done.output
    done = _cli("animate", clips, "-o", tmp_path, *ARGS, "--person", "0", "--track", "0")
    assert done.exit_code == 4 and "either --person or --track" in done.output
    assert outputs_of(tmp_path) == {k: v for k, v in outputs_of(tmp_path).items() if k.startswith("mixed/")}


def test_one_clip_ticks_its_steps_as_it_goes(clips: Path, tmp_path: Path) -> None:
    """The job of one clip ticks its :data:`STEPS` in many small increments (reading, each stage of each
    segment, writing), never past the total: a long clip's progress has a measured rate, not one step."""
    from mhr_cli.motion.jobs import READ_STEPS, STEPS, AnimateSpec, animate_job
    from mhr_cli.motion.pipeline import AnimateOptions

    ticks: list[int] = []
    spec = AnimateSpec(clips / "gapped", tmp_path / "g.npz", None, 6, options=AnimateOptions(max_gap=2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = animate_job(spec, ticks.append)
    assert result.status == "ok", result.error
    assert sum(ticks) == STEPS and all(t > 0 for t in ticks), ticks
    assert ticks[0] == READ_STEPS and len(ticks) >= 8, ticks   # read, body, 2 segments × 5 stages, write
    assert len(list(tmp_path.glob("g_seg*.npz"))) == 2


def test_one_clip_without_a_terminal_prints_steps_and_the_time_left(clips: Path, tmp_path: Path,
                                                                   monkeypatch) -> None:  # noqa: ANN001
    """A single clip's progress lines in a log count the job's steps and, once a step is done, give the
    time left (not "time left unknown" for the whole run)."""
    from mhr_cli.cli import shared
    from mhr_cli.motion.jobs import STEPS

    monkeypatch.setenv(shared.PROGRESS_VARIABLE, "0.01")
    r = _cli("animate", clips / "alpha", "-o", tmp_path / "a.glb", *ARGS)
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("animate: ")]
    done = [int(ln.split(" ")[1].split("/")[0]) for ln in lines]
    assert lines and all(f"/{STEPS} step(s), " in ln for ln in lines), r.stderr
    assert done == sorted(done) and all(0 <= k <= STEPS for k in done), lines
    assert all("left" in ln and "unknown" not in ln for ln, k in zip(lines, done) if 0 < k < STEPS), lines
