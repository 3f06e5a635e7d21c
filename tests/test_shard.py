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
    for bad in ("0/3", "4/3", "3", "a/b", "1/0", "1/" + "9" * 5000, "\x00/2"):
        with pytest.raises(InvalidOutput, match="--shard must be I/N"):
            parse_shard(bad)
    assert parse_shard("100000/100000") == (100_000, 100_000)
    with pytest.raises(InvalidOutput, match="at most 100,000 shards"):
        parse_shard("1/100001")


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


# -- hostile shard reports: a schema with caps, the summary recomputed, jobs checked to be in their shard --

def synthetic_reports(folder: Path, count: int = 3, jobs: int = 9) -> list[Path]:
    """The reports of a ``count``-shard batch of ``jobs`` export-like jobs, as ``--shard I/N`` writes them."""
    keys = [f"take_{i:03d}.glb" for i in range(jobs)]
    batch_id = "ab" * 16
    paths = []
    for s in range(1, count + 1):
        entries = [{"index": i, "key": k, "status": "ok", "skipped": False, "seconds": 0.5, "warnings": [],
                    "fingerprint": {}, "outputs": [{"path": f"out/{k}", "bytes": 100 + i, "sha256": "0" * 64}]}
                   for i, k in enumerate(keys) if shard_of(k, count) == s]
        doc = {"format": "mhr-export-report/1", "generator": "mhr test", "ok": True,
               "batch": {"command": "export", "id": batch_id, "jobs": jobs, "shard": [s, count], "engine": "serial"},
               "jobs": entries, "summary": {"jobs": len(entries), "succeeded": len(entries), "failed": 0,
                                            "skipped": 0, "files": len(entries), "bytes": 0, "seconds": 1.25}}
        p = folder / f"s{s}.json"
        p.write_text(json.dumps(doc))
        paths.append(p)
    return paths


def _merge_cli(paths: list[Path], out: Path):  # noqa: ANN202
    return _cli("report", "merge", *paths, "-o", out)


def test_synthetic_shards_merge(tmp_path: Path) -> None:
    paths = synthetic_reports(tmp_path)
    r = _merge_cli(paths, tmp_path / "all.json")
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "all.json").read_text())
    assert doc["ok"] and doc["batch"]["complete"] and [j["index"] for j in doc["jobs"]] == list(range(9))
    assert doc["summary"] == {"jobs": 9, "succeeded": 9, "failed": 0, "skipped": 0, "files": 9,
                              "bytes": sum(100 + i for i in range(9)), "seconds": 3.75}


def _edit(path: Path, change) -> Path:  # noqa: ANN001
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))
    return path


def test_malformed_shard_reports_are_one_line(tmp_path: Path) -> None:
    def drop_jobs_count(d: dict) -> None:
        del d["batch"]["jobs"]

    def set_shard(v: object):  # noqa: ANN202
        return lambda d: d["batch"].__setitem__("shard", v)

    def first_job(v: object):  # noqa: ANN202
        return lambda d: d["jobs"].__setitem__(0, v)

    def job_field(k: str, v: object):  # noqa: ANN202
        return lambda d: d["jobs"][0].__setitem__(k, v)

    cases = [
        (drop_jobs_count, "batch.jobs: missing (an integer expected)"),
        (lambda d: d.pop("batch"), "batch: missing"),
        (lambda d: d.pop("jobs"), "jobs: missing (a list of job entries expected)"),
        (lambda d: d.__setitem__("jobs", {"a": 1}), "jobs: a list of job entries expected"),
        (set_shard(2), "batch.shard: [I, N] or null expected, got 2"),
        (set_shard([1, 2, 3]), "batch.shard: [I, N] of two integers expected"),
        (set_shard({"i": 1}), "batch.shard: [I, N] or null expected"),
        (set_shard([None, None]), "batch.shard: [I, N] of two integers expected"),
        (set_shard([0, 3]), "batch.shard: 0/3 is not a shard I/N"),
        (set_shard([1, 10 ** 9]), "batch.shard: 1/1000000000 is not a shard I/N with 1 <= I <= N <= 100,000"),
        (set_shard([True, 3]), "batch.shard: [I, N] of two integers expected"),
        (first_job("x"), "jobs[0]: a job entry (object) expected, got 'x'"),
        (first_job(None), "jobs[0]: a job entry (object) expected"),
        (job_field("key", ["a"]), "jobs[0].key: text expected"),
        (job_field("key", "a\x00b"), "jobs[0].key: text over 4096 characters or with a NUL byte"),
        (job_field("index", 10 ** 15), "jobs[0].index: 1000000000000000 is not in [0, 8]"),
        (job_field("index", "1"), "jobs[0].index: an integer expected"),
        (job_field("status", "great"), "jobs[0].status: 'ok' or 'failed' expected"),
        (job_field("outputs", [{"path": "a"}]), "jobs[0].outputs[0].bytes: missing"),
        (job_field("outputs", "a.glb"), "jobs[0].outputs: a list of outputs expected"),
        (job_field("skipped", "no"), "jobs[0].skipped: true or false expected"),
        (lambda d: d["batch"].__setitem__("jobs", -1), "batch.jobs: -1 is not in [0, 100,000,000]"),
        (lambda d: d["batch"].__setitem__("id", "x"), "batch.id: 32 hexadecimal digits expected"),
        (lambda d: d.__setitem__("summary", {"seconds": "fast"}), "summary.seconds: a number expected"),
    ]
    for change, message in cases:
        paths = synthetic_reports(tmp_path)
        _edit(paths[0], change)
        r = _merge_cli(paths, tmp_path / "all.json")
        errors = [x for x in r.output.splitlines() if x.startswith("error:")]
        assert r.exit_code == 4 and len(errors) == 1, (message, r.output)
        assert errors[0] == f"error: {paths[0]}: {message}" or errors[0].startswith(f"error: {paths[0]}: {message}"), \
            (message, errors[0])
        assert not (tmp_path / "all.json").exists() and "Traceback" not in r.output
    # text-level: huge integers, deep nesting, not JSON, too big
    for data, message in [(b'{"batch": {"jobs": ' + b"9" * 5000 + b"}}", "an integer of 5000 digits"),
                          (b"[" * 10_000 + b"]" * 10_000, "nested more than 64 levels deep"),
                          (b"\xff\xfe", "not UTF-8 at byte 0"), (b"[1, 2]", "not an mhr batch report")]:
        paths = synthetic_reports(tmp_path)
        paths[1].write_bytes(data)
        r = _merge_cli(paths, tmp_path / "all.json")
        assert r.exit_code == 4 and f"error: {paths[1]}: " in r.output and message in r.output, r.output


def test_report_size_cap(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    import mhr_cli.distributed.report as rep

    paths = synthetic_reports(tmp_path)
    monkeypatch.setattr(rep, "MAX_REPORT_BYTES", 1 << 20)
    with open(paths[2], "ab") as f:
        f.write(b" " * (2 << 20))
    r = _merge_cli(paths, tmp_path / "all.json")
    assert r.exit_code == 4 and f"error: {paths[2]}: the report is " in r.output, r.output
    assert "bytes, over the 1 MiB limit" in r.output, r.output
    monkeypatch.setattr(rep, "MAX_MERGE_BYTES", 2 << 20)
    r = _merge_cli(paths, tmp_path / "all.json")
    assert r.exit_code == 4 and "error: report merge: the reports hold" in r.output, r.output
    assert "over the 2 MiB limit of one merge" in r.output and not (tmp_path / "all.json").exists()


def test_a_summary_that_lies_is_recomputed(tmp_path: Path) -> None:
    paths = synthetic_reports(tmp_path)

    def fail_a_job(d: dict) -> None:      # the job failed, the shard's summary and ok say otherwise
        d["jobs"][0]["status"] = "failed"
        d["jobs"][0]["error"] = "boom"
        d["summary"]["bytes"] = 10 ** 12

    _edit(paths[1], fail_a_job)
    r = _merge_cli(paths, tmp_path / "all.json")
    assert r.exit_code == 1 and "error: 1 of 9 jobs failed in the merged batch" in r.output, r.output
    doc = json.loads((tmp_path / "all.json").read_text())
    assert doc["ok"] is False and doc["summary"]["failed"] == 1 and doc["summary"]["succeeded"] == 8
    assert doc["summary"]["bytes"] == sum(100 + i for i in range(9))


def test_jobs_in_the_wrong_shard_and_huge_shard_counts(tmp_path: Path) -> None:
    paths = synthetic_reports(tmp_path)
    a, b = json.loads(paths[0].read_text()), json.loads(paths[1].read_text())
    moved = b["jobs"].pop(0)
    a["jobs"].append(moved)
    paths[0].write_text(json.dumps(a))
    paths[1].write_text(json.dumps(b))
    r = _merge_cli(paths, tmp_path / "all.json")
    assert r.exit_code == 4, r.output
    assert f"error: {paths[0]}: jobs[{len(a['jobs']) - 1}].key: '{moved['key']}' belongs to shard 2/3, not 1/3" \
        in r.output
    # a shard count of 1e5 (the cap) with three reports: incomplete, found without allocating per shard
    paths = synthetic_reports(tmp_path, count=1, jobs=3)
    _edit(paths[0], lambda d: d["batch"].__setitem__("shard", [shard_of("take_000.glb", 100_000), 100_000]))
    _edit(paths[0], lambda d: d.__setitem__("jobs", d["jobs"][:1]))
    r = _merge_cli(paths, tmp_path / "part.json")
    assert r.exit_code == 4 and "of 100000 and 1 of the batch's 3 jobs" in r.output, r.output
    r = _merge_cli(paths, paths[0])                      # the merged report over a shard's own
    assert r.exit_code == 5 and "would overwrite the input" in r.output, r.output
    # more reports than shards
    paths = synthetic_reports(tmp_path, count=1, jobs=3)
    copy = tmp_path / "copy.json"
    copy.write_text(paths[0].read_text())
    r = _merge_cli([paths[0], copy], tmp_path / "all.json")
    assert r.exit_code == 4 and "one of 1 shards, but 2 reports given" in r.output, r.output


def test_chunk_jobs_follow_their_stitch_into_its_shard(tmp_path: Path) -> None:
    """A long fit's chunks are in the shard of their stitched file; reports say so with ``after``."""
    keys = [f"seq#chunk{c}" for c in range(4)]
    n = 3
    home = shard_of("seq", n)
    paths = synthetic_reports(tmp_path, count=n, jobs=0)
    for p in paths:
        def add(d: dict, mine: bool = p.name == f"s{home}.json") -> None:
            d["batch"]["jobs"] = 5
            if mine:
                d["jobs"] = [{"index": i, "key": k, "status": "ok", "outputs": []} for i, k in enumerate(keys)]
                d["jobs"].append({"index": 4, "key": "seq", "status": "ok", "after": keys,
                                  "outputs": [{"path": "seq.npz", "bytes": 5}]})
        _edit(p, add)
    r = _merge_cli(paths, tmp_path / "all.json")
    assert r.exit_code == 0, r.output
    mine = paths[home - 1]
    _edit(mine, lambda d: d["jobs"][4].pop("after"))
    r = _merge_cli(paths, tmp_path / "all.json")
    assert any(shard_of(k, n) != home for k in keys)     # without ``after`` some chunk is out of place
    assert r.exit_code == 4 and "belongs to shard" in r.output, r.output
