"""Render one frame and plot it with its truth labels: the electron image with the CAD circle and the exact limb
ellipse drawn on it, and the sensor's raw image.

    .venv/bin/python examples/render_frame.py --out out/examples/frame.png
    .venv/bin/python examples/render_frame.py my.toml --out frame.png --set camera.fov_deg=30
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Ellipse  # noqa: E402

import marsopnav  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", help="render TOML (default: the embedded default)")
    parser.add_argument("--out", type=Path, default=Path("out/examples/frame.png"), help="plot to write")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = parser.parse_args()

    frame = marsopnav.render_image(args.config, overrides=args.set)
    lab = frame.labels
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 5), constrained_layout=True)
    left.imshow(frame.electrons_per_s, cmap="gray")
    left.set_title(f"electrons per second ({frame.variant}, {frame.render_time_s:.2f} s)")
    if lab["valid"]:
        left.add_patch(
            Circle(
                (lab["center_x_px"], lab["center_y_px"]),
                lab["radius_px"],
                fill=False,
                color="tab:red",
                label="CAD circle (spherical, Basilisk)",
            )
        )
        centre = (lab["ellipse_center_x_px"], lab["ellipse_center_y_px"])
        left.add_patch(
            Ellipse(
                centre,
                2 * lab["ellipse_semi_major_px"],
                2 * lab["ellipse_semi_minor_px"],
                angle=lab["ellipse_angle_deg"],
                fill=False,
                color="tab:cyan",
                linestyle="--",
                label="exact limb (ellipsoid)",
            )
        )
        left.legend(loc="lower right", fontsize=8)
    if frame.raw is not None:
        right.imshow(frame.raw, cmap="gray")
        right.set_title(f"sensor image, {frame.raw.dtype} DN")
    fig.suptitle(f"range {lab['range_km']:.0f} km, phase {lab['phase_deg']:.1f} deg")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(
        f"centre ({lab['center_x_px']:.2f}, {lab['center_y_px']:.2f}) px, radius {lab['radius_px']:.2f} px, "
        f"valid={lab['valid']}; plot: {args.out}"
    )


if __name__ == "__main__":
    main()
