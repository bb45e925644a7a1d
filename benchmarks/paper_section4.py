"""Reproduce Peng et al. 2022, Section IV: LM against IWLMA on a perturbed magnetometer.

Run: .venv/bin/python benchmarks/paper_section4.py [--seed S]
Prints the LM / paper / robust estimates beside the paper's table and writes
PNG figures like the paper's Figs. 6-9 into benchmarks/out/. The outlier model is
ours (the paper gives none): see icocal.calibration.synthetic.paper_section4.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from icocal.calibration import FitResult, fit
from icocal.calibration import synthetic as syn

OUT = Path(__file__).resolve().parent / "out"
# Peng et al. 2022, Section IV-B: the paper's estimates (s_x, s_y, s_z, b_x, b_y, b_z).
PAPER_LM = (1.0198, 1.0068, 1.1574, -6.2143, 23.4583, -15.5620)
PAPER_IWLMA = (1.1891, 0.9873, 1.1540, -3.9450, 23.0972, -15.9281)


def _row(name: str, values: tuple[float, ...] | np.ndarray, err: str = "") -> str:
    return f"| {name} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {err} |"


def _params(r: FitResult) -> np.ndarray:
    return np.concatenate([np.diag(r.model.K), r.model.b])


def _wire_sphere(ax: plt.Axes, radius: float, colour: str) -> None:
    u, v = np.mgrid[0 : 2 * np.pi : 24j, 0 : np.pi : 12j]
    ax.plot_wireframe(  # type: ignore[attr-defined]
        radius * np.cos(u) * np.sin(v),
        radius * np.sin(u) * np.sin(v),
        radius * np.cos(v),
        color=colour,
        linewidth=0.4,
        alpha=0.6,
    )


def _scatter_figure(data: syn.SyntheticSet, result: FitResult, title: str, path: Path) -> None:
    fig = plt.figure(figsize=(11, 5))
    for k, (points, label) in enumerate(
        [(data.raw, "raw samples (ellipsoid)"), (result.model.apply(data.raw), "calibrated")]
    ):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.scatter(*points[data.inlier].T, s=2, c="tab:blue", label="clean")
        ax.scatter(*points[~data.inlier].T, s=4, c="magenta", label="perturbed region")
        if k == 1:
            _wire_sphere(ax, data.reference, "red")
        ax.set_title(label)
        ax.set_xlabel("x (uT)")
        ax.set_ylabel("y (uT)")
        ax.set_zlabel("z (uT)")  # type: ignore[attr-defined]
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _history_figure(data: syn.SyntheticSet, result: FitResult, title: str, path: Path) -> None:
    steps = result.history
    fig, axes = plt.subplots(2, len(steps), figsize=(3.2 * len(steps), 5.5), squeeze=False)
    idx = np.arange(len(data.raw))
    for col, step in enumerate(steps):
        for row, (values, label) in enumerate(
            [(step.residuals, "eps (uT^2)"), (step.weights, "weight")]
        ):
            ax = axes[row][col]
            ax.scatter(idx[data.inlier], values[data.inlier], s=1, c="tab:blue")
            ax.scatter(idx[~data.inlier], values[~data.inlier], s=2, c="magenta")
            ax.set_title(f"outer iteration {col + 1}: {label}", fontsize=8)
            ax.set_xlabel("sample", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    data = syn.paper_section4(np.random.default_rng(args.seed))
    runs = {
        "LM (ours)": fit(data.raw, sensor="mag", reference=32.0, method="lm", record_history=True),
        "paper IWLMA, kappa 2, 3 iterations (ours)": fit(
            data.raw,
            sensor="mag",
            reference=32.0,
            method="paper",
            max_outer=3,
            record_history=True,
        ),
        "paper IWLMA, until settled (ours)": fit(
            data.raw, sensor="mag", reference=32.0, method="paper", record_history=True
        ),
        "robust (ours)": fit(data.raw, sensor="mag", reference=32.0, record_history=True),
    }
    print(
        f"Peng et al. 2022 Section IV, {len(data.raw)} samples, {int((~data.inlier).sum())} "
        f"perturbed, 2 uT noise, |m| = 32 uT, seed {args.seed}\n"
    )
    print("| method | s_x | s_y | s_z | b_x | b_y | b_z | RMS magnitude err vs truth % |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    print(_row("reference (truth)", np.concatenate([np.diag(syn.PAPER_K), syn.PAPER_B])))
    print(_row("LM, paper's table", PAPER_LM))
    print(_row("IWLMA, paper's table", PAPER_IWLMA))
    for name, r in runs.items():
        err = 100 * syn.magnitude_error_vs_truth(r.model, data.truth, 32.0)
        print(_row(name, _params(r), f"{err:.2f}"))
    OUT.mkdir(parents=True, exist_ok=True)
    _scatter_figure(data, runs["LM (ours)"], "Fig. 6 analogue: plain LM", OUT / "fig6_lm.png")
    _scatter_figure(
        data,
        runs["paper IWLMA, kappa 2, 3 iterations (ours)"],
        "Fig. 7 analogue: IWLMA after 3 iterations",
        OUT / "fig7_iwlma.png",
    )
    _scatter_figure(data, runs["robust (ours)"], "robust default", OUT / "fig7_robust.png")
    _history_figure(
        data,
        runs["paper IWLMA, kappa 2, 3 iterations (ours)"],
        "Figs. 8-9 analogue: IWLMA residuals and weights",
        OUT / "fig8_9_iwlma.png",
    )
    _history_figure(
        data, runs["robust (ours)"], "robust: residuals and weights", OUT / "fig8_9_robust.png"
    )
    print(f"\nfigures written to {OUT}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
