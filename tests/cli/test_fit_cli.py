"""The `icocal fit` contract, through a real subprocess."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icocal.calibration.synthetic import random_model, sphere_set
from icocal.cli.fit import _parse_rows, read_xyz_csv

KEYS = {"sensor", "model", "method", "reference", "scale", "bias", "quality"}


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "icocal", "fit", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def _write(path: Path, header: str, rows: np.ndarray) -> Path:
    lines = [header] + [",".join(f"{v:.9g}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def mag_data() -> tuple[np.ndarray, object]:
    rng = np.random.default_rng(8)
    truth = random_model(rng, "full", 48.0)
    return sphere_set(truth, 48.0, 600, 0.3, rng, outlier_fraction=0.1).raw, truth


def test_fit_prints_the_contract_json(tmp_path: Path, mag_data: tuple[np.ndarray, object]) -> None:
    raw, truth = mag_data
    t = np.arange(len(raw))[:, None]
    csv = _write(tmp_path / "m.csv", "t,X Y,x,y,z,temp", np.hstack([t, t, raw, t]))
    done = _run(
        "--sensor", "mag", str(csv), "--reference", "48", "--model", "full", "--kappa", "2.5"
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert set(out) == KEYS
    assert (out["sensor"], out["model"], out["method"], out["reference"]) == (
        "mag",
        "full",
        "robust",
        48.0,
    )
    K, b = np.array(out["scale"]), np.array(out["bias"])
    assert K.shape == (3, 3) and b.shape == (3,)
    assert np.allclose(K, truth.K, atol=5e-3) and np.allclose(b, truth.b, atol=0.3)  # type: ignore[attr-defined]
    calibrated = (raw + b) @ K.T
    assert np.median(np.linalg.norm(calibrated, axis=1)) == pytest.approx(48.0, rel=2e-3)
    q = out["quality"]
    assert q["kappa"] == 2.5 and q["n_samples"] == 600 and "weights" not in q
    assert 0.05 < q["outlier_fraction"] < 0.15
    assert set(q["standard_errors"]) == {
        "k_xx",
        "k_yy",
        "k_zz",
        "k_xy",
        "k_xz",
        "k_yz",
        "b_x",
        "b_y",
        "b_z",
    }


def test_accel_defaults_to_standard_gravity(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    raw = sphere_set(random_model(rng, "diagonal", 9.80665), 9.80665, 100, 0.01, rng).raw
    done = _run(
        "--sensor", "accel", str(_write(tmp_path / "a.csv", "x,y,z", raw)), "--method", "lm"
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["reference"] == 9.80665 and out["method"] == "lm" and out["model"] == "diagonal"


def _bad(tmp_path: Path, name: str, text: str | None, *extra: str) -> str:
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    done = _run("--sensor", "accel", str(path), *extra)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr
    return lines[0]


def test_each_bad_input_exits_2_with_one_line(tmp_path: Path) -> None:
    assert "not found" in _bad(tmp_path, "missing.csv", None)
    assert "no column(s) z" in _bad(tmp_path, "noz.csv", "x,y,w\n1,2,3\n")
    assert "line 3, column y" in _bad(tmp_path, "text.csv", "x,y,z\n1,2,3\n1,abc,3\n")
    assert "too_few_points" in _bad(tmp_path, "few.csv", "x,y,z\n1,2,3\n4,5,6\n")
    assert "more than once" in _bad(tmp_path, "dup.csv", "x,y,z,Z\n1,2,3,4\n")
    assert "empty" in _bad(tmp_path, "empty.csv", "")
    plane = "x,y,z\n" + "\n".join(
        f"{np.cos(a):.6f},{np.sin(a):.6f},0.5" for a in np.linspace(0, 6, 50)
    )
    assert "insufficient_pose_diversity" in _bad(tmp_path, "plane.csv", plane)
    assert "nan" in _bad(tmp_path, "nan.csv", "x,y,z\n1,2,nan\n").lower()
    rows = "x,y,z\n" + "\n".join("1,2,3" for _ in range(10))
    assert "--reference" in _bad(tmp_path, "ref.csv", rows, "--reference", "-3")


def test_a_bad_cell_deep_in_a_large_file_names_its_line(tmp_path: Path) -> None:
    # numpy's parser refuses the file; the row-by-row reader must then find the line.
    rng = np.random.default_rng(10)
    rows = [",".join(f"{v:.6f}" for v in row) for row in rng.normal(size=(5000, 3))]
    bad = list(rows)
    bad[3999] = bad[3999].rsplit(",", 1)[0] + ",1.2.3"  # line 4001: header is line 1
    assert _bad(tmp_path, "cell.csv", "x,y,z\n" + "\n".join(bad)) == (
        f"icocal fit: {tmp_path / 'cell.csv'}: line 4001, column z: '1.2.3' is not a number"
    )
    short = list(rows)
    short[2499] = short[2499].rsplit(",", 1)[0]  # line 2501 lacks its z cell
    assert "line 2501, column z: '' is not a number" in _bad(
        tmp_path, "short.csv", "x,y,z\n" + "\n".join(short)
    )
    infinite = list(rows)
    infinite[4799] = "inf" + infinite[4799][infinite[4799].index(",") :]
    assert "line 4801, column x: 'inf' is not finite" in _bad(
        tmp_path, "inf.csv", "x,y,z\n" + "\n".join(infinite)
    )


# Files the fast path takes or hands on: reordered and extra columns, CRLF, blank
# and blank-cell lines, quoted commas in an unused column, a BOM and padded cells.
# (header, one row); {0} {1} {2} are x y z.
LAYOUTS = {
    "plain": ("x,y,z\n", "{0},{1},{2}\n"),
    "reordered": ("Z , x,Y\n", "{2},{0},{1}\n"),
    "extra columns": ("t,x,y,z,note\n", "0,{0},{1},{2},ok\n"),
    "crlf": ("x,y,z\r\n", "{0},{1},{2}\r\n"),
    "blank lines": ("x,y,z\n", "\n{0},{1},{2}\n  \n,,\n"),
    # Split at the quoted comma, x would read 7 and no cell would fail: the guard matters.
    "quoted comma": ("note,t,x,y,z\n", '"a, b",7,{0},{1},{2}\n'),
    "bom and padding": ("\ufeffx,y,z\n", " {0} ,\t{1},{2} \n"),
}


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_the_fast_reader_returns_what_the_row_reader_returns(tmp_path: Path, layout: str) -> None:
    rng = np.random.default_rng(11)
    values = rng.normal(scale=40.0, size=(200, 3))
    header, row = LAYOUTS[layout]
    # repr gives the shortest string that round-trips: any parsing difference shows.
    text = header + "".join(row.format(*map(repr, v)) for v in values.tolist())
    path = tmp_path / "in.csv"
    path.write_bytes(text.encode("utf-8"))
    fast = read_xyz_csv(path)
    assert np.array_equal(fast, values)
    assert np.array_equal(fast, _parse_rows(path, path.read_bytes().decode("utf-8-sig")))


def test_python_float_syntax_numpy_refuses_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "underscore.csv"
    path.write_text("x,y,z\n1_000,2,3\n4,5,6\n")
    assert read_xyz_csv(path).tolist() == [[1000.0, 2.0, 3.0], [4.0, 5.0, 6.0]]


# Modules `icocal fit` must not load: the web stack, the store, the settings
# machinery and the daemon (issue 12), and the driver and simulated bench.
FORBIDDEN = (
    "fastapi",
    "starlette",
    "uvicorn",
    "sqlalchemy",
    "alembic",
    "pydantic",
    "pydantic_settings",
    "icocal.settings",
    "icocal.api",
    "icocal.store",
    "icocal.daemon",
    "icocal.hardware",
)

_LOADED_AFTER_MAIN = """
import json, sys
from icocal.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def test_fit_loads_no_web_store_or_settings_module(tmp_path: Path) -> None:
    rng = np.random.default_rng(12)
    raw = sphere_set(random_model(rng, "diagonal", 9.80665), 9.80665, 20, 0.01, rng).raw
    csv = _write(tmp_path / "a.csv", "x,y,z", raw)
    done = subprocess.run(
        [sys.executable, "-c", _LOADED_AFTER_MAIN, "fit", "--sensor", "accel", str(csv)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    fit_line, loaded_line = done.stdout.strip().splitlines()
    loaded = json.loads(loaded_line)
    assert loaded["code"] == 0, done.stderr
    assert set(json.loads(fit_line)) == KEYS
    modules = loaded["modules"]
    assert "icocal.cli.fit" in modules and "numpy" in modules  # the probe saw the fit
    heavy = [m for m in modules if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]
    assert heavy == []


def test_help_and_version_still_cover_every_command() -> None:
    helped = subprocess.run(
        [sys.executable, "-m", "icocal", "--help"], capture_output=True, text=True, check=True
    )
    for command in ("fit", "reference", "scan", "serve", "token"):
        # A long name gets its help on the next line.
        assert f"    {command} " in helped.stdout or f"    {command}\n" in helped.stdout
    version = subprocess.run(
        [sys.executable, "-m", "icocal", "--version"], capture_output=True, text=True, check=True
    )
    assert version.stdout.startswith("icocal ") and version.stderr == ""
