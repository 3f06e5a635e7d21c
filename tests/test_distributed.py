"""The Dask engine on a real LocalCluster (2 worker processes): a mixed batch of exports at several
LODs, a conversion and fits (one in chunks) gives the local run's bytes; a worker SIGKILLed in the
middle of a job costs nothing but a retry; the CLI's --scheduler (an address, local:N, MHR_SCHEDULER)."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

distributed = pytest.importorskip("distributed", reason="the Dask engine needs mhr-cli[distributed]")

from mhr_cli.cli import main  # noqa: E402
from mhr_cli.distributed import Engine, run_jobs  # noqa: E402
from mhr_cli.distributed.dask_engine import abandoned_event, call_deferred, start_local_cluster  # noqa: E402
from mhr_cli.distributed.staging import INTERRUPTED, discard  # noqa: E402
from mhr_cli.fit.jobs import FitSpec, plan_fit  # noqa: E402
from mhr_cli.smpl.jobs import ConvertSpec, plan_convert  # noqa: E402
from mhr_cli.export import plan_export  # noqa: E402
from mhr_cli.export.run import export_jobs  # noqa: E402
from tests.distributed_helpers import (combine, export_manifest, hidden, outputs_of, smpl_inputs,  # noqa: E402
                                       target_vertices)

STAGING = re.compile(r"\.mhr-[^-/]+-(\d+)-\d+-")


@pytest.fixture(scope="module")
def cluster():  # noqa: ANN201
    """A real LocalCluster: 2 single-threaded worker processes, 2 worker deaths allowed per task."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = start_local_cluster(2, retries=2)
    try:
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, default_model, lod6_model, reference_dir):  # noqa: ANN001, ANN201
    """Inputs of the mixed batch: 16 export jobs (manifest), two target sequences on the real LOD6
    (one long enough for 3 chunks), a SMPL-X motion."""
    folder = tmp_path_factory.mktemp("inputs")
    manifest = export_manifest(default_model, folder, 16)
    (folder / "targets").mkdir()
    np.save(folder / "targets" / "long.npy", target_vertices(lod6_model, 24, seed=1))
    np.save(folder / "targets" / "short.npy", target_vertices(lod6_model, 3, seed=2))
    smpl, mapping, motion = smpl_inputs(lod6_model, folder)
    return {"manifest": manifest, "targets": folder / "targets", "smpl": smpl, "mapping": mapping,
            "motion": motion, "assets": reference_dir}


def mixed_batch(inputs: dict, out: Path) -> list:
    """16 exports (LOD4/5/6: glb, usdc, ply, a 12-frame OBJ sequence), a conversion, two fits (one
    in 3 chunks + its stitch): 22 jobs."""
    for sub in ("exports", "fits", "convert"):
        (out / sub).mkdir(parents=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exports = export_jobs(plan_export(inputs["manifest"], out / "exports"))
        fits = plan_fit(inputs["targets"], out / "fits", FitSpec(inputs["targets"], out / "fits", inputs["assets"], 6),
                        chunk=10, overlap=4)
        conv = plan_convert(inputs["motion"].parent, out / "convert",
                            ConvertSpec(inputs["smpl"], inputs["motion"], out / "convert", inputs["assets"], 6,
                                        inputs["mapping"]))
    return combine(("export", exports), ("fit", fits), ("convert", conv))


@pytest.fixture(scope="module")
def local_run(inputs, tmp_path_factory):  # noqa: ANN001, ANN201
    """The mixed batch run serially, here: the reference bytes."""
    out = tmp_path_factory.mktemp("local")
    jobs = mixed_batch(inputs, out)
    results = run_jobs(jobs, Engine("serial"))
    assert [r.error for r in results if not r.ok] == []
    return out, jobs, outputs_of(out)


def test_mixed_batch_on_the_cluster_is_byte_identical(cluster, inputs, local_run, tmp_path) -> None:  # noqa: ANN001
    ref_folder, ref_jobs, reference = local_run
    jobs = mixed_batch(inputs, tmp_path)
    assert len(jobs) == 22 >= 20
    assert {j.kind for j in jobs} == {"export", "fit", "convert"}
    assert len({lod for j in jobs if j.kind == "export" for lod in j.options["lods"]}) == 3
    seen = []
    results = run_jobs(jobs, Engine("dask", address=cluster.scheduler_address), on_result=lambda j, r: seen.append(j.key))
    assert [r.error for r in results if not r.ok] == []
    assert sorted(seen) == sorted(j.key for j in jobs)          # every job reported once
    got = outputs_of(tmp_path)
    assert sorted(got) == sorted(reference) and len(got) == 15 + 12 + 1 + 2 + 1  # 12 OBJ frames + .mtl
    assert [k for k in reference if got[k] != reference[k]] == []
    assert hidden(tmp_path) == []                                # no staging folders, no chunk files


def test_a_worker_killed_mid_job_is_retried_elsewhere(cluster, inputs, local_run, tmp_path) -> None:  # noqa: ANN001
    _, _, reference = local_run
    jobs = mixed_batch(inputs, tmp_path)
    with distributed.Client(cluster, set_as_default=False) as client:
        workers = set(client.run(os.getpid).values())
    assert len(workers) == 2
    killed: dict = {}
    stop = threading.Event()

    def kill_a_worker_in_a_job() -> None:
        # a job's staging folder names the worker process that writes it: kill that process
        deadline = time.monotonic() + 600
        while not stop.is_set() and time.monotonic() < deadline:
            for p in tmp_path.rglob(".*.mhr-*"):
                m = STAGING.search(p.name)
                if m and int(m.group(1)) in workers:
                    os.kill(int(m.group(1)), signal.SIGKILL)
                    killed.update(pid=int(m.group(1)), staging=p, mid_job=p.exists())
                    return
            time.sleep(0.002)

    watcher = threading.Thread(target=kill_a_worker_in_a_job, daemon=True)
    watcher.start()
    try:
        results = run_jobs(jobs, Engine("dask", address=cluster.scheduler_address))
    finally:
        stop.set()
        watcher.join(30)
    assert killed, "no job was seen running on a worker"
    assert killed["mid_job"], "the worker was killed while its job's staging folder existed"
    assert [r.error for r in results if not r.ok] == []
    got = outputs_of(tmp_path)
    assert sorted(got) == sorted(reference)
    assert [k for k in reference if got[k] != reference[k]] == []
    assert hidden(tmp_path) == []            # the dead worker's staging folder was cleaned at the end
    with distributed.Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=120)
        now = set(client.run(os.getpid).values())
    assert killed["pid"] not in now and len(now) == 2   # the nanny replaced the killed process


def test_a_job_that_kills_its_worker_once_is_run_again(cluster, tmp_path) -> None:  # noqa: ANN001
    from mhr_cli.distributed import Job
    from tests.distributed_helpers import die_once, fine

    jobs = [Job("dies-once", 0, "dies once", die_once, tmp_path / "marker")] + \
           [Job(f"fine-{i}", i + 1, "fine", fine, i) for i in range(4)]
    results = run_jobs(jobs, Engine("dask", address=cluster.scheduler_address))
    assert [r.status for r in results] == ["ok"] * 5
    first_pid = int((tmp_path / "marker").read_text())
    assert results[0].details["pid"] != first_pid         # it ran again in another process
    assert [r.details["n"] for r in results[1:]] == [0, 1, 2, 3]


def _cli(*args: object, env: dict | None = None):  # noqa: ANN202
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CliRunner(env=env).invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_cli_export_on_a_scheduler_address_and_env(cluster, inputs, local_run, tmp_path) -> None:  # noqa: ANN001
    _, _, reference = local_run
    expected = {k[len("exports/"):]: v for k, v in reference.items() if k.startswith("exports/")}
    for name, args, env in (("by-option", ("--scheduler", cluster.scheduler_address), None),
                            ("by-env", (), {"MHR_SCHEDULER": cluster.scheduler_address})):
        out = tmp_path / name
        out.mkdir()
        r = _cli("export", "--params", inputs["manifest"], "-o", out, "--report", tmp_path / f"{name}.json", *args,
                 env=env)
        assert r.exit_code == 0, r.output
        assert "16 jobs: 16 ok, 0 failed" in r.output
        report = json.loads((tmp_path / f"{name}.json").read_text())
        assert report["batch"]["engine"] == f"dask ({cluster.scheduler_address})"
        assert report["summary"]["jobs"] == 16 and report["ok"]
        got = outputs_of(out)
        assert got == expected


def test_cli_fit_in_chunks_on_local_cluster(inputs, local_run, tmp_path) -> None:  # noqa: ANN001
    """``--scheduler local:2`` starts its own LocalCluster; the chunked fits equal the local run's."""
    _, _, reference = local_run
    r = _cli("fit", "--vertices", inputs["targets"], "--assets", inputs["assets"], "--lod", 6, "--chunk", 10,
             "--overlap", 4, "--scheduler", "local:2", "-o", tmp_path)
    assert r.exit_code == 0, r.output
    assert "5 jobs: 5 ok, 0 failed; 2 files" in r.output
    for name in ("long.npz", "short.npz"):
        assert (tmp_path / name).read_bytes() == reference[f"fits/{name}"]
    assert hidden(tmp_path) == []


def test_cli_scheduler_errors(tmp_path) -> None:  # noqa: ANN001
    r = _cli("export", "-o", tmp_path / "a.glb", "--scheduler", "local:0")
    assert r.exit_code == 2 and r.stderr == "error: --scheduler 'local:0': local:N needs a worker count N from 1 to 1024\n"
    r = _cli("export", "-o", tmp_path / "a.glb", "--scheduler", "local:2", "--jobs", "2")
    assert r.exit_code == 2 and r.stderr == ("error: give --jobs N (local processes) or --scheduler ADDRESS (Dask), "
                                             "not both\n")
    assert list(tmp_path.iterdir()) == []


# -- unreachable schedulers: loopback only (127.0.0.1), never another address ------------------------

@pytest.fixture()
def closed_port() -> int:
    """A port of 127.0.0.1 nothing listens on (bound, then closed: connections are refused)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture()
def silent_port():  # noqa: ANN201
    """A listener on 127.0.0.1 that accepts every connection and never says a word."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    server.settimeout(0.2)
    accepted: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except (socket.timeout, OSError):
                continue
            accepted.append(conn)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield server.getsockname()[1], accepted
    finally:
        stop.set()
        thread.join(5)
        for c in accepted:
            c.close()
        server.close()


def test_probe_honours_the_timeout(closed_port, silent_port) -> None:  # noqa: ANN001
    """Dask's own connect waits forever for the handshake of a silent listener; the probe gives up
    after the timeout (plus a 0.5 s margin). A refused port fails at once, not after the timeout.
    (The bounds are wide: they tell waiting-for-the-timeout from not waiting, on a loaded machine.)"""
    from mhr_cli.distributed.dask_engine import HANDSHAKE_MARGIN, probe_scheduler
    from mhr_cli.errors import InvalidOutput

    port, accepted = silent_port
    t0 = time.monotonic()
    with pytest.raises(InvalidOutput, match=re.escape("cannot connect to a Dask scheduler (Connection refused: "
                                                      "nothing listens on that port)")):
        probe_scheduler(f"tcp://127.0.0.1:{closed_port}", 60.0)
    assert time.monotonic() - t0 < 30.0, "a refused port waited for the timeout"
    t0 = time.monotonic()
    with pytest.raises(InvalidOutput, match=re.escape("connected, but no Dask scheduler answered within 1.5 s")):
        probe_scheduler(f"tcp://127.0.0.1:{port}", 1.5)
    seconds = time.monotonic() - t0
    assert 1.0 <= seconds <= 1.5 + HANDSHAKE_MARGIN + 30.0, f"{seconds:.2f} s"
    assert accepted, "the silent listener saw no connection"


def test_library_engine_with_a_timeout(closed_port, silent_port) -> None:  # noqa: ANN001
    """``run_jobs`` on ``Engine(timeout=…)``: the library's path fails as fast, with the same error."""
    from mhr_cli.distributed import Job
    from mhr_cli.errors import InvalidOutput
    from tests.distributed_helpers import fine

    for port in (closed_port, silent_port[0]):
        t0 = time.monotonic()
        with pytest.raises(InvalidOutput, match=rf"--scheduler tcp://127.0.0.1:{port}: "):
            run_jobs([Job("fine-0", 0, "fine", fine, 0)], Engine("dask", address=f"127.0.0.1:{port}", timeout=1.0))
        assert time.monotonic() - t0 < 4.0


@pytest.mark.parametrize("which", ["refused", "silent"])
def test_cli_unreachable_scheduler_fails_in_seconds(which, closed_port, silent_port, tmp_path) -> None:  # noqa: ANN001
    """The real command (a batch of 2 exports into a folder): one ``error:`` line, exit 5, nothing
    written, within the timeout ($MHR_SCHEDULER_TIMEOUT=2) and the interpreter's start."""
    port = closed_port if which == "refused" else silent_port[0]
    address = f"tcp://127.0.0.1:{port}"
    manifest = tmp_path / "jobs.json"
    manifest.write_text(json.dumps({"jobs": [{"params": None, "output": "a.glb"}, {"params": None, "output": "b.ply"}]}))
    env = dict(os.environ, MHR_SCHEDULER_TIMEOUT="2")
    env.pop("MHR_SCHEDULER", None)
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", "export", "--params", str(manifest), "-o",
                           str(tmp_path / "out"), "--report", str(tmp_path / "report.json"), "--scheduler", address],
                          capture_output=True, text=True, env=env, timeout=120)
    seconds = time.monotonic() - t0
    lines = done.stderr.splitlines()
    assert done.returncode == 5, done.stderr
    assert len(lines) == 1 and lines[0].startswith(f"error: --scheduler {address}: "), lines
    assert ("Connection refused" if which == "refused" else "no Dask scheduler answered within 2 s") in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["jobs.json"]      # no out/, no report
    assert seconds < 2 + 20, f"{seconds:.1f} s"         # the interpreter, numpy and Dask imports: a few seconds


# -- an interrupted Dask run: one line, nothing left, nothing published after it ---------------------

INTERRUPTIBLE = """
import signal, sys
# as in a terminal's foreground job (a test runner started in the background inherits SIGINT ignored)
signal.signal(signal.SIGINT, signal.default_int_handler)
from mhr_cli.cli import main
main(sys.argv[1:], prog_name="mhr")
"""
INTERRUPTED_LINE = re.compile(r"error: interrupted \((SIGINT|SIGTERM)\): (\d+) of 8 jobs finished, their files kept; "
                              r"nothing else written")


def _tree(folder: Path) -> dict[str, int]:
    return {p.relative_to(folder).as_posix(): p.stat().st_size for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("engine", [("--scheduler", "local:2"), ("--jobs", "2")], ids=["local2", "jobs2"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_run_leaves_nothing(sig, engine, lod6_model, reference_dir, tmp_path) -> None:  # noqa: ANN001
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) or SIGTERM (to the CLI alone)
    in the middle of a ``--scheduler local:2`` or ``--jobs 2`` batch of 8 OBJ sequences: exit
    130/143, one line on the terminal (no worker tracebacks, no Dask logs), no staging folder,
    nothing published once the CLI has exited (the jobs the workers were running are not), the
    finished jobs in the journal; ``--resume`` then runs only the rest."""
    from tests.distributed_helpers import write_params_json

    write_params_json(lod6_model, tmp_path / "p.json", frames=150)
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"defaults": {"lod": 6}, "jobs": [
        {"params": "p.json", "output": f"s{i}.obj"} for i in range(8)]}))
    out, report = tmp_path / "out", tmp_path / "r.json"
    args = ["export", "--assets", str(reference_dir), "--params", str(manifest), "-o", str(out),
            *engine, "--report", str(report)]
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.Popen([sys.executable, "-c", INTERRUPTIBLE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, start_new_session=True)
    assert p.stdout is not None
    line = p.stdout.readline()
    assert line.startswith("wrote "), line   # the first job is published: the batch runs
    if sig == signal.SIGINT:
        os.killpg(p.pid, sig)
    else:
        p.send_signal(sig)
    t0 = time.perf_counter()
    _, err = p.communicate(timeout=120)
    seconds = time.perf_counter() - t0
    assert p.returncode == 128 + sig, err
    lines = [ln for ln in err.splitlines() if not ln.startswith("warning: ")]
    assert len(lines) == 1, err
    m = INTERRUPTED_LINE.fullmatch(lines[0])
    assert m and m.group(1) == signal.Signals(sig).name, lines
    assert seconds < 30
    at_exit = _tree(out)
    time.sleep(3)   # a worker's job that ends now must not appear
    assert _tree(out) == at_exit
    assert [n for n in at_exit if ".mhr-" in n] == []
    records = [json.loads(ln) for ln in Path(f"{report}.journal").read_text().splitlines()]
    done = {Path(r["result"]["outputs"][0]["path"]).name.split("_")[0] for r in records if "result" in r}
    finished = int(m.group(2))
    assert 1 <= finished < 8 and len(done) == finished == sum("result" in r for r in records)
    assert {n.split("_")[0].split(".")[0] for n in at_exit} == done   # only the finished jobs' files
    r = _cli(*args, "--resume")
    assert r.exit_code == 0, r.output
    assert f"8 jobs: 8 ok, 0 failed, {finished} finished earlier (--resume)" in r.output, r.output
    assert {n.split("_")[0].split(".")[0] for n in _tree(out)} == {f"s{i}" for i in range(8)}
    assert hidden(out) == []


def _two_staged_first_published(backend, out: Path):  # noqa: ANN001, ANN202
    """Two jobs sent to ``backend``: both only staged in ``out`` when their results arrive; the first
    then published by the client. Returns the first job, the second and its (unpublished) result."""
    from mhr_cli.distributed.job import Job
    from tests.distributed_helpers import stage_one

    for name in ("kept.txt", "late.txt"):
        backend.submit(Job(name, 0, name, stage_one, out / name, folders=(out,), stage_names=(name,)))
    first, r1 = backend.next_done()
    second, r2 = backend.next_done()
    assert len(hidden(out)) == 2 and not any(p.is_file() for p in out.iterdir())  # staged only
    assert r1.outputs[0]["path"] == str(out / first.key) and r1.outputs[0]["bytes"] == 4
    assert backend.publish(first, r1).ok
    assert (out / first.key).read_text() == "done"
    return first, second, r2


def test_the_client_publishes_and_never_after_the_interrupt(cluster, tmp_path) -> None:  # noqa: ANN001
    """A worker only stages a job's files; the client moves them into place, unless the run was
    cancelled, when it removes the staging instead."""
    from mhr_cli.distributed.dask_engine import DaskBackend

    backend = DaskBackend(cluster.scheduler_address, 2)
    try:
        first, second, r2 = _two_staged_first_published(backend, tmp_path)
        backend.cancel()
        late = backend.publish(second, r2)
        assert not late.ok and late.error == "not published: the run was interrupted"
    finally:
        backend.close()
    assert sorted(os.listdir(tmp_path)) == [first.key]


def test_the_pool_parent_publishes_and_never_after_the_interrupt(tmp_path) -> None:  # noqa: ANN001
    """``--jobs N``: a worker process only stages a job's files; the parent moves them into place,
    unless the run was cancelled, when it removes the staging instead (also of a job still running)."""
    from mhr_cli.distributed.engine import _Processes
    from mhr_cli.distributed.job import Job
    from tests.distributed_helpers import stage_when_told

    backend = _Processes(2, 2)
    signals = tmp_path / "signals"
    signals.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    try:
        first, second, r2 = _two_staged_first_published(backend, out)
        backend.submit(Job("slow.txt", 2, "slow", stage_when_told, (out / "slow.txt", signals), folders=(out,),
                           stage_names=("slow.txt",)))
        deadline = time.monotonic() + 60
        while not (signals / "started").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert (signals / "started").exists()
        (signals / "go").write_text("")
        deadline = time.monotonic() + 60
        while not (signals / "finished").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert (signals / "finished").exists()   # staged, its result on its way: the run is cancelled now
        backend.cancel()
        late = backend.publish(second, r2)
        assert not late.ok and late.error == "not published: the run was interrupted"
    finally:
        backend.close()
    assert sorted(os.listdir(out)) == [first.key]


SLOW_CLIENT = """
import signal, sys
from pathlib import Path
signal.signal(signal.SIGINT, signal.default_int_handler)
from mhr_cli.distributed import Engine, Job, run_jobs
from tests.distributed_helpers import stage_when_told
address, out, signals = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
job = Job("late.txt", 0, "late", stage_when_told, (out / "late.txt", signals), folders=(out,), stage_names=("late.txt",))
run_jobs([job], Engine("dask", address=address))
"""


def _running_tasks(dask_worker) -> list:  # noqa: ANN001
    """On a worker (``client.run``): the states of its tasks of this test's jobs."""
    return [ts.state for ts in dask_worker.state.tasks.values() if str(ts.key).startswith("mhr-")]


def _wait_for(path: Path, seconds: float = 60) -> bool:
    deadline = time.monotonic() + seconds
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    return path.exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_a_task_that_ends_after_its_client_was_interrupted_removes_its_staging(sig, cluster, tmp_path) -> None:  # noqa: ANN001
    """An external scheduler (the LocalCluster on loopback, its address given as to any cluster): the
    client is interrupted (SIGINT: it sets the run's abandoned event) or killed (SIGKILL: the
    scheduler releases its task) while its job runs on a worker; Dask cannot stop that job, which
    goes on to stage its files after the client is gone; the task sees the run was abandoned and
    removes its staging: no staging folder, no output."""
    address = cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:"), address
    out, signals = tmp_path / "out", tmp_path / "signals"
    out.mkdir()
    signals.mkdir()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.Popen([sys.executable, "-c", SLOW_CLIENT, address, str(out), str(signals)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    try:
        assert _wait_for(signals / "started"), "the job never started on a worker"
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -sig, err
    assert sig != signal.SIGINT or "KeyboardInterrupt" in err, err
    assert os.listdir(out) == []
    with distributed.Client(address, set_as_default=False) as client:   # the scheduler has let the task go

        def states() -> list:
            return [s for states in client.run(_running_tasks).values() for s in states]

        deadline = time.monotonic() + 30
        while states() != ["cancelled"] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert states() == ["cancelled"]
    (signals / "go").write_text("")          # the task, still running on its worker, goes on
    assert _wait_for(signals / "finished"), "the job never ended on its worker"
    staging = Path((signals / "staged").read_text())
    assert staging.parent == out and STAGING.search(staging.name)   # it did stage its file, after the interrupt
    token = staging.name.split("-")[-2]
    with distributed.Client(address, set_as_default=False) as client:   # interrupted, not killed: the client said so
        assert distributed.Event(abandoned_event(token), client=client).is_set() == (sig == signal.SIGINT)
    deadline = time.monotonic() + 20
    while os.listdir(out) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert os.listdir(out) == []
    time.sleep(1)
    assert os.listdir(out) == []


def test_a_task_of_an_abandoned_run_does_not_run(cluster, tmp_path) -> None:  # noqa: ANN001
    """A task that starts after its run's abandoned event was set does not run its job (nothing
    staged, no moves); another run's task runs as usual."""
    from tests.distributed_helpers import stage_one

    with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:
        distributed.Event(abandoned_event("0badc0ffee00"), client=client).set()
        late, nothing = client.submit(call_deferred, "0badc0ffee00", stage_one, tmp_path / "a.txt", pure=False).result()
        fresh, staged = client.submit(call_deferred, "0badc0ffee01", stage_one, tmp_path / "b.txt", pure=False).result()
    assert not late.ok and late.error == INTERRUPTED and nothing.moves == nothing.stagings == []
    assert fresh.ok and [Path(dst).name for _, dst in staged.moves] == ["b.txt"]
    assert len(hidden(tmp_path)) == 1         # only the fresh run's staging
    discard(staged)
    assert os.listdir(tmp_path) == []
