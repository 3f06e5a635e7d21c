"""``--shard I/N``: a stable 1/N of a batch by job key; the shards together are the whole batch;
``mhr report merge`` joins their reports and refuses what is not one batch."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
from click.testing import CliRunner

from mhr_cli.cli import main
from mhr_cli.distributed import Job, job_keys, merge_reports, parse_shard, select_shard, shard_of
from mhr_cli.errors import InvalidOutput, InvalidParameters
from tests.distributed_helpers import export_manifest, fine, hidden, outputs_of


def _cli(*args: object):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_shard_assignment_is_stable_and_complete() -> None:
    keys = [f"take_{i:04d}.glb" for i in range(3000)]
    for n in (1, 2, 3, 8):
        shards = [shard_of(k, n) for k in keys]
        assert set(shards) == set(range(1, n + 1))
        counts = [shards.count(i) for i in range(1, n + 1)]
        assert max(counts) - min(counts) < 0.15 * len(keys) / n          # about 1/N each
    # independent of the order of the batch and of anything but the key
    assert shard_of("a/b.glb", 3) == shard_of("a/b.glb", 3)
    jobs = [Job(k, i, k, fine, i) for i, k in enumerate(keys[:60])]
    picked = {j.key for j in select_shard(jobs, (2, 3))}
    assert picked == {j.key for j in select_shard(list(reversed(jobs)), (2, 3))}
    assert picked == {k for k in keys[:60] if shard_of(k, 3) == 2}


def test_keys_are_relative_to_the_output_root(tmp_path: Path) -> None:
    root, keys = job_keys([tmp_path / "out" / "a.glb", tmp_path / "out" / "sub" / "b.glb"])
    assert root == tmp_path / "out" and keys == ["a.glb", "sub/b.glb"]
    # another mount point, the same keys (and shards)
    assert job_keys([Path("/mnt/x/out/a.glb"), Path("/mnt/x/out/sub/b.glb")])[1] == keys


def test_dependencies_stay_in_their_shard() -> None:
    jobs = [Job(f"seq#chunk{c}", c, "", fine, c) for c in range(5)]
    jobs.append(Job("seq", 5, "", fine, 5, after=tuple(j.key for j in jobs)))
    homes = [i for i in (1, 2, 3) if select_shard(jobs, (i, 3))]
    assert len(homes) == 1 and len(select_shard(jobs, (homes[0], 3))) == 6 and homes[0] == shard_of("seq", 3)


def test_parse_shard() -> None:
    assert parse_shard("2/8") == (2, 8) and parse_shard(None) is None
    for bad in ("0/3", "4/3", "3", "a/b", "1/0"):
        with pytest.raises(InvalidOutput, match="--shard must be I/N"):
            parse_shard(bad)


def test_three_shards_are_the_whole_batch(tmp_path: Path, default_model) -> None:  # noqa: ANN001
    manifest = export_manifest(default_model, tmp_path, 12)
    whole = tmp_path / "whole"
    whole.mkdir()
    r = _cli("export", "--params", manifest, "-o", whole, "--report", tmp_path / "whole.json")
    assert r.exit_code == 0, r.output
    shards = tmp_path / "shards"
    shards.mkdir()
    reports, counts = [], []
    for i in (1, 2, 3):
        rep = tmp_path / f"shard{i}.json"
        r = _cli("export", "--params", manifest, "-o", shards, "--shard", f"{i}/3", "--report", rep)
        assert r.exit_code == 0, r.output
        doc = json.loads(rep.read_text())
        assert doc["batch"]["shard"] == [i, 3] and doc["batch"]["jobs"] == 12
        counts.append(doc["summary"]["jobs"])
        reports.append(rep)
    assert sum(counts) == 12 and min(counts) >= 1
    assert outputs_of(shards) == outputs_of(whole)       # the same files, the same bytes
    assert hidden(shards) == []
    r = _cli("report", "merge", *reports, "-o", tmp_path / "all.json")
    assert r.exit_code == 0, r.output
    merged = json.loads((tmp_path / "all.json").read_text())
    ref = json.loads((tmp_path / "whole.json").read_text())
    assert merged["batch"]["complete"] and merged["batch"]["shards"] == [1, 2, 3] and merged["ok"]
    assert merged["batch"]["id"] == ref["batch"]["id"]
    assert [j["key"] for j in merged["jobs"]] == [j["key"] for j in ref["jobs"]]
    assert [j["index"] for j in merged["jobs"]] == list(range(12))
    for field in ("jobs", "succeeded", "failed", "files", "bytes"):
        assert merged["summary"][field] == ref["summary"][field], field
    assert [o["sha256"] for j in merged["jobs"] for o in j["outputs"]] == \
        [o["sha256"] for j in ref["jobs"] for o in j["outputs"]]
    # what is not one whole batch is refused
    r = _cli("report", "merge", reports[0], reports[1], "-o", tmp_path / "part.json")
    assert r.exit_code == 4 and "shards [1, 2] of 3" in r.output and not (tmp_path / "part.json").exists()
    r = _cli("report", "merge", reports[0], reports[1], "--allow-partial", "-o", tmp_path / "part.json")
    assert r.exit_code == 0 and json.loads((tmp_path / "part.json").read_text())["batch"]["complete"] is False
    with pytest.raises(InvalidParameters, match="shard 1/3 is also"):
        merge_reports([reports[0], reports[0]])
    with pytest.raises(InvalidParameters, match="is one of 3 shards"):
        merge_reports([reports[0], tmp_path / "whole.json"])
    other = json.loads(reports[1].read_text())
    other["batch"]["id"] = "0" * 32
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(InvalidParameters, match="another batch"):
        merge_reports([reports[0], tmp_path / "other.json"])
    dup = json.loads(reports[1].read_text())
    dup["batch"]["shard"] = [3, 3]
    dup["jobs"].append(json.loads(reports[0].read_text())["jobs"][0])
    (tmp_path / "dup.json").write_text(json.dumps(dup))
    with pytest.raises(InvalidParameters, match=r"is also in .*shard1.json"):
        merge_reports([reports[0], tmp_path / "dup.json"])
