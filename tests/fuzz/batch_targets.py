"""Fuzzed batch inputs: ``--resume`` journals (and previous reports) and ``mhr report merge``'s shard reports.

The seeds are made here: a small batch world in a temporary folder (an output folder with real
files, their sizes and SHA-256, the batch section a run writes), a journal of that batch, and
the three shard reports of a 12-job batch. The generators make hostile variants of them:
byte and text mutations, and structure-aware ones that put hostile values (wrong types,
unhashable keys, deep nesting, 5000-digit integers, NUL bytes, paths out of the output folder,
other batches, huge shard counts, jobs moved between shards, lying summaries) at random
fields. A journal passes when it is read and every job's record is judged (finished or not)
without an uncaught exception; a shard report when the merge returns or raises the project's
one-line error.
"""
from __future__ import annotations

import atexit
import copy
import hashlib
import json
import random
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tests.fuzz.mutate import mutate_bytes, mutate_text

HOSTILE_VALUES: tuple[Any, ...] = (
    None, True, False, 0, -1, 1, 2 ** 63, -(2 ** 63), 10 ** 19, 1.5, -0.0, 1e308, "", ".", "..", "/", "/etc/passwd",
    "a\x00b", "\udcff", "x" * 5000, [], [1, 2], [[[]]], {}, {"a": 1}, {"path": "."}, ["ok"], "ok", "failed",
    "0" * 64, "f" * 63, [None, None], [1, 1000000000], [0, 3], [3, 1], {"i": 1, "n": 2},
)
# JSON text that Python's json would turn into something harmful: pasted in place of a value
HOSTILE_TEXT = ("9" * 5000, "-" + "9" * 4400, "1e999", "NaN", "Infinity", "[" * 5000 + "]" * 5000,
                '{"a":' * 3000 + "1" + "}" * 3000, '"\\ud800"', '"\\u0000"', "1" + "0" * 30, "[" * 70 + "]" * 70)


ROOT_MARK = b"@WORLD@"   # in a kept regression: the world's temporary folder


@dataclass
class World:
    """The batch a journal is read for: its section, output folder, job folders and fingerprints."""

    root: Path
    batch: dict[str, Any]
    folders: tuple[Path, ...]
    fingers: dict[str, dict[str, Any]]
    records: list[dict[str, Any]]
    shard_docs: list[dict[str, Any]]
    shard_files: list[Path]


_WORLD: list[World] = []


def world() -> World:
    """The one batch world of this process (made on first use, removed at exit)."""
    if _WORLD:
        return _WORLD[0]
    from mhr_cli.constants import GENERATOR
    from mhr_cli.distributed.job import shard_of

    root = Path(tempfile.mkdtemp(prefix="mhr-fuzz-batch-"))
    atexit.register(shutil.rmtree, root, True)
    out = root / "out"
    (out / "sub").mkdir(parents=True)
    (root / "outside").mkdir()
    keys = ["a.glb", "b.usda", "sub/c.ply"]
    fingers, records = {}, []
    for i, key in enumerate(keys):
        data = (f"output {i} " * (20 + i)).encode()
        (out / key).write_bytes(data)
        (root / "outside" / Path(key).name).write_bytes(data)
        fingers[key] = {"kind": "export", "inputs": {f"p{i}.json": hashlib.sha256(b"%d" % i).hexdigest()},
                        "options": {"lod": 6, "fps": 30.0, "units": [key]}, "generator": GENERATOR}
        records.append({"key": key, "fingerprint": fingers[key],
                        "result": {"index": i, "status": "ok", "seconds": 0.25, "warnings": [], "error": None,
                                   "exit_code": 0, "traceback": None, "details": {"frames": 1}, "notes": [],
                                   "skipped": False,
                                   "outputs": [{"path": str(out / key), "bytes": len(data),
                                                "sha256": hashlib.sha256(data).hexdigest(), "lods": [6]}]}})
    batch = {"command": "export", "id": "cd" * 16, "jobs": 3, "shard": None, "engine": "serial",
             "output": str(out.resolve())}
    # three shard reports of a 12-job batch
    skeys = [f"take_{i:02d}.glb" for i in range(12)]
    docs, files = [], []
    for s in (1, 2, 3):
        entries = [{"index": i, "key": k, "status": "ok", "skipped": False, "seconds": 0.5, "warnings": [],
                    "fingerprint": {"kind": "export"}, "source": f"p{i}.json",
                    "outputs": [{"path": f"out/{k}", "bytes": 100 + i, "sha256": "0" * 64}]}
                   for i, k in enumerate(skeys) if shard_of(k, 3) == s]
        if s == shard_of("seq", 3):   # a long fit's chunk goes with its stitch
            entries.append({"index": 12, "key": "seq#chunk0", "status": "ok", "outputs": [
                {"path": "out/.seq.chunks/0.npz", "bytes": 9, "intermediate": True}]})
            entries.append({"index": 13, "key": "seq", "status": "ok", "after": ["seq#chunk0"], "outputs": []})
        docs.append({"format": "mhr-export-report/1", "generator": GENERATOR, "ok": True, "assets": "x",
                     "batch": {"command": "export", "id": "ef" * 16, "jobs": 14, "shard": [s, 3],
                               "engine": "serial", "output": "/data/out"},
                     "jobs": entries, "summary": {"jobs": len(entries), "succeeded": len(entries), "failed": 0,
                                                  "skipped": 0, "files": len(entries), "bytes": 1, "seconds": 2.5}})
    for s, doc in enumerate(docs, 1):
        files.append(root / f"shard{s}.json")
        files[-1].write_text(json.dumps(doc, indent=2))
    _WORLD.append(World(root, batch, (out,), fingers, records, docs, files))
    return _WORLD[0]


# -- value-level attacks on a JSON document --------------------------------------------------------

def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (tuple of keys/indices) to a value inside ``doc``."""
    out = [prefix]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


_MARK = "@@HOSTILE@@"


def _attack(doc: Any, rng: random.Random) -> str:
    """``doc`` with 1–4 random values replaced, deleted or duplicated, as JSON text (hostile raw JSON
    text pasted for some of them)."""
    doc = copy.deepcopy(doc)
    pasted: list[str] = []
    for _ in range(rng.randint(1, 4)):
        paths = _paths(doc)
        path = rng.choice(paths[1:] or paths)
        if not path:
            doc = copy.deepcopy(rng.choice(HOSTILE_VALUES))
            continue
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
        except (KeyError, IndexError, TypeError):
            continue
        last = path[-1]
        op = rng.randrange(6)
        if op == 0 and isinstance(parent, dict):
            del parent[last]
        elif op == 1:
            pasted.append(rng.choice(HOSTILE_TEXT))
            parent[last] = f"{_MARK}{len(pasted) - 1}"
        elif op == 2 and isinstance(parent, list):
            parent.append(copy.deepcopy(parent[last]))
        elif op == 3 and isinstance(parent, dict):
            parent[rng.choice(("key", "status", "outputs", "journal", "batch", "shard", "extra", "index"))] = \
                copy.deepcopy(rng.choice(HOSTILE_VALUES))
        else:
            parent[last] = copy.deepcopy(rng.choice(HOSTILE_VALUES))
    text = json.dumps(doc)
    for i, t in enumerate(pasted):
        text = text.replace(json.dumps(f"{_MARK}{i}"), t)
    return text


# -- journals ----------------------------------------------------------------------------------------

def journal_seeds() -> list[str]:
    """Lines of a valid journal of the world's batch: a header and its three records."""
    w = world()
    from mhr_cli.constants import GENERATOR

    header = {"journal": "mhr-journal/1", "generator": GENERATOR, "batch": w.batch, "resume": False}
    return [json.dumps(header, sort_keys=True)] + [json.dumps(r, sort_keys=True) for r in w.records]


def _hostile_record(rng: random.Random) -> dict[str, Any]:
    """A record of the batch that claims a finished job with outputs it does not have."""
    w = world()
    rec = copy.deepcopy(rng.choice(w.records))
    o = rec["result"]["outputs"][0]
    choice = rng.randrange(8)
    if choice == 0:
        rec["result"]["outputs"] = []
    elif choice == 1:
        o["path"] = rng.choice((".", "", str(w.folders[0]), str(w.folders[0] / ".."), "/", "/dev/null"))
    elif choice == 2:
        o["path"] = str(w.root / "outside" / Path(o["path"]).name)   # the right bytes, outside the folder
    elif choice == 3:
        o["path"] = str(w.folders[0] / ".." / "outside" / Path(o["path"]).name)
    elif choice == 4:
        o["sha256"] = "0" * 64
    elif choice == 5:
        o["bytes"] += rng.choice((1, -1, 2 ** 40))
    elif choice == 6:
        rec["result"]["outputs"] = [o] * rng.choice((2, 1000))
    else:
        o["path"] = o["path"] + rng.choice(("\x00", "/", "/..", "x"))
    return rec


def make_journal(rng: random.Random, lines: list[str]) -> tuple[bytes, str]:
    r = rng.random()
    text = "\n".join(lines) + "\n"
    if r < 0.15:
        return mutate_bytes(text.encode(), rng), ".journal"
    if r < 0.3:
        return mutate_text(text, rng).encode("utf-8", "surrogatepass"), ".journal"
    if r < 0.75:   # one line attacked (the header a quarter of the time)
        k = 0 if rng.random() < 0.25 else rng.randrange(1, len(lines))
        out = list(lines)
        out[k] = _attack(json.loads(lines[k]), rng)
        if rng.random() < 0.2:   # a torn last line
            out[-1] = out[-1][:rng.randrange(len(out[-1]))]
            return "\n".join(out).encode("utf-8", "surrogatepass"), ".journal"
        return ("\n".join(out) + "\n").encode("utf-8", "surrogatepass"), ".journal"
    if r < 0.88:   # well-formed records whose outputs prove nothing
        out = list(lines) + [json.dumps(_hostile_record(rng)) for _ in range(rng.randint(1, 3))]
        return ("\n".join(out) + "\n").encode(), ".journal"
    if r < 0.94:   # a previous report (what --resume also reads) built from the records, attacked
        w = world()
        entries = [{"key": rec["key"], "fingerprint": rec["fingerprint"], **rec["result"]} for rec in w.records]
        doc = {"format": "mhr-export-report/1", "batch": w.batch, "jobs": entries, "summary": {}}
        return _attack(doc, rng).encode("utf-8", "surrogatepass"), ".json"
    extremes = [lines[0] + "\n" + "x" * rng.choice((10, 100_000)), lines[0] + "\n" + "\n" * 5000,
                lines[0] + "\n" + lines[1] * rng.choice((2, 50)), "\n".join([lines[0]] * 200),
                lines[0] + "\n" + '{"key": ' + "9" * 5000 + "}", ""]
    return rng.choice(extremes).encode(), ".journal"


def read_journal_file(path: Path, w: World) -> None:
    """What ``--resume`` does with the file: read it for the batch, then judge every job's record."""
    from mhr_cli.distributed.journal import finished, parse_record, read_previous

    data = path.read_bytes()
    if ROOT_MARK in data:   # a kept regression names the world's folder by a mark
        path = path.with_name(path.name + ".here" + path.suffix)
        path.write_bytes(data.replace(ROOT_MARK, str(w.root).encode()))
    if path.suffix == ".json":
        previous = read_previous(None, path, w.batch)
    else:
        previous = read_previous(path, None, w.batch)
    for key, raw in previous.items():
        rec = parse_record(raw)
        finger = w.fingers.get(key, {})
        result = finished(rec, finger, w.folders)
        if result is not None:   # only an untouched record of the world proves its job finished
            out = [o["path"] for o in result.outputs]
            if any(not str(p).startswith(str(w.folders[0])) for p in out):
                raise AssertionError(f"a record with outputs out of the folder counts as finished: {out}")


# -- shard reports -----------------------------------------------------------------------------------

def shard_seeds() -> list[dict[str, Any]]:
    return world().shard_docs


def make_shards(rng: random.Random, docs: list[dict[str, Any]]) -> tuple[bytes, str]:
    r = rng.random()
    doc = copy.deepcopy(docs[0] if rng.random() < 0.85 else rng.choice(docs))   # the reader adds shards 2 and 3
    if r < 0.12:
        return mutate_bytes(json.dumps(doc, indent=1).encode(), rng), ".json"
    if r < 0.24:
        return mutate_text(json.dumps(doc, indent=1), rng).encode("utf-8", "surrogatepass"), ".json"
    if r < 0.7:
        return _attack(doc, rng).encode("utf-8", "surrogatepass"), ".json"
    if r < 0.8:   # a job of another shard moved in, or a job in twice
        other = copy.deepcopy(rng.choice(docs[1:]))
        doc["jobs"].append(other["jobs"][rng.randrange(len(other["jobs"]))] if rng.random() < 0.7
                           else copy.deepcopy(doc["jobs"][0]))
        return json.dumps(doc).encode(), ".json"
    if r < 0.9:   # a lying summary, a failed job, huge counts
        doc["jobs"][rng.randrange(len(doc["jobs"]))]["status"] = "failed"
        doc["summary"] = {"jobs": 10 ** rng.randint(1, 19), "failed": 0, "succeeded": 10 ** 18, "bytes": -1,
                          "seconds": rng.choice((0, 1e300, -5, 3))}
        doc["batch"]["shard"] = rng.choice(([1, 3], [1, 10 ** 9], [1, 100_000], [10 ** 9, 10 ** 9], [1, 2]))
        doc["batch"]["jobs"] = rng.choice((14, 10 ** 9, 0, 13, 10 ** 18))
        return json.dumps(doc).encode(), ".json"
    if r < 0.95:
        n = rng.choice((100, 5000, 100_000))
        return rng.choice([b"[" * n + b"]" * n, b'{"batch": {"jobs": ' + b"9" * n + b"}}",
                           ('{"a":' * n + "1" + "}" * n).encode()]), ".json"
    return rng.choice([b"", b"null", b"[]", b'"report"', b"\xff\xfe{}", b'{"jobs": [], "batch": []}',
                       b'{"format": 1, "batch": {}, "jobs": []}']), ".json"


def read_shards(path: Path, w: World) -> None:
    """``mhr report merge`` of the hostile report with the batch's other two shards (or alone, or twice)."""
    from mhr_cli.distributed.report import merge_reports

    pick = hashlib.sha1(path.read_bytes()).digest()[0] % 4
    others = {0: w.shard_files[1:], 1: w.shard_files[1:], 2: [], 3: [path]}[pick]
    merged = merge_reports([path, *others])
    s = merged["summary"]
    if merged["ok"] and (s["failed"] or not merged["batch"]["complete"]):
        raise AssertionError("a merged report is ok with failed or missing jobs")
    if s["jobs"] != len(merged["jobs"]) or s["failed"] != sum(j["status"] != "ok" for j in merged["jobs"]):
        raise AssertionError("the merged summary is not the jobs' own")
