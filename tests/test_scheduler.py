"""``--scheduler`` addresses and ``$MHR_SCHEDULER_TIMEOUT``: canonical forms, every malformed address a
usage error (exit 2, one line) of every batch command before any library loads, the library's
``engine_for``/``batch_setup`` checking the same way. Reaching (or not) a scheduler is in
tests/test_distributed.py; hostile addresses in tests/fuzz (reader ``scheduler``)."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mhr_cli.distributed.address import (DEFAULT_TIMEOUT, TIMEOUT_VARIABLE, check_scheduler, parse_scheduler,
                                         parse_timeout)
from mhr_cli.distributed.engine import engine_for
from mhr_cli.distributed.runner import batch_setup
from mhr_cli.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]
BAD = ["banana", "local2", "local:²", "tcp://127.0.0.1", "local:0", "local:1025", "local:", "local", "tcp://127.0.0.1:0",
       "tcp://127.0.0.1:65536", "tcp://127.0.0.1:80x", "ftp://127.0.0.1:21", "tcp://999.0.0.1:8786", "tcp://[zz]:1",
       "tcp://-a-:1", "tcp://a b:1", "", "   ", "tcp://a\x00b:1", "localhost", "tcp://:8786", "tcp://[::1:8786"]


@pytest.mark.parametrize("text,canonical", [
    ("local:2", "local:2"), ("LOCAL:02", "local:2"), (" local:1024 ", "local:1024"),
    ("127.0.0.1:8786", "tcp://127.0.0.1:8786"), ("localhost:8786", "tcp://localhost:8786"),
    ("TCP://sched.example.org:08786/", "tcp://sched.example.org:8786"), ("tls://[::1]:8786", "tls://[::1]:8786"),
    ("ws://mhr-scheduler:8787", "ws://mhr-scheduler:8787")])
def test_canonical_addresses(text: str, canonical: str) -> None:
    assert parse_scheduler(text) == canonical
    assert parse_scheduler(canonical) == canonical


@pytest.mark.parametrize("text", BAD)
def test_malformed_addresses_raise_value_error(text: str) -> None:
    with pytest.raises(ValueError) as e:
        parse_scheduler(text)
    message = str(e.value)
    assert message.isprintable() and len(message) < 300, message
    with pytest.raises(ValueError, match=r"^--scheduler "):
        check_scheduler(text)


def test_messages_say_what_is_wrong() -> None:
    cases = {"banana": "no port", "tcp://127.0.0.1": "no port", "local2": "a local cluster is local:N",
             "local:²": "only printable ASCII", "local:0": "worker count N from 1 to 1024",
             "ftp://h:21": "unknown protocol 'ftp://'", "tcp://h:0": "the port '0' is not a number from 1 to 65535",
             "tcp://1.2.3:4": "'1.2.3' is not an IPv4 address", "x" * 10_000: "no port"}
    for text, words in cases.items():
        with pytest.raises(ValueError, match=words):
            parse_scheduler(text)
    with pytest.raises(ValueError) as e:
        parse_scheduler("x" * 10_000)
    assert len(str(e.value)) < 200                               # the echoed address is cut
    with pytest.raises(ValueError, match="an address is text"):
        parse_scheduler(8786)  # type: ignore[arg-type]


def test_timeout_variable() -> None:
    assert parse_timeout(None) == parse_timeout("") == parse_timeout("  ") == DEFAULT_TIMEOUT == 10.0
    assert parse_timeout("2.5") == 2.5 and parse_timeout("3600") == 3600.0
    for bad in ("abc", "0", "-1", "nan", "inf", "3601", "1e999", "2s"):
        with pytest.raises(ValueError, match=TIMEOUT_VARIABLE):
            parse_timeout(bad)


def test_library_checks_like_the_command_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(TIMEOUT_VARIABLE, raising=False)
    e = engine_for(scheduler=" LOCAL:3 ")
    assert (e.kind, e.workers, e.address, e.timeout) == ("dask", 3, "local:3", 10.0)
    e = engine_for(scheduler="127.0.0.1:8786")
    assert (e.kind, e.workers, e.address) == ("dask", 0, "tcp://127.0.0.1:8786")
    assert engine_for(4).kind == "processes" and engine_for().kind == "serial"
    monkeypatch.setenv(TIMEOUT_VARIABLE, "2.5")
    assert engine_for(scheduler="local:1").timeout == 2.5
    assert batch_setup(scheduler="tcp://127.0.0.1:8786").engine.timeout == 2.5
    for text in BAD:
        for call in (lambda: engine_for(scheduler=text), lambda: batch_setup(scheduler=text)):
            with pytest.raises(UsageError, match=r"^--scheduler ") as err:
                call()
            assert err.value.exit_code == 2
    monkeypatch.setenv(TIMEOUT_VARIABLE, "soon")
    with pytest.raises(UsageError, match=f"{TIMEOUT_VARIABLE}='soon' is not a number of seconds"):
        engine_for(scheduler="local:2")
    monkeypatch.delenv(TIMEOUT_VARIABLE)
    with pytest.raises(UsageError, match="not both"):
        batch_setup(jobs=2, scheduler="local:2")
    assert list(tmp_path.iterdir()) == []


def test_an_engine_made_by_hand_is_checked_too(tmp_path: Path) -> None:
    """``run_jobs`` with ``Engine("dask", address=…)`` (not from ``engine_for``) checks the address
    before it connects: a usage error, and the job never runs."""
    from mhr_cli.distributed import Engine, Job, run_jobs
    from tests.distributed_helpers import fine

    for address, timeout in (("banana", None), ("tcp://127.0.0.1", None), ("local:2", float("nan"))):
        with pytest.raises(UsageError):
            run_jobs([Job("fine-0", 0, "fine", fine, 0)], Engine("dask", address=address, timeout=timeout))
    assert list(tmp_path.iterdir()) == []


# every batch command, its other arguments after --scheduler (so the address is the first thing parsed)
COMMANDS = {"export": ["-o", "{tmp}/a.glb"], "fit": ["--vertices", "{tmp}/targets.npy", "-o", "{tmp}/fit.npz"],
            "convert smpl2mhr": ["--smpl-model", "{tmp}/smpl.npz", "--motion", "{tmp}/motion.npz", "-o",
                                 "{tmp}/out.npz"],
            "animate": ["{tmp}/frames", "-o", "{tmp}/anim.npz"]}

PROBE = """
import json, os, sys
from click.testing import CliRunner
from mhr_cli.cli import main
out = []
for args, env in {cases}:
    r = CliRunner(env=env).invoke(main, args)
    out.append([r.exit_code, r.stderr.splitlines(), r.stdout])
print(json.dumps({{"results": out, "loaded": sorted(m for m in ("numpy", "scipy", "dask", "distributed")
                                                   if m in sys.modules)}}))
"""


def test_every_batch_command_refuses_a_malformed_address_at_once(tmp_path: Path) -> None:
    """Exit 2, one ``error:`` line naming the option (or ``$MHR_SCHEDULER``), nothing written, and
    before numpy, scipy or Dask is even imported."""
    cases, expected = [], []
    for command, rest in COMMANDS.items():
        rest = [a.format(tmp=tmp_path) for a in rest]
        for text in ("banana", "local2", "local:²", "tcp://127.0.0.1", "local:0"):
            cases.append((command.split() + ["--scheduler", text] + rest, None))
            expected.append(f"error: --scheduler {parse_error(text)}")
        cases.append((command.split() + rest, {"MHR_SCHEDULER": "banana"}))
        expected.append(f"error: $MHR_SCHEDULER {parse_error('banana')}")
        cases.append((command.split() + ["--scheduler", "local:2"] + rest, {TIMEOUT_VARIABLE: "-3"}))
        expected.append(f"error: {TIMEOUT_VARIABLE}='-3': give seconds in (0, 3600]")
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", PROBE.format(cases=cases)], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    seconds = time.perf_counter() - t0
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    for (args, env), want, (code, stderr, stdout) in zip(cases, expected, result["results"]):
        assert (code, stderr, stdout) == (2, [want], ""), (args, env)
    assert result["loaded"] == [], f"a malformed --scheduler imported {result['loaded']}"
    assert list(tmp_path.iterdir()) == []
    assert seconds < 30, f"{len(cases)} malformed addresses took {seconds:.1f} s"


def parse_error(text: str) -> str:
    with pytest.raises(ValueError) as e:
        parse_scheduler(text)
    return str(e.value)


def test_a_malformed_address_is_refused_within_a_second_of_start(tmp_path: Path) -> None:
    """The real ``mhr`` process: the usage error comes as fast as ``mhr export --help`` (the
    interpreter and click), measured against it so that a loaded machine does not fail the test."""
    def run(*args: str) -> tuple[float, subprocess.CompletedProcess]:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "mhr_cli.cli", *args], capture_output=True, text=True,
                              cwd=tmp_path, timeout=120)
        return time.perf_counter() - t0, done

    help_s = min(run("export", "--help")[0] for _ in range(2))
    for text in ("banana", "tcp://127.0.0.1"):
        seconds, done = run("export", "--scheduler", text, "-o", "a.glb")
        assert done.returncode == 2 and done.stderr.splitlines() == [f"error: --scheduler {parse_error(text)}"]
        assert seconds < help_s + 1.0, f"{seconds:.2f} s, --help {help_s:.2f} s"
    assert list(tmp_path.iterdir()) == []
