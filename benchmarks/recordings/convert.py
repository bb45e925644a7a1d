"""Rebuild the stored recordings from their source repositories (run once, by hand).

Run: python -m benchmarks.recordings.convert MIRROR_DIR
where MIRROR_DIR holds bare clones named owner+name/repo (as the library's fetch
leaves them). Each source file is read at the commit named in RECORDINGS' README
row, its x, y, z columns kept, every ``stride``-th sample kept (time order is
preserved), and written as ``x,y,z`` rows of integers under a ``#`` header that
names the source. The data are facts; this converter is the project's own.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Source:
    name: str  # the stored file, without .csv
    repo: str  # owner/name
    commit: str
    path: str
    license: str
    sensor: str
    units: str
    skip_rows: int  # header lines of the source file
    delimiter: str | None  # None: whitespace
    stride: int  # keep every stride-th sample
    note: str


SOURCES = (
    Source(
        "ak8963_jremington_mag",
        "jremington/MPU-9250-AHRS",
        "694ad77a4c1128aff9315cf8e70e85f5d82e33f5",
        "examples/mag.txt",
        "MIT",
        "MPU-9250's AK8963 magnetometer",
        "raw counts (resolution not stated)",
        0,
        None,
        1,
        "all 301 samples, slowly hand-turned (docs/instructions of that repository)",
    ),
    Source(
        "mpu9250_jremington_accel",
        "jremington/MPU-9250-AHRS",
        "694ad77a4c1128aff9315cf8e70e85f5d82e33f5",
        "examples/acc.txt",
        "MIT",
        "MPU-9250 accelerometer",
        "raw counts (16384 LSB/g at +-2 g)",
        0,
        None,
        1,
        "all 301 samples, the same recording as ak8963_jremington_mag",
    ),
    Source(
        "jremington_calibrate3_mag",
        "jremington/MPU-9250-AHRS",
        "694ad77a4c1128aff9315cf8e70e85f5d82e33f5",
        "examples/mag3_raw.csv",
        "MIT",
        "3-axis magnetometer (model not stated; example input of calibrate3.py)",
        "raw counts",
        0,
        ",",
        1,
        "all 541 samples",
    ),
    Source(
        "qmc5883l_suarez_filtered",
        "tomisuarez2/MagnetometerCalibration",
        "eb93f820ffc06155579b7d86928795915eef714a",
        "calibration data/filtered_raw_data.csv",
        "MIT",
        "QMC5883L (GY-273 module), +-2 G range, 50 Hz",
        "raw counts (12000 LSB/G at +-2 G, QMC5883L datasheet)",
        3,
        ",",
        10,
        "every 10th of 22745 samples (5 Hz) of a 7.6 min calibration recording; the source's"
        " two lines of parameters and column header dropped",
    ),
    Source(
        "qmc5883l_suarez_noisy",
        "tomisuarez2/MagnetometerCalibration",
        "eb93f820ffc06155579b7d86928795915eef714a",
        "calibration data/noisy_raw_data.csv",
        "MIT",
        "QMC5883L (GY-273 module), +-2 G range, 50 Hz",
        "raw counts (12000 LSB/G at +-2 G, QMC5883L datasheet)",
        3,
        ",",
        10,
        "every 10th of 22743 samples (5 Hz); a second, noisier calibration recording"
        " (its own samples, not the first with noise added: integer counts,"
        " uncorrelated with the first)",
    ),
    Source(
        "bazhin_mag_out",
        "aleksandrbazhin/ellipsoid_fit_python",
        "bfab4ce68244529640496f466a4374ef15748275",
        "mag_out.txt",
        "MIT",
        "3-axis magnetometer (model not stated; the repository's example input)",
        "raw counts",
        0,
        None,
        1,
        "all 347 samples",
    ),
    Source(
        "planar_bugplus_163745",
        "bugplus/magnetic-tools",
        "0c957a524be1440fcd181ebfdcb47002feda6b4c",
        "application/calib_20250714_163745/raw.csv",
        "MIT",
        "3-axis magnetometer (model not stated), compass turned about its vertical",
        "raw counts",
        1,
        ",",
        2,
        "every 2nd of 2260 samples; columns mag_x, mag_y, mag_z kept (pitch, roll"
        " dropped); nearly planar: covariance eigenvalue ratio 0.002",
    ),
    Source(
        "planar_bugplus_210053",
        "bugplus/magnetic-tools",
        "0c957a524be1440fcd181ebfdcb47002feda6b4c",
        "application/calib_20250714_210053/raw.csv",
        "MIT",
        "3-axis magnetometer (model not stated), compass turned about its vertical",
        "raw counts",
        1,
        ",",
        1,
        "all 505 samples; columns mag_x, mag_y, mag_z kept (pitch, roll dropped);"
        " the most tilted of that repository's recordings, ratio 0.008 (limit 0.01)",
    ),
)


def _source_rows(mirrors: Path, src: Source) -> list[tuple[int, int, int]]:
    git_dir = mirrors / src.repo.replace("/", "+") / "repo"
    text = subprocess.run(
        ["git", "-C", str(git_dir), "show", f"{src.commit}:{src.path}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    rows = []
    for line in text.splitlines()[src.skip_rows :]:
        if not line.strip():
            continue
        fields = line.split(src.delimiter) if src.delimiter else line.split()
        x, y, z = (round(float(f)) for f in fields[:3])
        rows.append((x, y, z))
    return rows[:: src.stride]


def main(argv: list[str]) -> int:
    mirrors = Path(argv[0])
    for src in SOURCES:
        rows = _source_rows(mirrors, src)
        header = [
            f"# source: https://github.com/{src.repo} {src.path} at {src.commit}",
            f"# license: {src.license}; sensor: {src.sensor}; units: {src.units}",
            f"# done: {src.note}",
            "x,y,z",
        ]
        body = [f"{x},{y},{z}" for x, y, z in rows]
        (HERE / f"{src.name}.csv").write_text("\n".join(header + body) + "\n")
        print(f"{src.name}: {len(rows)} samples")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
