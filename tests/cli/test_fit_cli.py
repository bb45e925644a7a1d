"""The `icocal fit` contract, through a real subprocess."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icocal.calibration.synthetic import random_model, sphere_set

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
