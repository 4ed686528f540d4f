"""Issue 14's realism targets on the twin of a real frame: each number real and twin side by side, its target, pass
or fail.

:func:`realism_table` reads a twin record (``twin.json``, :func:`marsopnav.fidelity.report.make_twin`), whose
numbers :mod:`marsopnav.fidelity.measure` computed on the real frame and on its twin with the same masks and scans,
and returns one row per target. The targets are issue 14's ("Targets, on the real frame, with the fitted ``vmc``
presets and the default scene plus the fitted map contrast and haze"):

* albedo detail: the band-pass rms of the normalised disk within a factor 1.3 of the real;
* the lit limb's 10-90 % width within 20 %, and the halo (the light outside the limb, as a fraction of the disk's
  level) within 20 % in each ring of :data:`marsopnav.fidelity.measure.HALO_RINGS_PX`, the far ring (> 80 px)
  included;
* the Sun-line profile's shape: rms of twin - real (each normalised at its maximum, over -0.95 .. 0.95 R) at most
  0.03; its two summary numbers (brightness at 0.9 R over the centre's, and the light past the terminator at
  -0.7 R, which the shape rms includes) are reported beside it;
* R/G and B/G over the disk (the mosaic's own sites) within 5 %;
* the lit-region IoU at least 0.98, the lit region being the pixels above 10 % of the way from the sky's level to
  the disk's (:func:`marsopnav.fidelity.measure.lit_mask`): the threshold of the issue's own 0.98 (the first twin's
  IoU was 0.977 at 10 % and 0.921 at 25 %, README of commit 645973f); the 25 % region's edge lies on the
  terminator's shading slope, so its IoU measures the Sun-line shape again, and it is reported beside it.

:func:`methods_table` gathers part 4 of issue 10 (each measurement method's centre and radius errors on the real
frame, its twin and held-out renders, and the sim-to-real gap) from the same record.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: Band-pass detail: twin / real within [1 / f, f].
DETAIL_FACTOR = 1.3
#: Edge width and each halo ring: |twin / real - 1| at most this.
EDGE_HALO_TOLERANCE = 0.20
#: Sun-line shape rms (twin - real, profiles normalised at their maximum), at most.
SUN_LINE_RMS_MAX = 0.03
#: R/G and B/G: |twin / real - 1| at most.
COLOUR_TOLERANCE = 0.05
#: Lit-region IoU at least, at the lit-mask threshold (a key of the record's ``lit_region_iou_by_threshold``).
IOU_MIN = 0.98
IOU_THRESHOLD = "0.10"


@dataclass
class Row:
    """One realism number: ``real`` and ``twin`` values (None where one has no meaning), the ``target`` as text,
    ``error`` (the quantity the target bounds), ``passed`` (None: reported, no target)."""

    name: str
    quantity: str
    real: float | None
    twin: float | None
    target: str
    error: str
    passed: bool | None

    def as_dict(self) -> dict:
        return asdict(self)


def _rel(twin: float, real: float) -> float:
    return float(twin / real - 1.0) if real not in (0, None) and np.isfinite(real) else float("nan")


def _within(x: float, tol: float) -> bool:
    return bool(np.isfinite(x) and abs(x) <= tol)


def realism_table(record: dict) -> list[Row]:
    """The rows of the module docstring from a twin record."""
    rows = []
    d = record["albedo_detail"]
    real, twin = d["band_pass_rms_real"], d["band_pass_rms_twin"]
    ratio = twin / real if real > 0 else float("nan")
    rows.append(
        Row(
            "detail",
            "albedo detail, band-pass rms of the normalised disk",
            real,
            twin,
            f"twin / real in [1/{DETAIL_FACTOR}, {DETAIL_FACTOR}]",
            f"x {ratio:.2f}",
            bool(np.isfinite(ratio) and 1 / DETAIL_FACTOR <= ratio <= DETAIL_FACTOR),
        )
    )
    e = record["edge_spread"]
    real, twin = e["real"]["width_10_90_px_median"], e["twin"]["width_10_90_px_median"]
    rel = _rel(twin, real)
    rows.append(
        Row(
            "edge_width",
            "lit-limb 10-90 % width, px",
            real,
            twin,
            f"within {100 * EDGE_HALO_TOLERANCE:.0f} %",
            f"{100 * rel:+.1f} %",
            _within(rel, EDGE_HALO_TOLERANCE),
        )
    )
    halo_r, halo_t = record["background"]["real"]["halo_fraction"], record["background"]["twin"]["halo_fraction"]
    for ring in halo_r:
        real, twin = halo_r[ring], halo_t.get(ring)
        rel = _rel(twin, real) if real is not None and twin is not None else float("nan")
        rows.append(
            Row(
                f"halo_{ring}",
                f"light {ring} px outside the limb, fraction of the disk",
                real,
                twin,
                f"within {100 * EDGE_HALO_TOLERANCE:.0f} %",
                f"{100 * rel:+.0f} %",
                _within(rel, EDGE_HALO_TOLERANCE),
            )
        )
    s = record["sun_line"]
    shape = s["shape_rms_twin_minus_real"]
    rows.append(
        Row(
            "sun_line_shape",
            "Sun-line profile, rms of twin - real (normalised at the maximum, abs(x) <= 0.95 R)",
            None,
            shape,
            f"<= {SUN_LINE_RMS_MAX}",
            f"{shape:.3f}",
            bool(np.isfinite(shape) and shape <= SUN_LINE_RMS_MAX),
        )
    )
    for key, what in (
        ("ratio_0p9_to_centre", "Sun line: I(0.9 R) / I(centre)"),
        ("past_terminator_m0p7", "Sun line: light past the terminator, I(-0.7 R) / maximum"),
    ):
        real, twin = s["real"][key], s["twin_hapke"][key]
        rows.append(
            Row(f"sun_line_{key}", what, real, twin, "(in the shape rms)", f"{100 * _rel(twin, real):+.0f} %", None)
        )
    c = record["colour"]
    for key, what in (("r_over_g", "R/G"), ("b_over_g", "B/G")):
        site = f"{key}_sites"
        use = site if site in c["real"] and site in c["twin"] else key
        real, twin = c["real"][use], c["twin"][use]
        rel = _rel(twin, real)
        rows.append(
            Row(
                key,
                f"{what} over the disk ({'mosaic sites' if use == site else 'demosaiced'})",
                real,
                twin,
                f"within {100 * COLOUR_TOLERANCE:.0f} %",
                f"{100 * rel:+.1f} %",
                _within(rel, COLOUR_TOLERANCE),
            )
        )
    by = record.get("lit_region_iou_by_threshold", {})
    if IOU_THRESHOLD in by:
        iou, threshold = by[IOU_THRESHOLD], f"{100 * float(IOU_THRESHOLD):.0f} % threshold"
    else:  # an older twin.json, with the 25 % value only
        iou, threshold = record["lit_region_iou"], "25 % threshold, an older record"
    rows.append(
        Row(
            "lit_iou",
            f"lit-region IoU ({threshold})",
            None,
            iou,
            f">= {IOU_MIN}",
            f"{iou:.3f}",
            bool(iou >= IOU_MIN),
        )
    )
    if "0.25" in by and IOU_THRESHOLD != "0.25":
        rows.append(
            Row(
                "lit_iou_25",
                "lit-region IoU (25 % threshold)",
                None,
                by["0.25"],
                "(reported)",
                f"{by['0.25']:.3f}",
                None,
            )
        )
    return rows


METHODS = ("hough_basilisk", "hough_tuned", "limb", "cnn")


def methods_table(record: dict) -> list[dict]:
    """Per measurement method: centre error and radius error (px) on the real frame and on its twin (against the
    truth estimate, ``record["truth_estimate"]``), the median centre and absolute radius errors on held-out renders
    (against their labels; when the record has them), and the sim-to-real gap (real - held-out; real - twin)."""
    out = []
    held = (record.get("heldout") or {}).get("summary", {})
    for name in METHODS:
        row = {"method": name}
        for side in ("real", "twin"):
            e = record["method_errors"][side].get(name, {"error": "not run"})
            row[side] = (
                {"error": e["error"]}
                if "error" in e
                else {"center_error_px": e["center_error_px"], "radius_error_px": e["radius_error_px"]}
            )
        h = held.get(name)
        if h is not None:
            row["heldout"] = {
                "n": h["n"],
                "failures": h["failures"],
                "center_error_px_median": h["center_error_px_median"],
                "radius_error_px_median_abs": h["radius_error_px_median_abs"],
            }
        row["gap_vs_twin"] = record.get("sim_to_real_gap_px", {}).get(name)
        row["gap_vs_heldout"] = record.get("sim_to_real_gap_vs_heldout_px", {}).get(name)
        out.append(row)
    return out


def _fmt(x, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def methods_markdown(rows: list[dict]) -> list[str]:
    """The methods table as Markdown lines (px; "centre / radius")."""

    def pair(d, c="center_error_px", r="radius_error_px"):
        if d is None:
            return "-"
        if "error" in d:
            return f"fails ({d['error'][:60]})"
        return f"{_fmt(d[c])} / {d[r]:+.2f}" if r == "radius_error_px" else f"{_fmt(d[c])} / {_fmt(d[r])}"

    lines = [
        "| method | real frame: centre / radius error px | twin | held-out renders: median centre / abs radius "
        "(n, failures) | gap real - held-out | gap real - twin |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        h = r.get("heldout")
        held = "-" if h is None else f"{pair(h, 'center_error_px_median', 'radius_error_px_median_abs')} "
        held += "" if h is None else f"({h['n']}, {h['failures']})"
        lines.append(
            f"| {r['method']} | {pair(r['real'])} | {pair(r['twin'])} | {held} | "
            f"{pair(r['gap_vs_heldout'], 'center_gap_px', 'radius_gap_px')} | "
            f"{pair(r['gap_vs_twin'], 'center_gap_px', 'radius_gap_px')} |"
        )
    return lines


def realism_markdown(rows: list[Row]) -> list[str]:
    """The realism rows as a Markdown table, real and twin side by side."""
    mark = {True: "PASS", False: "**FAIL**", None: "(reported)"}
    lines = ["| quantity | real | twin | difference | target | result |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r.quantity} | {_fmt(r.real, 4)} | {_fmt(r.twin, 4)} | {r.error} | {r.target} | {mark[r.passed]} |"
        )
    return lines
