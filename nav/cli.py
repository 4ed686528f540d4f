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
        method: str = typer.Option("all", "--method", help="hough, hough-tuned, limb, cnn (comma-separated) or all."),
        runs: int = typer.Option(1, "--runs", help="Filter runs per episode (drawn initial errors and attitude)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the runs' draws."),
        model: Optional[Path] = typer.Option(None, "--model", help="ONNX model for cnn (default: the shipped one)."),
        report: Path = typer.Option(..., "--report", help="Directory for summary.json/.md, estimates.parquet, plots."),
        noise_sf: float = typer.Option(1.0, "--noise-sf", help="Basilisk's noiseSF of the UKF (the paper: 5)."),
        limb_offset_px: Optional[float] = typer.Option(None, "--limb-offset-px",
                                                       help="The limb detector's calibrated edge offset (px)."),
        limb_calibration: Optional[Path] = typer.Option(
            None, "--limb-calibration", help="Calibrate the limb edge offset on this dataset (known truth, same camera "
                                             "and sensor, not the evaluated sequence)."),
        limit: Optional[int] = typer.Option(None, "--limit", help="Only the first N images (a quick look)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ):
        """Navigate on rendered sequences with every method side by side; the paper's Table-style numbers."""
        from marsopnav.cli import run_guarded

        def go():
            from dataclasses import replace

            from rich.console import Console
            from rich.progress import Progress

            from .cnn import CNNOptions, load_cnn, model_available
            from .evaluate import EvalOptions, calibrate_limb, evaluate, parse_methods
            from .limb import LimbOptions
            from .report import markdown, write_report
            from .sequences import check_sequences, count_frames, dataset_job, iter_frames
            from .ukf import UKFOptions

            job = check_sequences(seq_dir)
            cnn_ok, cnn_why = model_available(str(model) if model else None)
            methods = parse_methods(method, cnn_ok)
            predictor = load_cnn(CNNOptions(model_path=str(model) if model else None)) if "cnn" in methods else None
            sigma_deg = float(job.get("attitude", {}).get("star_tracker_sigma_deg", 1.0 / 3600.0))
            limb = LimbOptions()
            calibration = None
            if limb_calibration is not None:
                dataset_job(limb_calibration)
                calibration = calibrate_limb(list(iter_frames(limb_calibration)), limb)
                limb = replace(limb, edge_offset_px=calibration["offset_px"],
                               correlation_px=calibration["correlation_px"])
            if limb_offset_px is not None:
                limb = replace(limb, edge_offset_px=limb_offset_px)
            options = EvalOptions(runs=runs, seed=seed, star_tracker_sigma_deg=sigma_deg, limb=limb.check(),
                                  ukf=replace(UKFOptions(), noise_sf=noise_sf)).check()
            n = count_frames(seq_dir) if limit is None else min(limit, count_frames(seq_dir))
            console = Console(stderr=True)
            with Progress(console=console, disable=quiet, transient=True) as bar:
                task = bar.add_task("reading", total=n)
                frames = []
                for f in iter_frames(seq_dir, limit):
                    frames.append(f)
                    bar.advance(task)
                task = bar.add_task(f"measuring ({', '.join(methods)})", total=len(frames))
                evaluation = evaluate(frames, methods, options, predictor, progress=lambda: bar.advance(task))
            extra = {"job": job.get("name"), "runs": runs, "seed": seed, "noise_sf": noise_sf,
                     "limb_edge_offset_px": limb.edge_offset_px, "limb_calibration": calibration,
                     "cnn": "used" if "cnn" in methods else f"skipped: {cnn_why}" if not cnn_ok else "not requested"}
            write_report(evaluation, frames, report, str(seq_dir), extra)
            typer.echo(markdown(evaluation["summary"], str(seq_dir)))
            typer.echo(f"report written to {report}")

        run_guarded(go)
