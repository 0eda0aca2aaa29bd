"""The whole test suite as CI runs it (`make test`): every test, on two worker processes.

    python scripts/run_tests.py [pytest options...]

Test files are dealt to the workers whole (`--dist loadfile`), so a file's module fixtures and
the README commands' order hold. A worker that dies by a signal (seen, rarely: a segfault inside
libgcc's unwinder during XLA work) is not a test failure: the files it was running are run once
more, in one process, and the run says so. Any other failure fails the run at once.

The persistent compilation cache is a fresh folder of this run (CNMHE_JAX_CACHE, unless it is
set), shared by both workers and the README's commands: the run starts cold, as CI does, and no
run reads what an earlier or a killed run wrote; inside the run, a program that one process
compiled (a closed-loop gradient: about 90 s) is loaded by the next that needs it, as on a
user's machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKERS = os.environ.get("CNMHE_TEST_WORKERS", "2")
CRASH = "crashed while running"


def failures(junit: Path) -> list[tuple[str, bool]]:
    """(test file, crashed) for every failed or erroring test case of a JUnit report."""
    out = []
    for case in ET.parse(junit).iter("testcase"):
        for bad in [*case.iter("failure"), *case.iter("error")]:
            text = (bad.get("message") or "") + (bad.text or "")
            out.append((test_file(case.get("classname", "")), CRASH in text))
    return out


def test_file(classname: str) -> str:
    """tests.test_x.TestCase -> tests/test_x.py (the longest prefix that is a file)."""
    parts = classname.split(".")
    for n in range(len(parts), 0, -1):
        path = "/".join(parts[:n]) + ".py"
        if (ROOT / path).is_file():
            return path
    return classname


def main(argv: list[str]) -> int:
    pytest = [sys.executable, "-X", "faulthandler", "-m", "pytest"]
    with tempfile.TemporaryDirectory() as tmp:
        junit = Path(tmp) / "junit.xml"
        # the workers and the README's commands (processes of their own) share one fresh cache
        os.environ.setdefault("CNMHE_JAX_CACHE", str(Path(tmp) / "jax-cache"))
        os.environ["CNMHE_TEST_COMMAND_CACHE"] = os.environ["CNMHE_JAX_CACHE"] or str(
            Path(tmp) / "commands-jax-cache")
        rc = subprocess.call([*pytest, "-n", WORKERS, "--dist", "loadfile",
                              "--no-loadscope-reorder", "--max-worker-restart", "2",
                              f"--junitxml={junit}", *argv],
                             cwd=ROOT)
        if rc == 0 or not junit.is_file():
            return rc
        bad = failures(junit)
        crashed = sorted({f for f, c in bad if c})
        if not crashed or any(f not in crashed for f, _ in bad):
            return rc  # a real failure (or none that a crash explains)
        print(f"a worker died by a signal in {', '.join(crashed)}; running those files once "
              "more", file=sys.stderr)
        return subprocess.call([*pytest, *crashed, *argv], cwd=ROOT)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
