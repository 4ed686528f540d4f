"""Command-line commands of the ``marsopnav.nav`` stage, added to the main app by ``marsopnav/cli.py``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the top-level ``marsopnav`` app."""

    @app.command("nav-eval")
    def nav_eval(
        seq_dir: Path = typer.Argument(..., help="A factory dataset with episodes of more than one image."),
        method: str = typer.Option(
            "all", "--method", help="hough, hough-paper, hough-tuned, limb, cnn (comma-separated) or all."
        ),
        runs: int = typer.Option(1, "--runs", help="Filter runs per episode (drawn initial errors and attitude)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the runs' draws."),
        model: Optional[Path] = typer.Option(None, "--model", help="ONNX model for cnn (default: the shipped one)."),
        report: Path = typer.Option(..., "--report", help="Directory for summary.json/.md, estimates.parquet, plots."),
        noise_sf: float = typer.Option(1.0, "--noise-sf", help="Basilisk's noiseSF of the UKF (the paper: 5)."),
        limb_offset_px: Optional[float] = typer.Option(
            None, "--limb-offset-px", help="The limb detector's calibrated edge offset (px)."
        ),
        calibration: Optional[list[Path]] = typer.Option(
            None,
            "--calibration",
            help="Calibrate the limb edge offset and every method's error model on these sequences (other "
            "orbits, known truth, same camera and sensor; e.g. bench/nav-calib-seq-*.toml); repeat the option "
            "to pool several datasets.",
        ),
        limit: Optional[int] = typer.Option(None, "--limit", help="Only the first N images (a quick look)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ):
        """Navigate on rendered sequences with every method side by side; the paper's Table-style numbers."""
        from marsopnav.cli import run_guarded

        def go():
            from rich.console import Console
            from rich.progress import Progress

            from .api import nav_eval as run
            from .report import markdown

            with Progress(console=Console(stderr=True), disable=quiet, transient=True) as bar:

                def progress(stage: str, total: int):
                    task = bar.add_task(stage, total=total)
                    return lambda: bar.advance(task)

                summary = run(
                    seq_dir,
                    report,
                    method=method,
                    runs=runs,
                    seed=seed,
                    model=model,
                    noise_sf=noise_sf,
                    limb_offset_px=limb_offset_px,
                    calibration=calibration or None,
                    limit=limit,
                    progress=progress,
                )
            typer.echo(markdown(summary["methods"], str(seq_dir)))
            typer.echo(f"report written to {report}")

        run_guarded(go)
