"""The command line run inside the test process: what a subprocess would show, without its start-up.

A fresh interpreter costs about 3 s here (torch and friends are imported again), so the many
bad-input cases run ``aquastereo.cli.main`` in this process, capturing its streams and exit code
(argparse's exits included); a few tests still run the real command in a subprocess.
"""

from __future__ import annotations

import contextlib
import io
import subprocess
import warnings

from aquastereo.cli import main


def run_in_process(*args: str) -> subprocess.CompletedProcess:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            code = main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())
