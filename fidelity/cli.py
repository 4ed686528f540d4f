"""Command-line commands of the ``marsopnav.fidelity`` stage, added to the main app by ``marsopnav/cli.py``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to the top-level ``marsopnav`` app."""

    @app.command("twin")
    def twin(
        image: Path = typer.Argument(
            ..., help="The real frame: a headerless Bayer .raw (the camera's size and bit depth) or a PNG/TIFF."
        ),
        camera: str = typer.Option("vmc", "--camera", help="Camera preset (renderer/presets/NAME.toml with [camera])."),
        epoch: str = typer.Option(..., "--epoch", help="Capture time, ISO 8601 UTC (e.g. 2015-04-12T03:53:54)."),
        out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory (created if needed)."),
        spp: int = typer.Option(16, "--spp", help="Samples per pixel of the twin's render."),
        seed: int = typer.Option(0, "--seed", help="Seed of the render and the sensor noise."),
        model: Optional[Path] = typer.Option(
            None, "--model", help="ONNX CNN model for the CNN method (default: the shipped one)."
        ),
        heldout: Optional[Path] = typer.Option(
            None, "--heldout", help="A dataset of renders (e.g. the vmc-sim2real job): the methods' errors on it too."
        ),
        set_: list[str] = typer.Option(
            [], "--set", help="Override a render key of the preset, e.g. --set scene.photometry=lambert (repeatable)."
        ),
    ):
        """Rebuild a real frame's geometry from the image alone, render its twin through the camera preset, refine
        pose and camera, and write real/twin/side-by-side/difference images, the measurement figures and
        twin.json."""
        from marsopnav.cli import out, run_guarded

        def run():
            from marsopnav.scenes.ephemeris import parse_utc
            from marsopnav.scenes.errors import UserInputError

            from .realism import IOU_THRESHOLD
            from .report import make_twin

            if not image.is_file():
                raise UserInputError(f"IMAGE {image}: no such file")
            if spp < 1:
                raise UserInputError(f"--spp {spp}: must be >= 1")
            parse_utc(epoch)
            if heldout is not None and not (heldout / "manifest.json").is_file():
                raise UserInputError(f"--heldout {heldout}: not a dataset (no manifest.json)")
            rec = make_twin(
                image,
                camera,
                epoch,
                out_dir,
                set_,
                spp=spp,
                seed=seed,
                model_path=str(model) if model else None,
                heldout=heldout,
            )
            p = rec["pose"]
            lat = p["sub_spacecraft_lat_deg"]
            c = rec["limb_circle_px"]
            out.print(
                f"twin of {image.name}: range {p['range_km']:.0f} km, phase {p['phase_deg']:.1f} deg, "
                f"sub-spacecraft {p['sub_spacecraft_lon_deg']:.1f} E {abs(lat):.1f} {'N' if lat >= 0 else 'S'}; "
                f"limb circle ({c['center_x_px']:.2f}, {c['center_y_px']:.2f}) r {c['radius_px']:.2f} px"
            )
            r = rec["residuals"]
            out.print(
                f"  residual twin - real: {r['twin_minus_real_rms_dn']:.1f} DN rms "
                f"({r['twin_minus_real_rms_dn_lit']:.1f} "
                f"on the lit disk); lit-region IoU {rec['lit_region_iou_by_threshold'][IOU_THRESHOLD]:.3f} at "
                f"{100 * float(IOU_THRESHOLD):.0f} % "
                f"({rec['lit_region_iou']:.3f} at 25 %); {rec['seconds_total']:.0f} s"
            )
            cam = rec["camera_fitted"]
            out.print(
                f"  twin sites at the ADC's top code {cam['twin_saturated_fraction']:.2%}, "
                f"with a full well {cam['twin_well_full_sites']}"
            )
            out.print(f"  {out_dir / 'twin.json'}")

        run_guarded(run)

    @app.command("fit-camera")
    def fit_camera_cmd(
        twin_json: Path = typer.Argument(..., help="twin.json written by marsopnav twin (its pose is held)."),
        camera: str = typer.Option("vmc", "--camera", help="Camera preset whose properties are fitted."),
        out_file: Path = typer.Option(..., "--out", "-o", help="JSON file for the fit (the valley scan too)."),
        contrasts: str = typer.Option(
            "0.35,0.42,0.5", "--contrasts", help="Map contrasts rendered (comma-separated), the best one refined."
        ),
        valley_gammas: str = typer.Option(
            "", "--valley", help="Response-curve exponents to scan with the rest refitted, e.g. 1.0,1.3,1.6,1.9."
        ),
        evaluations: int = typer.Option(120, "--evaluations", help="Nelder-Mead evaluations per run."),
        set_: list[str] = typer.Option([], "--set", help="Override a render key of the preset (repeatable)."),
    ):
        """Fit the camera's response curve, PSF core, halo fraction, veiling glare, white balance and the map's
        contrast jointly to the real frame of a twin (issue 14's targets as the cost), and write them as JSON."""
        from marsopnav.cli import out, run_guarded

        def run():
            import json

            from marsopnav.scenes.errors import UserInputError

            from .camera_fit import CameraFitOptions, fit_camera, valley, write_fit

            if not twin_json.is_file():
                raise UserInputError(f"TWIN_JSON {twin_json}: no such file")

            def floats(text, what):
                try:
                    return tuple(float(x) for x in text.split(",") if x.strip())
                except ValueError:
                    raise UserInputError(f"{what} {text!r}: expected comma-separated numbers") from None

            options = CameraFitOptions(contrast_grid=floats(contrasts, "--contrasts"), max_evaluations=evaluations)
            fit = fit_camera(json.loads(twin_json.read_text()), camera, set_, options, log=out.print)
            if valley_gammas:
                fit["valley"] = valley(fit, floats(valley_gammas, "--valley"), options)
                for row in fit["valley"]:
                    p = row["properties"]
                    out.print(
                        f"  gamma {p['response_gamma']:.2f}: cost {row['cost']:.2f}, sigma {p['psf_sigma_px']:.2f} px, "
                        f"halo {p['halo_fraction']:.3f}, veil {p['veiling_glare']:.4f}"
                    )
            out_file.parent.mkdir(parents=True, exist_ok=True)
            write_fit(out_file, fit)
            out.print(f"best (cost {fit['cost']:.2f}): " + " ".join(fit["overrides"]))
            out.print(f"  {out_file}")

        run_guarded(run)

    @app.command("fit-haze")
    def fit_haze_cmd(
        twin_json: Path = typer.Argument(..., help="twin.json written by marsopnav twin (its pose is held)."),
        camera: str = typer.Option("vmc", "--camera", help="Camera preset refitted at each optical depth."),
        out_file: Path = typer.Option(..., "--out", "-o", help="JSON file for the fit."),
        depths: str = typer.Option(
            "0,0.01,0.02,0.05", "--depths", help="Haze optical depths (comma-separated), each with its surface refit."
        ),
        roughness: str = typer.Option(
            "", "--roughness", help="Surface roughnesses to hold, deg (comma-separated; default: fitted with the rest)."
        ),
        contrast: Optional[float] = typer.Option(
            None,
            "--contrast",
            help="Map contrast held (default: the camera fit's, vmc-sim2real.toml [scene].albedo_map_contrast).",
        ),
        evaluations: int = typer.Option(120, "--evaluations", help="Nelder-Mead evaluations per camera fit."),
        set_: list[str] = typer.Option([], "--set", help="Override a render key of the preset (repeatable)."),
    ):
        """Fit the single-scatter haze's optical depth to the real frame of a twin: at each depth the surface law
        refitted under the haze to keep Mallama's phase curve, the camera refitted, issue 14's targets as the
        cost; write every depth's result as JSON."""
        from marsopnav.cli import out, run_guarded

        def run():
            import json

            from marsopnav.scenes.errors import UserInputError

            from .camera_fit import CameraFitOptions, check_optical_depths, check_twin_record, fit_haze

            if not twin_json.is_file():
                raise UserInputError(f"TWIN_JSON {twin_json}: no such file")
            try:
                record = json.loads(twin_json.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as e:
                raise UserInputError(f"TWIN_JSON {twin_json}: not JSON ({e})") from None
            check_twin_record(record, f"TWIN_JSON {twin_json}")
            try:
                taus = [float(x) for x in depths.split(",") if x.strip()]
            except ValueError:
                raise UserInputError(f"--depths {depths!r}: expected comma-separated numbers") from None
            taus = check_optical_depths(taus, f"--depths {depths!r}:")
            try:
                held = tuple(float(x) for x in roughness.split(",") if x.strip()) or (None,)
            except ValueError:
                raise UserInputError(f"--roughness {roughness!r}: expected comma-separated numbers") from None
            if any(h is not None and not (math.isfinite(h) and 0.0 <= h <= 45.0) for h in held):
                raise UserInputError(f"--roughness {roughness!r}: each must be finite and within 0-45 deg")
            from . import REAL_FRAME_MAP_CONTRAST

            map_contrast = REAL_FRAME_MAP_CONTRAST if contrast is None else contrast
            if not (math.isfinite(map_contrast) and map_contrast > 0):
                raise UserInputError(f"--contrast {map_contrast!r}: expected a finite number > 0")
            if evaluations < 1:
                raise UserInputError(f"--evaluations {evaluations}: expected at least 1")
            options = CameraFitOptions(contrast_grid=(map_contrast,), max_evaluations=evaluations)
            fit = fit_haze(record, taus, camera, set_, options, out.print, held)
            out_file.parent.mkdir(parents=True, exist_ok=True)
            out_file.write_text(json.dumps(fit, indent=1, default=float))
            kept = fit["best_keeping_mallama_numpy"]
            out.print(
                f"best tau {fit['best']['optical_depth']:g} (cost {fit['best']['cost']:.2f}); keeping Mallama in the "
                "NumPy curve (without the map; check the pick rendered, validate's phase_curve_real_frame_scene): "
                + (f"tau {kept['optical_depth']:g} (cost {kept['cost']:.2f})" if kept else "none")
            )
            out.print(f"  {out_file}")

        run_guarded(run)

    @app.command("fit-law")
    def fit_law_cmd(
        twin_json: Path = typer.Argument(..., help="twin.json written by marsopnav twin (its pose is held)."),
        report: Path = typer.Option(
            ...,
            "--report",
            help="validate's report.json rendered with the start scene (its phase_curve_real_frame_scene residuals).",
        ),
        out_file: Path = typer.Option(..., "--out", "-o", help="JSON file for the fit."),
        camera: str = typer.Option("vmc", "--camera", help="Camera preset (held but for --camera-free)."),
        free: str = typer.Option("b,c,roughness_deg,b0,h", "--free", help="Hapke parameters fitted (comma-separated)."),
        camera_free: str = typer.Option(
            "", "--camera-free", help="Camera properties fitted with the law (e.g. response_gamma,halo_fraction)."
        ),
        evaluations: int = typer.Option(150, "--evaluations", help="Nelder-Mead evaluations."),
        map_free: bool = typer.Option(
            True,
            "--map-free/--no-map-free",
            help="Also hold the law's map-free NumPy phase curve within Mallama's aims (the rendered check's map "
            "residual is one sub-observer longitude's).",
        ),
        set_: list[str] = typer.Option(
            [], "--set", help="Override a render key (repeatable; default scene: validate's REAL_FRAME_SCENE)."
        ),
    ):
        """Fit the twin scene's Hapke law to the real frame's resolved photometry (issue 14's targets, the twin's
        render relit per pixel), jointly with a surrogate of validate's rendered phase-curve check; write the
        start's and the best law's numbers as JSON."""
        from marsopnav.cli import out, run_guarded

        def run():
            import json

            from marsopnav.scenes.errors import UserInputError

            from .camera_fit import check_twin_record
            from .law_fit import fit_law, rendered_check_of_report, report_scene_sets, require_same_scene
            from .validate import REAL_FRAME_SCENE

            def read(path, what):
                if not path.is_file():
                    raise UserInputError(f"{what} {path}: no such file")
                try:
                    return json.loads(path.read_text())
                except (json.JSONDecodeError, UnicodeDecodeError) as e:
                    raise UserInputError(f"{what} {path}: not JSON ({e})") from None

            record = read(twin_json, "TWIN_JSON")
            check_twin_record(record, f"TWIN_JSON {twin_json}")
            data = read(report, "--report")
            check = rendered_check_of_report(data, f"--report {report}")
            start_sets = [*REAL_FRAME_SCENE, *set_]
            require_same_scene(report_scene_sets(check), start_sets, f"--report {report}")
            if evaluations < 10:
                raise UserInputError(f"--evaluations {evaluations}: expected at least 10")
            names = tuple(x.strip() for x in free.split(",") if x.strip())
            cam = tuple(x.strip() for x in camera_free.split(",") if x.strip())
            fit = fit_law(
                record,
                check["details"]["residual_mag"],
                camera,
                start_sets,
                names,
                cam,
                evaluations,
                log=out.print,
                map_free=map_free,
            )
            fit.pop("_relit")
            out_file.parent.mkdir(parents=True, exist_ok=True)
            out_file.write_text(json.dumps(fit, indent=1, default=float))
            for key in ("start", "best"):
                r = fit[key]
                out.print(
                    f"{key}: {r['law']} {r['camera']}: cost {r['cost']:.3f} (+ {r['penalty']:.3f}), Sun line "
                    f"{r['sun_line_shape_rms']:.4f}, IoU {r['lit_iou']:.4f}, Mallama surrogate "
                    f"{r['mallama_surrogate_rms_mag'][0]:.3f} / {r['mallama_surrogate_rms_mag'][1]:.3f} mag, "
                    f"map-free NumPy {r['mallama_numpy_rms_mag'][0]:.3f} / {r['mallama_numpy_rms_mag'][1]:.3f} mag"
                )
            out.print(f"  {out_file}")

        run_guarded(run)

    @app.command("validate")
    def validate(
        out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory for report.md and its figures."),
        quick: bool = typer.Option(False, "--quick", help="A reduced run (under a minute; no twin)."),
        model: Optional[Path] = typer.Option(
            None, "--model", help="ONNX CNN model for the twin's CNN method (default: the shipped one)."
        ),
        heldout: Optional[Path] = typer.Option(
            None, "--heldout", help="A dataset of renders (e.g. the vmc-sim2real job): the methods' errors on it too."
        ),
    ):
        """Re-run the project's fidelity checks and write DIR/report.md; exits 1 when a check fails."""
        from marsopnav.cli import out, run_guarded

        def run():
            from marsopnav.scenes.errors import UserInputError

            from .validate import run_checks, write_report

            if heldout is not None and not (heldout / "manifest.json").is_file():
                raise UserInputError(f"--heldout {heldout}: not a dataset (no manifest.json)")
            if model is not None and not model.is_file():
                raise UserInputError(f"--model {model}: no such file")

            def show(c):
                colour = {"pass": "green", "fail": "red", "skipped": "yellow", "reported": "cyan"}[c.status]
                out.print(
                    f"[{colour}]{c.status:>7}[/] {c.name}: {c.value} (target: {c.target}; {c.seconds:.1f} s)",
                    highlight=False,
                )

            checks = run_checks(out_dir, quick, show, heldout, str(model) if model else None)
            path = write_report(out_dir, checks, quick)
            out.print(f"report: {path}")
            if any(c.status == "fail" for c in checks):
                raise typer.Exit(1)

        run_guarded(run)
