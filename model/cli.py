"""Command-line commands of the ``marsopnav.model`` stage, added to the main app by ``marsopnav/cli.py``:
``train``, ``export-model``, ``predict`` and ``evaluate``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

#: A headerless ``.raw`` frame of a known camera, recognised by its size in bytes: (name, width, height, bit depth).
KNOWN_RAW_CAMERAS = {640 * 480: ("Mars Express VMC (8-bit Bayer mosaic)", 640, 480, 8)}
IMAGE_SUFFIXES = (".png", ".exr", ".raw", ".tif", ".tiff")


def read_input_image(path: Path):
    """A raw image file as the model takes it: PNG / TIFF (8 or 16 bit, grey or colour as R, G, B), a
    single-channel or R, G, B EXR, or the headerless ``.raw`` of a camera in :data:`KNOWN_RAW_CAMERAS`."""
    import numpy as np

    from .errors import ModelFileError

    suffix = path.suffix.lower()
    if suffix == ".raw":
        size = path.stat().st_size
        if size not in KNOWN_RAW_CAMERAS:
            known = ", ".join(f"{n} ({w} x {h}, {b} bit: {s} bytes)" for s, (n, w, h, b) in KNOWN_RAW_CAMERAS.items())
            raise ModelFileError(f"{path}: {size} bytes is no known camera's raw frame (known: {known})")
        _, w, h, bits = KNOWN_RAW_CAMERAS[size]
        return np.fromfile(path, dtype=np.uint8 if bits <= 8 else "<u2").reshape(h, w)
    if suffix == ".exr":
        from marsopnav.renderer.imageio import read_exr

        return read_exr(path)
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ModelFileError(f"{path}: not an image OpenCV can read")
    if image.ndim == 3:
        image = image[:, :, 2::-1] if image.shape[2] >= 3 else image[:, :, 0]  # BGR(A) -> RGB
    return image


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the top-level ``marsopnav`` app."""

    @app.command("train")
    def train_cmd(
        data_dirs: list[Path] = typer.Argument(..., help="Dataset directories written by `marsopnav render`."),
        out_dir: Path = typer.Option(..., "--out", "-o", help="Run directory: checkpoints, metrics, model.onnx, card."),
        model: str = typer.Option("marsnet-lite", "--model", help="marsnet-lite (CPU-sized) or marsnet (the paper's)."),
        epochs: int = typer.Option(40, "--epochs", help="Epochs (the paper: 40)."),
        batch: int = typer.Option(14, "--batch", help="Batch size (the paper: 14)."),
        lr: float = typer.Option(1e-3, "--lr", help="Adam's initial learning rate."),
        val_fraction: float = typer.Option(0.1, "--val-fraction", help="Fraction of the episodes held for validation."),
        seed: int = typer.Option(0, "--seed", help="Seed of the split, the shuffling, the augmentation, the weights."),
        device: str = typer.Option("auto", "--device", help="auto, cpu or cuda."),
        workers: Optional[int] = typer.Option(None, "--workers", help="CPU threads for torch (default: torch's)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
        allow_incomplete: bool = typer.Option(
            False, "--allow-incomplete", help="Accept a dataset whose render job is unfinished (its shards so far)."
        ),
        init: Optional[Path] = typer.Option(
            None, "--init", help="Start from this checkpoint's weights (with --epochs 0: calibrate and export them)."
        ),
        fixed_black: bool = typer.Option(
            False,
            "--fixed-black",
            help="Normalise with the shards' fixed black level instead of each image's own (estimate_black = False).",
        ),
        blocks_per_stage: Optional[str] = typer.Option(
            None,
            "--blocks-per-stage",
            help="ResNet blocks of each stage, comma-separated (one per width), instead of the preset's; with --init "
            "from a model with more blocks, its first blocks of each stage are kept.",
        ),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    ):
        """Train MarsNet on shards (Adam, Huber + variance NLL, split by episode), calibrate its sigmas, export ONNX."""
        from marsopnav.cli import run_guarded

        def go():
            from .errors import ModelConfigError
            from .train import TrainOptions, train

            overrides = {"estimate_black": False} if fixed_black else {}
            if blocks_per_stage is not None:
                try:
                    overrides["blocks_per_stage"] = tuple(int(v) for v in blocks_per_stage.split(","))
                except ValueError:
                    raise ModelConfigError(
                        f"train --blocks-per-stage {blocks_per_stage!r}: expected integers separated by commas"
                    ) from None
            opts = TrainOptions(
                data_dirs=tuple(str(d) for d in data_dirs),
                out_dir=str(out_dir),
                model=model,
                epochs=epochs,
                batch=batch,
                lr=lr,
                val_fraction=val_fraction,
                seed=seed,
                device=device,
                workers=workers,
                resume=resume,
                allow_incomplete=allow_incomplete,
                progress=not quiet,
                init=None if init is None else str(init),
                model_overrides=overrides,
            )
            result = train(opts)
            m = result.card["final_metrics"]["val_rmse_px"]
            typer.echo(
                f"run {result.out_dir}: validation RMSE x {m['center_x_px']:.3f}, y {m['center_y_px']:.3f}, "
                f"r {m['radius_px']:.3f} px; model {result.out_dir / 'model.onnx'}"
            )

        run_guarded(go)

    @app.command("export-model")
    def export_model_cmd(
        checkpoint: Path = typer.Argument(..., help="A trained checkpoint (a run's model.pt)."),
        out_dir: Path = typer.Option(
            ..., "--out", "-o", help="Directory for model.onnx, model-int8.onnx, model.pt, card."
        ),
        data_dirs: list[Path] = typer.Option(
            ..., "--data", help="Training-like dataset(s): the int8 calibration and the parity frames (repeatable)."
        ),
        card: Optional[Path] = typer.Option(None, "--card", help="Model card to copy (default: the checkpoint's)."),
        frames: int = typer.Option(
            200,
            "--calibration-frames",
            help="At most this many --data frames, spread over them: the int8 calibration, its grading, the parity.",
        ),
    ):
        """Export a run's final model.pt to ONNX (and int8) without training: the three-engine parity check included
        (a failure exits 1). Training checkpoints (checkpoints/*.pt, saved before the calibration) are refused."""
        from marsopnav.cli import run_guarded

        def go():
            from .export import export_checkpoint

            export_checkpoint(checkpoint, out_dir, data_dirs, card, say=typer.echo, frames=frames)
            typer.echo(f"model {out_dir / 'model.onnx'}")

        run_guarded(go)

    @app.command("predict")
    def predict_cmd(
        input_path: Path = typer.Argument(
            ..., help="An image (PNG, EXR, TIFF, a known camera's .raw) or a dataset directory."
        ),
        model: Optional[Path] = typer.Option(None, "--model", help="ONNX model or run directory (default: shipped)."),
        engine: str = typer.Option("onnxruntime", "--engine", help="onnxruntime, opencv or torch."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON (one object per image) instead of a table."),
        out_file: Optional[Path] = typer.Option(None, "--out", help="Write the predictions to a Parquet file."),
    ):
        """Predict the CAD circle (centre, radius, px) and its one-sigma uncertainty for an image or a dataset."""
        from marsopnav.cli import run_guarded

        def go():
            import json
            import time

            from .errors import ModelConfigError
            from .evaluate import predict_dataset
            from .inference import load_predictor

            if out_file is not None and out_file.suffix.lower() != ".parquet":
                raise ModelConfigError(f"predict --out {out_file}: expected a .parquet file name")
            predictor = load_predictor(model, engine=engine)
            if input_path.is_dir():
                pred = predict_dataset(predictor, input_path, valid_only=False)
                pred.pop("skipped_invalid")
                keys = [
                    "sample_id",
                    "valid",
                    "center_x_px",
                    "center_y_px",
                    "radius_px",
                    "sigma_center_x_px",
                    "sigma_center_y_px",
                    "sigma_radius_px",
                    "latency_ms",
                ]
                rows = [{k: pred[k][i].item() for k in keys} for i in range(len(pred["sample_id"]))]
            elif input_path.is_file():
                if input_path.suffix.lower() not in IMAGE_SUFFIXES:
                    raise ModelConfigError(
                        f"predict {input_path}: expected an image ({', '.join(IMAGE_SUFFIXES)}) or a dataset directory"
                    )
                image = read_input_image(input_path)
                x = predictor.as_input(image)
                predictor.predict_raw(x)  # the first call allocates; time the second
                t0 = time.perf_counter()
                p = predictor.predict(image)
                ms = (time.perf_counter() - t0) * 1e3
                rows = [{"file": str(input_path), **{k: float(v[0]) for k, v in p.items()}, "latency_ms": ms}]
            else:
                raise ModelConfigError(f"predict {input_path}: no such file or directory")
            for r in rows:
                r["engine"] = predictor.engine
            if out_file is not None:
                import pyarrow as pa
                import pyarrow.parquet as pq

                from marsopnav.renderer.imageio import atomic_path

                out_file.parent.mkdir(parents=True, exist_ok=True)
                with atomic_path(out_file) as tmp:
                    pq.write_table(pa.Table.from_pylist(rows), tmp)
                typer.echo(f"wrote {len(rows)} prediction(s) to {out_file}")
            elif as_json:
                typer.echo(json.dumps(rows if len(rows) > 1 or input_path.is_dir() else rows[0], indent=1))
            else:
                for r in rows:
                    name = r.get("file", r.get("sample_id"))
                    typer.echo(
                        f"{name}: centre ({r['center_x_px']:.2f} +- {r['sigma_center_x_px']:.2f}, "
                        f"{r['center_y_px']:.2f} +- {r['sigma_center_y_px']:.2f}) px, radius "
                        f"{r['radius_px']:.2f} +- {r['sigma_radius_px']:.2f} px  [{r['engine']}, "
                        f"{r['latency_ms']:.2f} ms]"
                    )

        run_guarded(go)

    @app.command("evaluate")
    def evaluate_cmd(
        data_dir: Path = typer.Argument(..., help="A dataset directory written by `marsopnav render`."),
        model: Optional[Path] = typer.Option(None, "--model", help="ONNX model or run directory (default: shipped)."),
        report: Path = typer.Option(..., "--report", help="Directory for report.json, summary.md and plots."),
        engine: str = typer.Option("onnxruntime", "--engine", help="onnxruntime, opencv or torch."),
    ):
        """Errors (RMSE, median, p95; binned by range, phase and each noise parameter) and sigma calibration."""
        from marsopnav.cli import run_guarded

        def go():
            from .evaluate import evaluate, summary_markdown

            result = evaluate(data_dir, model, report, engine=engine)
            typer.echo(summary_markdown(result).split("\n## ")[0].rstrip())
            typer.echo(f"report written to {report}")

        run_guarded(go)
