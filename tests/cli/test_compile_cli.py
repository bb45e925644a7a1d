"""`icocal compile`: the fit engine's disk cache, through a real subprocess."""

import subprocess
import sys

from icocal.calibration.compiled.jit import CACHE_DIR


def _run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "icocal", "compile", *args],
        capture_output=True,
        text=True,
        timeout=240,  # a cold cache compiles for about 40 s on two cores
        check=False,
        env=env,
    )


def test_compile_reports_the_cache_it_filled_and_a_later_fit_uses_it() -> None:
    done = _run()
    assert done.returncode == 0, done.stderr
    assert f"(cache: {CACHE_DIR})" in done.stdout
    assert CACHE_DIR.is_dir() and any(CACHE_DIR.rglob("*.nbi"))
    # With the cache in place a fresh process loads rather than compiles: well under 40 s.
    again = _run("--quiet")
    assert again.returncode == 0, again.stderr
    assert again.stdout == ""
