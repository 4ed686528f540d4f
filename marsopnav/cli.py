"""The ``marsopnav`` command line."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

from marsopnav import __version__
from marsopnav.scenes.errors import MarsOpNavError, UserInputError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,  # plain help: "[sensor]" stays a word, not a markup tag
    help="marsopnav: physically based Mars images and labels for optical navigation.",
    context_settings={"help_option_names": ["-h", "--help"]},
)
err = Console(stderr=True, soft_wrap=True)  # one message, one line: never wrapped for a pipe
out = Console(soft_wrap=True)

SET_HELP = "Override a config key with a TOML value, e.g. --set camera.fov_deg=30 (repeatable)."


class UserError(UserInputError):
    """A problem in the user's options: printed without a traceback, exit status 2."""


def _fail(message: str, code: int = 2) -> None:
    err.print(f"[bold red]error:[/] {escape(str(message))}", highlight=False)  # "[sensor]" is a word
    raise typer.Exit(code)


def run_guarded(fn, interrupted: str = "interrupted"):
    """Run ``fn`` turning the project's errors into one clear line and their exit status: any
    :class:`MarsOpNavError` exits with its ``exit_code`` (2: the user's input, 1: data on disk, 3: the machine);
    Ctrl-C prints ``interrupted`` and exits 130."""
    from pydantic import ValidationError

    from marsopnav.renderer.config_load import format_validation_error

    try:
        return fn()
    except MarsOpNavError as exc:
        _fail(str(exc), exc.exit_code)
    except ValidationError as exc:
        _fail(format_validation_error(exc), 2)
    except OSError as exc:
        _fail(f"{exc.filename or ''} {exc.strerror or exc}".strip(), 1)
    except KeyboardInterrupt:
        err.print(interrupted, highlight=False, markup=False)
        raise typer.Exit(130) from None


def version_callback(value: bool):
    if value:
        out.print(f"marsopnav {__version__}")
        raise typer.Exit()


@app.callback()
def main_callback(
    version: bool = typer.Option(
        False, "--version", callback=version_callback, is_eager=True, help="Print the version."
    ),
):
    """Render labelled Mars images in physical units, build datasets, train and evaluate navigation."""
    warnings.showwarning = _show_warning


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Python warnings as one line each (``warning: ...``), without the source line that raised them."""
    err.print(f"[yellow]warning:[/] {escape(str(message))}", highlight=False)


def _prepare_out_dir(path: Path) -> Path:
    """``--out``, checked before anything is made (:func:`marsopnav.api.check_output_directory`), then created."""
    from marsopnav.api import OutputDirectoryError, check_output_directory

    check_output_directory(path, "--out")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputDirectoryError(f"--out {path} cannot be created: {exc.strerror or exc}") from None
    return path


@app.command("render-image")
def render_image(
    config: Optional[Path] = typer.Argument(
        None, help="TOML config; omitted: the embedded default (the paper's camera on its reference orbit)."
    ),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory (created if needed)."),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
):
    """Render one image: DIR/radiance.exr, DIR/electrons_per_s.exr, DIR/raw.png (the sensor's DN image),
    DIR/preview.png, DIR/labels.json."""

    def go():
        from marsopnav.api import render_image as render

        frame = render(config, set_, out=out_dir, out_option="--out")
        lab = frame.labels
        height, width = frame.electrons_per_s.shape[:2]
        centre = "none" if lab["center_x_px"] is None else f"({lab['center_x_px']:.2f}, {lab['center_y_px']:.2f}) px"
        radius = "none" if lab["radius_px"] is None else f"{lab['radius_px']:.2f} px"
        out.print(
            f"rendered {width}x{height} with {frame.variant} in {frame.render_time_s:.2f} s: range "
            f"{lab['range_km']:.0f} km, phase {lab['phase_deg']:.1f} deg, CAD centre {centre}, radius {radius}, "
            f"valid={lab['valid']}"
        )
        for p in frame.paths:
            out.print(f"  {p}")

    run_guarded(go)


@app.command("render")
def render_job(
    job: str = typer.Argument(
        ..., help="Job TOML file or preset name (paper-table5, paper-table6, paper-reference, quick)."
    ),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Dataset directory (must be empty unless --resume)."),
    workers: Optional[int] = typer.Option(None, "--workers", "-w", help="Parallel workers (default: one per core)."),
    engine: str = typer.Option("local", "--engine", help="local (spawned process pool) or ray."),
    ray_address: Optional[str] = typer.Option(
        None, "--ray-address", help="Address of a running Ray cluster (default: start a local one)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Complete an interrupted job in DIR (removes partial files)."),
    threads: Optional[int] = typer.Option(
        None, "--threads-per-worker", help="Dr.Jit threads per worker (default: cores / workers)."
    ),
    set_: list[str] = typer.Option(
        [], "--set", help="Override a key, e.g. --set job.episodes=2 --set camera.resolution_px=[128,128]."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
):
    """Render a job (Monte-Carlo orbits, or a trajectory from a file or SPICE kernels) into checksummed Parquet
    shards with a manifest."""

    def go():
        from marsopnav.api import load_job
        from marsopnav.api import render_job as run

        spec = load_job(job, set_)
        j = spec.job
        out.print(f"job {j.name}: {spec.describe()} = {j.n_samples} samples in {j.n_shards} shards -> {out_dir}")
        summary = run(
            spec,
            out_dir,
            workers=workers,
            engine=engine,
            resume=resume,
            ray_address=ray_address,
            threads_per_worker=threads,
            progress=not quiet,
            on_note=lambda m: out.print(f"  {m}"),
        )
        c = summary.counts
        rate = summary.samples_rendered / summary.elapsed_s if summary.elapsed_s > 0 else 0.0
        out.print(
            f"rendered {summary.samples_rendered} samples in {summary.elapsed_s:.1f} s ({rate:.2f} images/s); dataset: "
            f"{c.get('rendered', 0)} samples, {c.get('valid', 0)} valid, {c.get('invalid', 0)} invalid "
            f"({c.get('in_shadow', 0)} in shadow, {c.get('out_of_frame', 0)} out of frame, {c.get('unlit', 0)} unlit), "
            f"{c.get('orbit_redraws', 0)} orbit redraws; complete={summary.complete}"
        )
        out.print(f"  shards and manifest: {summary.directory}")

    run_guarded(
        go,
        interrupted=f"interrupted: the finished shards in {out_dir} are kept; run the same command "
        "with --resume to complete the job",
    )


@app.command("inspect")
def inspect_cmd(
    directory: Path = typer.Argument(..., help="Dataset directory."),
    verify: bool = typer.Option(
        False, "--verify", help="Check every shard's sha256 and page checksums and decode every image."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    contact_sheet: Optional[Path] = typer.Option(
        None, "--contact-sheet", help="Write a PNG grid of samples with their labels drawn."
    ),
    plots: Optional[Path] = typer.Option(None, "--plots", help="Write label histograms (PNG) into this directory."),
):
    """Counts, schema, label ranges and histograms; --verify exits non-zero naming each bad shard."""

    def go():
        import json as _json

        from marsopnav.datasets import inspect as insp
        from marsopnav.datasets.shards import ShardError

        if not directory.is_dir():
            raise UserError(f"{directory} is not a directory")
        problems = insp.verify(directory) if verify else []
        try:
            summary = insp.summarize(directory)
        except ShardError:
            if not problems:
                raise
            summary = None
        if summary is not None:
            if as_json:
                out.print_json(_json.dumps(dict(summary, problems=problems)))
            else:
                _print_summary(summary)
            if contact_sheet is not None:
                out.print(f"contact sheet: {insp.contact_sheet(directory, contact_sheet)}")
            if plots is not None:
                paths = insp.plot_histograms(summary, plots)
                out.print(f"{len(paths)} histograms in {plots}")
        if verify:
            if problems:
                for p in problems:
                    err.print(f"[bold red]bad:[/] {p}", highlight=False)
                raise typer.Exit(1)
            out.print("verify: every shard matches its sha256 and page checksums, and every image decodes")

    run_guarded(go)


def _print_summary(summary: dict) -> None:
    from rich.table import Table

    out.print(
        f"[bold]{summary['directory']}[/]: job {summary['job']} ({summary['job_sha256'][:12]}...), "
        f"{summary['samples_present']}/{summary['samples_expected']} samples in "
        f"{summary['shards_present']}/{summary['shards_expected']} shards, complete={summary['complete']}"
    )
    if summary["shards_missing"]:
        shown = ", ".join(summary["shards_missing"][:5]) + (" ..." if len(summary["shards_missing"]) > 5 else "")
        out.print(f"[bold red]{len(summary['shards_missing'])} shards missing[/]: {shown} (render --resume repairs)")
    if summary["shards_unlisted"]:
        out.print(
            f"ignored {len(summary['shards_unlisted'])} shard files the manifest does not list: "
            f"{', '.join(summary['shards_unlisted'][:5])}"
        )
    c = summary["counts"]
    out.print(
        f"valid {c.get('valid', 0)}, invalid {c.get('invalid', 0)} (in shadow {c.get('in_shadow', 0)}, "
        f"out of frame {c.get('out_of_frame', 0)}, unlit {c.get('unlit', 0)}); orbit redraws "
        f"{c.get('orbit_redraws', 0)}; disk in frame {summary['disk_in_frame']}"
    )
    t = Table(title="labels and drawn parameters")
    for col in ("column", "min", "mean", "max", "histogram (10 bins)"):
        t.add_column(col)
    bars = " ▁▂▃▄▅▆▇█"
    for name, st in summary["columns"].items():
        counts = st["histogram"]["counts"]
        top = max(counts) or 1
        spark = "".join(bars[min(8, int(round(8 * k / top)))] for k in counts)
        t.add_row(name, f"{st['min']:.4g}", f"{st['mean']:.4g}", f"{st['max']:.4g}", spark)
    out.print(t)
    out.print(f"{len(summary['schema'])} columns: {', '.join(summary['schema'])}", soft_wrap=True)
    if summary["invalid"]:
        shown = ", ".join(f"{x['sample_id']} ({x['reason']})" for x in summary["invalid"][:20])
        more = "" if len(summary["invalid"]) <= 20 else f" and {len(summary['invalid']) - 20} more"
        out.print(f"invalid samples: {shown}{more}")


@app.command("export")
def export_cmd(
    directory: Path = typer.Argument(..., help="Dataset directory."),
    fmt: str = typer.Option(
        ...,
        "--format",
        "-f",
        help="png (the stored DN images as 8- or 16-bit PNG, with Basilisk's data.csv) or hf (Hugging Face Parquet).",
    ),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Empty output directory."),
):
    """Export a dataset as PNG files with Basilisk's data.csv, or as Hugging Face-style Parquet (written whole or not
    at all: a damaged shard leaves no partial export)."""

    def go():
        from marsopnav.datasets.export import export

        info = export(directory, fmt, out_dir)
        out.print(f"exported to {out_dir}: {info}")

    run_guarded(go)


sensor_app = typer.Typer(help="Characterize a sensor as a lab would (flat frames, EMVA 1288).", no_args_is_help=True)
app.add_typer(sensor_app, name="sensor")


def _load_sensor(path: Path, pixel_pitch_um: float | None):
    """A physical SensorParams from a TOML file with a [sensor] table (or a preset name)."""
    from pydantic import ValidationError

    from marsopnav.config import ConfigError, SensorConfig, format_validation_error, read_toml
    from marsopnav.renderer.sensor import SensorParams, list_presets

    if not path.exists() and str(path) in list_presets():
        table = {"preset": str(path)}
    elif not path.exists():
        raise UserError(f"{path} is neither a sensor TOML file nor a preset; presets: {', '.join(list_presets())}")
    else:
        data = read_toml(path)
        if "sensor" not in data:
            raise UserError(f"{path}: no [sensor] table")
        table = data["sensor"]
    try:
        cfg = SensorConfig.model_validate(table)
        params = cfg.build(pixel_pitch_um=pixel_pitch_um or 5.5)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(path))) from None
    if not isinstance(params, SensorParams):
        raise UserError(
            f'{path}: lab characterization needs a physical sensor (mode = "physical"), not {cfg.resolved_mode!r}'
        )
    return params


@sensor_app.command("flat")
def sensor_flat(
    sensor: Path = typer.Argument(..., help="Sensor TOML file with a [sensor] table, or a preset name."),
    electrons_per_s: float = typer.Option(..., "--electrons-per-s", help="Uniform photo-electron rate per pixel."),
    exposure_s: float = typer.Option(..., "--exposure-s", help="Exposure time, s."),
    frames: int = typer.Option(..., "--frames", help="Number of flat frames."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory (flat_NNN.png, dark_NNN.png)."),
    dark: int = typer.Option(0, "--dark", help="Also take this many dark frames."),
    size: str = typer.Option("128x128", "--size", help="Frame size WxH, px."),
    seed: int = typer.Option(
        0, "--seed", help="Seed of the frames' temporal noise (the fixed pattern comes from sensor.serial)."
    ),
):
    """Simulate flat (uniformly lit) and dark frames, saved as 16-bit PNG, as a lab takes them."""

    def go():
        import numpy as np

        from marsopnav.renderer.emva import simulate_dark_frames, simulate_flat_frames
        from marsopnav.renderer.imageio import write_json, write_png

        try:
            w, h = (int(x) for x in size.lower().split("x"))
        except ValueError:
            raise UserError(f"--size {size!r}: expected WxH, e.g. 128x128") from None
        if electrons_per_s < 0 or exposure_s < 0 or frames < 1 or dark < 0 or w < 2 or h < 2:
            raise UserError("--electrons-per-s and --exposure-s must be >= 0, --frames >= 1, --dark >= 0, size >= 2x2")
        params = _load_sensor(sensor, None)
        target = _prepare_out_dir(out_dir)
        rng = np.random.default_rng(seed)
        flats = simulate_flat_frames(params, electrons_per_s, exposure_s, frames, rng, (h, w))
        for k, f in enumerate(flats):
            write_png(target / f"flat_{k:03d}.png", f)
        if dark:
            for k, f in enumerate(simulate_dark_frames(params, exposure_s, dark, rng, (h, w))):
                write_png(target / f"dark_{k:03d}.png", f)
        import dataclasses

        write_json(
            target / "frames.json",
            {
                "sensor": dataclasses.asdict(params),
                "electrons_per_s": electrons_per_s,
                "exposure_s": exposure_s,
                "flat_frames": frames,
                "dark_frames": dark,
                "size_px": [w, h],
                "seed": seed,
            },
        )
        out.print(
            f"{frames} flat and {dark} dark frames ({w}x{h}, uint16 DN) in {target}; mean flat {flats.mean():.1f} DN"
        )

    run_guarded(go)


@sensor_app.command("emva")
def sensor_emva(
    sensor: Path = typer.Argument(..., help="Sensor TOML file with a [sensor] table, or a preset name."),
    out_dir: Path = typer.Option(
        Path("out/emva"), "--out", "-o", help="Where to write the photon-transfer plot and JSON."
    ),
    size: int = typer.Option(128, "--size", help="Frame size (square), px."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulated measurement."),
):
    """Run the EMVA 1288 linear-model characterization on simulated flats and darks; print configured against
    measured values and write a photon-transfer plot."""

    def go():
        import dataclasses

        import numpy as np
        from rich.table import Table

        from marsopnav.renderer.emva import characterize, comparison_rows, plot_photon_transfer
        from marsopnav.renderer.imageio import write_json

        if not 8 <= size <= 4096:
            raise UserError(f"--size {size}: the square frame must be 8 to 4096 px on a side")
        params = _load_sensor(sensor, None)
        target = _prepare_out_dir(out_dir)
        result = characterize(params, np.random.default_rng(seed), shape=(size, size))
        rows = comparison_rows(result, params)
        t = Table(title=f"EMVA 1288 characterization of {sensor}")
        for c in ("parameter", "configured", "measured", "error %"):
            t.add_column(c)
        for r in rows:
            t.add_row(r["parameter"], f"{r['configured']:.5g}", f"{r['measured']:.5g}", f"{r['error_percent']:+.2f}")
        out.print(t)
        plot = target / "photon_transfer.png"
        plot_photon_transfer(result, plot)
        snr = {"mu_e": np.asarray(result.mu_e).tolist(), "snr": np.asarray(result.snr).tolist()}
        write_json(target / "emva.json", {"sensor": dataclasses.asdict(params), "rows": rows, "snr_curve": snr})
        out.print(f"photon-transfer plot: {plot}\nresults: {target / 'emva.json'}")

    run_guarded(go)


photometry_app = typer.Typer(help="Photometry of rendered Mars against the real planet.", no_args_is_help=True)
app.add_typer(photometry_app, name="photometry")

DEFAULT_PHASES = "0,1,2,5,10,15,20,25,30,35,40,45,50,55,60,65,70,75,80,85,90,95,100,105,110,115,120"


@photometry_app.command("phase-curve")
def phase_curve_cmd(
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory for phase_curve.json and phase_curve.png."),
    law: Optional[str] = typer.Option(
        None, "--law", help="Photometric law (default: the config's, i.e. the fitted Hapke law)."
    ),
    config: Optional[Path] = typer.Option(
        None, "--config", help="Render config whose [scene] to use (default: embedded)."
    ),
    phases: str = typer.Option(
        DEFAULT_PHASES,
        "--phases",
        help="Comma-separated phase angles, deg, 0-180 (Mallama's curve, the reference, covers 0-120).",
    ),
    albedo_map: str = typer.Option("none", "--albedo-map", help="none (the disk mean, as the fit) or viking."),
    resolution: int = typer.Option(128, "--resolution", help="Image size, px."),
    spp: int = typer.Option(64, "--spp", help="Samples per pixel."),
    set_: list[str] = typer.Option([], "--set", help=SET_HELP),
):
    """Render the disk at phases 0-120 deg in V, compare V(1, alpha) with Mallama and Hilton (2018), and the
    geometric albedos in U, B, V, R, I with Mallama et al. (2017)."""

    def go():
        from marsopnav.photometry_report import phase_curve_report

        try:
            alphas = [float(x) for x in phases.split(",") if x.strip()]
        except ValueError:
            raise UserError(f"--phases {phases!r}: expected numbers separated by commas") from None
        if not alphas or min(alphas) < 0 or max(alphas) > 180:
            raise UserError(f"--phases {phases!r}: angles must lie in [0, 180] deg")
        sets = list(set_) + [f"scene.albedo_map={albedo_map}"] + ([f"scene.photometry={law}"] if law else [])
        target = _prepare_out_dir(out_dir)
        report = phase_curve_report(config, sets, alphas, resolution, spp, target)
        out.print(
            f"law {report['law']}: rms {report['rms_0_50_mag']:.4f} mag over 0-50 deg (aim 0.05), "
            f"{report['rms_50_120_mag']:.4f} over 50-120 deg (aim 0.08)"
        )
        for band, g in report["geometric_albedo"].items():
            out.print(f"  {band}: p = {g['rendered']:.4f} (Mallama 2017: {g['mallama']}, {g['error_pct']:+.2f} %)")
        out.print(f"  {target / 'phase_curve.json'}\n  {target / 'phase_curve.png'}")

    run_guarded(go)


# Each later stage keeps its commands beside itself; this file only assembles them.
from marsopnav.fidelity.cli import register as _register_fidelity  # noqa: E402
from marsopnav.model.cli import register as _register_model  # noqa: E402
from marsopnav.nav.cli import register as _register_nav  # noqa: E402

_register_model(app)
_register_nav(app)
_register_fidelity(app)


def main() -> None:
    """Entry point of the ``marsopnav`` script."""
    try:
        app()
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
