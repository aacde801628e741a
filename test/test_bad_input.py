"""Every console script of setup.py, each in its own process as a user runs it, refuses each kind of bad input of
the corpus (test/bad_input.py) with a non-zero exit, one stderr line naming the file (and line) and no traceback,
and leaves nothing behind. Cases run a few at a time; a console script without cases fails the coverage test."""

from __future__ import annotations

import ctypes
import functools
import os
import re
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
from bad_input import (
    CASES,
    EXIT_STATUS,
    FULL_DISK_BYTES,
    KINDS,
    REPO,
    Case,
    build_corpus,
    cases_by_command,
    console_scripts,
)

# The lines of the tools' ProgressBar off a terminal ("label [####....] 2/4 frames ..."): not part of a refusal.
PROGRESS_LINE = re.compile(r"^[\w ]*\[[#.]+\] \d+/\d+ ")
WORKERS = 3  # the cases mostly wait for interpreter start-up; more would only queue on a 2-core machine
TIMEOUT_S = 90
# Root reads and writes whatever the file modes say (capabilities CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH): for
# the cases that rely on file modes, a root child drops both from its bounding set before it runs the command, so
# the modes bind it as they bind a user. (Running it as another user instead fails where the venv lives in /root.)
PR_CAPBSET_DROP, CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 24, 1, 2
LIBC = ctypes.CDLL(None, use_errno=True)


@dataclass(frozen=True)
class Outcome:
    returncode: int
    stderr: str
    names: str
    scratch_before: dict
    scratch_after: dict
    seconds: float
    kept: dict[str, str]  # the text of each output the case keeps by design (Case.keeps) that is there


def _bind_to_file_modes() -> None:
    """In a root child before exec: give up the capabilities that let root ignore file modes."""
    for capability in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if LIBC.prctl(PR_CAPBSET_DROP, capability, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) refused")


@functools.cache
def _file_modes_skip() -> str:
    """Why the file-mode cases cannot run here ('' when they can)."""
    if os.geteuid() != 0:
        return ""
    try:
        subprocess.run(["true"], preexec_fn=_bind_to_file_modes, check=True)
    except (subprocess.SubprocessError, OSError) as exc:
        return f"run as root without CAP_SETPCAP, so file modes cannot be made to bind the command ({exc})"
    return ""


def _tree(folder: Path) -> dict[str, tuple[str, int]]:
    """relative path -> (kind, size) of everything under `folder`."""
    return {str(p.relative_to(folder)): ("dir" if p.is_dir() else "file", 0 if p.is_dir() else p.stat().st_size)
            for p in folder.rglob("*")}


def _scratch(folder: Path) -> Path:
    """The case's output folder: a file, a read-only folder and an existing output for the cases to aim at."""
    folder.mkdir()
    (folder / "a_file").write_text("a file, not a folder\n")
    (folder / "existing").mkdir()
    (folder / "existing" / "data").write_text("an earlier output\n")
    (folder / "readonly").mkdir()
    (folder / "readonly").chmod(0o555)
    return folder


def _command(case: Case) -> list[str]:
    """The console script as its entry-point wrapper runs it: sys.argv[0] is the script's name."""
    module, function = console_scripts()[case.command].split(":")
    launcher = (f"import sys; sys.argv[0] = {case.command!r}; from {module} import {function}; "
                f"sys.exit({function}())")
    return [sys.executable, "-c", launcher]


def _run(case: Case, corpus: dict[str, str], shared: Path, index: int) -> Outcome:
    out = _scratch(shared / "cases" / str(index))
    values = {**corpus, "out": str(out)}
    names = case.names.format(**values)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
           "ROS_LOG_DIR": str(shared / "ros_log")}

    def child_setup() -> None:
        if case.full_disk:
            resource.setrlimit(resource.RLIMIT_FSIZE, (FULL_DISK_BYTES, FULL_DISK_BYTES))
        if case.file_modes and os.geteuid() == 0:
            _bind_to_file_modes()

    before = _tree(out)
    started = time.monotonic()
    try:
        result = subprocess.run([*_command(case), *shlex.split(case.args.format(**values))], env=env, text=True,
                                capture_output=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL,
                                preexec_fn=child_setup if case.full_disk or case.file_modes else None)
        returncode, stderr = result.returncode, result.stderr
    except subprocess.TimeoutExpired as exc:
        returncode, stderr = -1, f"timed out after {TIMEOUT_S} s: {exc.stderr}"
    kept = {str(Path(path).relative_to(out)): Path(path).read_text() for path in case.keeps.format(**values).split()
            if Path(path).is_file()}
    return Outcome(returncode, stderr, names, before, _tree(out), time.monotonic() - started, kept)


@pytest.fixture(scope="module")
def outcomes(request) -> dict[str, Outcome]:
    """The outcome of every selected case, run WORKERS at a time."""
    selected = [case for item in request.session.items
                if isinstance(case := getattr(item, "callspec", None) and item.callspec.params.get("case"), Case)
                and not (case.file_modes and _file_modes_skip())]
    shared = Path(tempfile.mkdtemp(prefix="bad_input_"))
    (shared / "cases").mkdir()
    corpus = build_corpus(shared / "corpus")
    corpus_before = _tree(shared / "corpus")
    with ThreadPoolExecutor(WORKERS) as pool:
        futures = {case.id: pool.submit(_run, case, corpus, shared, i) for i, case in enumerate(selected)}
        results = {case_id: future.result() for case_id, future in futures.items()}
    assert _tree(shared / "corpus") == corpus_before, "a case changed the corpus"
    slowest = sorted(results.items(), key=lambda item: -item[1].seconds)[:5]
    print("slowest bad-input cases: " + "; ".join(f"{case_id} {o.seconds:.1f} s" for case_id, o in slowest))
    shutil.rmtree(shared)
    return results


@pytest.mark.parametrize("case", CASES, ids=[case.id for case in CASES])
def test_bad_input_is_refused_in_one_line_naming_the_file_and_leaves_nothing(case: Case, outcomes):
    if case.file_modes and (reason := _file_modes_skip()):
        pytest.skip(reason)
    outcome = outcomes[case.id]
    lines = [line for line in outcome.stderr.strip().splitlines() if not PROGRESS_LINE.match(line)]
    expected_status = EXIT_STATUS.get(case.command)
    assert outcome.returncode > 0 and expected_status in (None, outcome.returncode), (outcome.returncode,
                                                                                    outcome.stderr[-3000:])
    assert "Traceback" not in outcome.stderr and len(lines) == 1, outcome.stderr[-3000:]
    prog, _, message = lines[0].partition(": error: ")
    assert prog.isidentifier() and message, lines[0]
    assert outcome.names in message, (outcome.names, lines[0])
    left = {path for path, entry in outcome.scratch_after.items() if outcome.scratch_before.get(path) != entry}
    assert left <= set(outcome.kept), f"partial output left behind: {sorted(left)}"
    for path, text in outcome.kept.items():
        fields = {len(line.split()) for line in text.splitlines()}
        assert (text == "" or text.endswith("\n")) and len(fields) <= 1, f"{path} ends in a cut line: {text!r}"


def test_every_console_script_has_cases_of_known_kinds():
    table, scripts = cases_by_command(), set(console_scripts())
    assert set(table) == scripts, f"cases of commands that setup.py lacks: {set(table) - scripts}"
    assert [name for name, cases in table.items() if not cases] == [], "console scripts without bad-input cases"
    assert {case.kind for case in CASES} <= set(KINDS)
    assert len({case.id for case in CASES}) == len(CASES), "two cases with the same command and arguments"
