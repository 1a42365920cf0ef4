"""Which code is running: the package version and, when the package is a git checkout, its commit.

`software_commit()` is `git rev-parse HEAD` of the checkout holding this package, with `-dirty` appended when
`git status --porcelain --untracked-files=no` lists changes to tracked files; "" when the package is not a
tracked file of a git checkout (an installed wheel), git is missing, or git does not answer within 2 s. It never
raises, runs git at most once per process (cached), and takes no git locks (GIT_OPTIONAL_LOCKS=0, so a
concurrent `git commit` in the same tree is not disturbed).

The recorder writes it into each recording's `locoman.session` metadata (`software_commit`); `locoman resim`
and `locoman report` note when a recording's commit differs from the running code's (`commit_note`).
"""

from __future__ import annotations

import functools
import os
import subprocess
from pathlib import Path

import locoman

PACKAGE_DIR = Path(locoman.__file__).resolve().parent
GIT_TIMEOUT_S = 2.0


def _git(*args: str, cwd: Path) -> str | None:
    """stdout of one git command (stripped), None on any failure."""
    env = dict(os.environ, GIT_OPTIONAL_LOCKS="0", LC_ALL="C")
    env.pop("GIT_DIR", None)
    env.pop("GIT_WORK_TREE", None)
    try:
        r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=GIT_TIMEOUT_S,
                           env=env, stdin=subprocess.DEVNULL, check=False)
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def git_commit(src: Path = PACKAGE_DIR) -> str:
    """The commit of the git checkout holding `src` (+ `-dirty`), "" if `src` is not tracked in one."""
    # the package's own __init__.py must be tracked there: a wheel installed into some repository's venv is not
    init = src / "__init__.py"
    if _git("ls-files", "--error-unmatch", "--", init.name, cwd=src) is None:
        return ""
    head = _git("rev-parse", "--verify", "HEAD", cwd=src)
    if not head:
        return ""
    status = _git("status", "--porcelain", "--untracked-files=no", cwd=src)
    return head + ("-dirty" if status else "")  # status None (timeout): not known to be dirty


@functools.cache
def software_commit() -> str:
    """`git_commit()` of this package, computed once per process."""
    try:
        return git_commit()
    except Exception:  # noqa: BLE001 - the recorder must never fail on this
        return ""


def commit_note(recorded: str, running: str | None = None) -> str | None:
    """A note when the recording's commit differs from the running code's (None when they are equal)."""
    running = software_commit() if running is None else running
    if recorded == running:
        return None
    if not recorded:
        return (f"the recording does not say which commit wrote it (no software_commit); running {running}: "
                "the code may have changed since")
    if not running:
        return (f"recorded with commit {recorded}; the running code is not a git checkout: "
                "the code may have changed since")
    return f"recorded with commit {recorded}, running {running}: the code has changed since the recording"
