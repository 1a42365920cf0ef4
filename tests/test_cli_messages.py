"""What the command line says when there is nothing to work on: `locoman echo` with no graph at the endpoint
(it used to wait silently forever), and `locoman report` / `locoman export` on a file that is not MCAP (report
used to say the file had "none of the streams a report needs")."""

from __future__ import annotations

import subprocess
import sys

import pytest

from locoman.shell.session import free_port


def _locoman(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "locoman.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_echo_with_no_graph_says_so_and_how_to_start_one():
    ep = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    r = _locoman("echo", "vtr/left", "--set", f'zenoh.connect=["{ep}"]', timeout=60)
    assert r.returncode == 1
    assert f"no graph answers at {ep}" in r.stderr
    assert "locoman launch" in r.stderr


@pytest.mark.parametrize("cmd", [["report", "--out", "OUT"], ["export", "--foxglove", "OUT/x.mcap"]])
def test_a_file_that_is_not_mcap_is_called_so(tmp_path, cmd):
    f = tmp_path / "notes.txt"
    f.write_text("hello, this is not a recording\n")
    r = _locoman(cmd[0], str(f), *[a.replace("OUT", str(tmp_path)) for a in cmd[1:]])
    assert r.returncode == 2
    assert f"{f} is not an MCAP file" in r.stderr
    assert "none of the streams" not in r.stderr


def test_echo_of_a_stream_no_service_publishes_says_so_and_names_the_combined_one():
    """`locoman echo vtr/left` on the one-message-per-tick contract would wait silently: it says that no service
    publishes it, and which stream carries both arms now; published streams, view mirrors and wildcards pass."""
    from locoman.tools import unpublished

    assert "both arms travel in one `vtr` message" in unpublished("vtr/left")
    assert "one `cmd/arm` message" in unpublished("cmd/arm/right")
    assert "no service of the graph publishes 'nope'" in unpublished("nope")
    for ok in ("vtr", "cmd/arm", "state/joints", "operator/left/force", "diag/sim", "@view/vtr", "vtr/*", "**"):
        assert unpublished(ok) is None, ok
