"""Render the documentation's images: the vehicle (MuJoCo, offscreen), the arm geometry and a result plot.

    MUJOCO_GL=egl python docs/make_images.py            # writes docs/images/{vehicle,arm-geometry,tracking}.png
    MUJOCO_GL=egl python docs/make_images.py --quick --out /tmp/img   # the test's smoke run (design model, 6 s)

``vehicle.png`` is the multibody model of the shipped vehicle (the geometry the simulator collides, not a CAD
drawing), its joints set to show what they do: arm 1 tilted (α), arm 2 twisted (β). It needs an OpenGL context
without a display: MuJoCo's ``egl`` (GPU or Mesa) or ``osmesa`` back end, picked with ``MUJOCO_GL``; the script
tries ``egl`` when ``MUJOCO_GL`` is unset. ``arm-geometry.png`` is drawn from the vehicle file (azimuths, spin
senses) with matplotlib, and ``tracking.png`` is ``twisttilt fly``'s tracking plot of the default flight
(composite-40s, 12-input, multibody). Each image is kept under 250 kB (docs assets in the repository).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
LIMIT_BYTES = 250_000


def _projector(lookat, distance: float, azimuth_deg: float, elevation_deg: float, fovy_deg: float, size):
    """Return a function mapping world points (3,) to pixel coordinates (column, row) of MuJoCo's free camera."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    eye = np.asarray(lookat) - distance * forward
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    height, width = size
    f = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)

    def project(p):
        d = np.asarray(p) - eye
        x, y, z = d @ right, d @ up, d @ forward
        return width / 2 + f * x / z, height / 2 - f * y / z

    return project


def render_vehicle(path: Path, *, width: int = 640, height: int = 400) -> Path:
    """Render the multibody model of the shipped vehicle to ``path`` (PNG) with arm numbers and spin senses."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco

    import twisttilt
    from twisttilt.models.multibody.builder import MultibodyOptions, build_spec

    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    spec = build_spec(vehicle, MultibodyOptions(initial_position_m=(0.0, 0.0, 0.45)))
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.82, 0.84, 0.86], rgb2=[0.74, 0.76, 0.78], width=256, height=256)
    spec.add_material(name="grid", textures=["", "grid"], texrepeat=[8, 8])
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], material="grid", contype=0,
                            conaffinity=0)
    spec.worldbody.add_light(pos=[0.5, -0.5, 3.0], dir=[-0.15, 0.15, -1.0], diffuse=[0.7, 0.7, 0.7], castshadow=True)
    spec.worldbody.add_light(pos=[-2.0, 2.0, 2.0], dir=[1.0, -1.0, -0.7], diffuse=[0.35, 0.35, 0.35])
    spec.visual.global_.offwidth, spec.visual.global_.offheight = width, height
    model = spec.compile()
    data = mujoco.MjData(model)
    angles = {"arm1_alpha": np.radians(35.0), "arm2_beta": np.radians(30.0)}
    for name, value in angles.items():
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
    mujoco.mj_forward(model, data)

    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.0, 0.0, 0.45]
    camera.distance, camera.azimuth, camera.elevation = 2.2, -125.0, -40.0
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera)
        image = renderer.render()
    project = _projector(camera.lookat, camera.distance, camera.azimuth, camera.elevation, model.vis.global_.fovy,
                         (height, width))

    fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(image)
    ax.set_axis_off()
    for i, arm in enumerate(vehicle.arms, start=1):
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"arm{i}_rotor")
        u, v = project(data.site_xpos[site] + [0.0, 0.0, 0.12])
        sense = "ccw" if arm.rotor.spin > 0 else "cw"
        ax.annotate(f"arm {i} ({sense})", (u, v), ha="center", va="bottom", fontsize=11, weight="bold",
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.5", "alpha": 0.85})
    origin = np.array([0.0, 0.0, 0.45])
    for axis, label, colour in ((0, "$x_B$", "tab:red"), (1, "$y_B$", "tab:green"), (2, "$z_B$", "tab:blue")):
        tip = origin.copy()
        tip[axis] += 0.35
        (u0, v0), (u1, v1) = project(origin), project(tip)
        ax.annotate("", (u1, v1), (u0, v0), arrowprops={"arrowstyle": "->", "color": colour, "lw": 2})
        ax.text(u1, v1, label, color=colour, fontsize=12, weight="bold")
    ax.text(8, height - 10, "arm 1 tilted by α = 35°, arm 2 twisted by β = 30°", fontsize=10, va="bottom",
            bbox={"fc": "white", "ec": "none", "alpha": 0.8})
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def draw_arm_geometry(path: Path) -> Path:
    """Draw the top view (arm numbering, azimuths, spin senses, B) and one arm's joint chain to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch

    import twisttilt

    vehicle = twisttilt.load_vehicle("twist-tilt-quad")
    fig, (top, side) = plt.subplots(1, 2, figsize=(10, 4.6), gridspec_kw={"width_ratios": [1.1, 1]})

    top.set_title("top view (z_B out of the page)")
    top.add_patch(plt.Rectangle((-0.15, -0.15), 0.3, 0.3, fc="0.85", ec="0.3"))
    for i, arm in enumerate(vehicle.arms, start=1):
        p = np.asarray(arm.p_BA_m, dtype=float)
        top.plot([0, p[0]], [0, p[1]], color="0.3", lw=4, solid_capstyle="round", zorder=1)
        top.add_patch(plt.Circle(p[:2], vehicle.arms[0].rotor.diameter_m / 2, fc="tab:blue", alpha=0.12,
                                 ec="tab:blue"))
        ccw = arm.rotor.spin > 0
        start, end = p[:2] + np.array([0.12, 0.0]), p[:2] + np.array([0.0, 0.12 if ccw else -0.12])
        top.add_patch(FancyArrowPatch(start, end,
                                      connectionstyle=f"arc3,rad={0.4 if ccw else -0.4}", arrowstyle="-|>",
                                      mutation_scale=14, color="tab:purple", lw=1.5))
        azimuth_deg = np.degrees(np.arctan2(p[1], p[0])) % 360
        label_at = p[:2] + np.array([0.42, 0.0] if abs(p[0]) < 0.1 else [0.0, 0.36])
        top.text(*label_at, f"arm {i}\nψ = {azimuth_deg:.0f}°\n"
                 f"{'ccw' if ccw else 'cw'}", ha="center", va="center", fontsize=9)
        # The arm frame A_i: x radial, y tangential.
        radial, tangential = p[:2] / np.linalg.norm(p[:2]), np.array([-p[1], p[0]]) / np.linalg.norm(p[:2])
        base = p[:2] * 0.72
        top.annotate("", base + 0.13 * radial, base, arrowprops={"arrowstyle": "->", "color": "tab:red"})
        top.annotate("", base + 0.13 * tangential, base, arrowprops={"arrowstyle": "->", "color": "tab:green"})
    top.annotate("", (0.3, 0), (0, 0), arrowprops={"arrowstyle": "-|>", "color": "tab:red", "lw": 2})
    top.annotate("", (0, 0.3), (0, 0), arrowprops={"arrowstyle": "-|>", "color": "tab:green", "lw": 2})
    top.text(0.2, 0.04, "x_B", color="tab:red", weight="bold")
    top.text(0.04, 0.24, "y_B", color="tab:green", weight="bold")
    top.text(-1.15, -1.15,
             "small arrows: arm frame A_i (red x radial, green y)\nviolet: propeller spin seen from above",
             fontsize=8)
    top.set_aspect("equal")
    top.set_xlim(-1.2, 1.2)
    top.set_ylim(-1.2, 1.2)
    top.set_xlabel("x_B (m)")
    top.set_ylabel("y_B (m)")

    side.set_title("one arm: tilt α about x_A, then twist β")
    alpha, beta = np.radians(25.0), np.radians(20.0)
    t = np.array([np.sin(beta), -np.sin(alpha) * np.cos(beta), np.cos(alpha) * np.cos(beta)])
    # Seen along x_A (radially inward): y_A to the right, z_A up; β shows as the out-of-plane part t_x.
    side.annotate("", (0.0, 1.0), (0, 0), arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 1.5})
    side.text(0.03, 1.0, "z_A", color="tab:blue")
    side.annotate("", (1.0, 0.0), (0, 0), arrowprops={"arrowstyle": "-|>", "color": "tab:green", "lw": 1.5})
    side.text(1.0, 0.03, "y_A", color="tab:green")
    side.plot(0, 0, "o", color="tab:red", ms=10, mfc="white")
    side.plot(0, 0, ".", color="tab:red", ms=6)
    side.text(-0.95, -0.2, "x_A (radial, out of the page): the α axis", color="tab:red", fontsize=8)
    side.annotate("", (t[1], t[2]), (0, 0), arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 2.5})
    side.text(t[1] - 0.28, t[2] + 0.04, "thrust t", fontsize=10)
    side.text(-0.95, -0.55, "t = R_x(α) R_y(β) ẑ = (sin β, −sin α cos β, cos α cos β)\n"
              "+α tilts the thrust toward −y_A; +β toward +x_A (out of the page)\n"
              "thrust C_p ω² t; drag torque −spin · C_τ ω² t", fontsize=8.5)
    side.set_aspect("equal")
    side.set_xlim(-1.0, 1.2)
    side.set_ylim(-0.7, 1.2)
    side.set_axis_off()
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plot_result(path: Path, *, quick: bool = False) -> Path:
    """Fly the default flight (composite-40s, 12-input, multibody; ``quick``: 6 s of hover on the design model) and
    write its tracking plot to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    from twisttilt.app.commands import run_fly

    with tempfile.TemporaryDirectory() as tmp:
        if quick:
            out = run_fly(scenario="hover", fidelity="design", out=Path(tmp) / "run")
        else:
            out = run_fly(out=Path(tmp) / "run")
        import matplotlib.pyplot as plt

        from twisttilt.analysis.plots import tracking_figure

        fig = tracking_figure({"12-input": out.result.log.to_frame()},
                              f"{out.metrics['scenario']} — 12-input scheme, {out.metrics['fidelity']} model")
        fig.savefig(path, dpi=72)
        plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "images", help="folder for the PNG files")
    parser.add_argument("--quick", action="store_true", help="a short design-model flight for the result plot")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    written = [render_vehicle(args.out / "vehicle.png"), draw_arm_geometry(args.out / "arm-geometry.png"),
               plot_result(args.out / "tracking.png", quick=args.quick)]
    for p in written:
        size = p.stat().st_size
        print(f"wrote {p} ({size / 1000:.0f} kB)")
        if size > LIMIT_BYTES:
            print(f"{p}: {size} bytes, over the {LIMIT_BYTES}-byte limit for documentation images", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
