"""Figures of a scan, laid out like the paper's Fig. 4.

(a) the 3D path of the probe and the desired path, (b) the probe and the desired path in the
current image with the visibility rectangle, (c) the camera displacement in F_c0, (d) the
tracking errors over the steps, with the initial positioning shaded. matplotlib is imported
here only, so that a scan without ``--out`` never pays for it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from octscan.scan.result import ScanResult


def write_figures(result: ScanResult, out_dir: Path) -> list[Path]:
    """Write the PNG figures of ``result`` into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = result.scenario
    col = result.column
    steps = col("step")
    mode = col("mode")
    written: list[Path] = []

    fig = plt.figure(figsize=(13, 10))
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    path = sc.path_surface_mm
    ax3.plot(path[:, 0], path[:, 1], path[:, 2], "r-", lw=1.5, label="desired path (surface)")
    t = np.column_stack([col("t_x_mm"), col("t_y_mm"), col("t_z_mm")])
    n = np.column_stack([col("n_x"), col("n_y"), col("n_z")])
    ax3.plot(t[:, 0], t[:, 1], t[:, 2], "b-", lw=0.8, label="probe lens")
    for i in range(0, len(t), 4):
        seg = np.vstack([t[i] - 8.0 * n[i], t[i]])
        ax3.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="tab:blue", lw=0.5, alpha=0.6)
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax3.invert_zaxis()
    ax3.set_title("(a) probe and desired path in F_c0")
    ax3.legend(loc="upper left", fontsize=8)

    axi = fig.add_subplot(2, 2, 2)
    u0, v0, u1, v1 = sc.controller.visibility_rect_px
    axi.add_patch(
        plt.Rectangle(
            (u0, v0), u1 - u0, v1 - v0, fill=False, ec="red", lw=1.5,
            label="visibility rectangle (current image)",
        )
    )  # fmt: skip
    drawn = np.array([sc.camera.project(p) for p in sc.path_axis_mm])
    probe_c0 = np.array([sc.camera.project(p) for p in t]) if len(t) else np.zeros((0, 2))
    axi.plot(drawn[:, 0], drawn[:, 1], "-", color="0.6", lw=3, label="desired path, F_c0 image")
    axi.plot(probe_c0[:, 0], probe_c0[:, 1], "b-", lw=0.8, label="probe, F_c0 image")
    axi.plot(col("s_u_px"), col("s_v_px"), ":", color="tab:purple", lw=0.8,
             label="probe, current image")  # fmt: skip
    axi.set_xlim(0, sc.camera.width_px)
    axi.set_ylim(sc.camera.height_px, 0)
    axi.set_aspect("equal")
    axi.set_xlabel("u [px]")
    axi.set_ylabel("v [px]")
    axi.set_title("(b) image positions (F_c0: the initial, virtual camera)")
    axi.legend(loc="lower right", fontsize=8)

    axc = fig.add_subplot(2, 2, 3)
    axc.plot(steps, col("true_qx_mm"), label="q_x")
    axc.plot(steps, col("true_qy_mm"), label="q_y")
    axc.set_xlabel("step")
    axc.set_ylabel("camera displacement [mm]")
    axc.set_title("(c) camera position in F_c0")
    axc.legend(fontsize=8)
    axc.grid(alpha=0.3)

    axe = fig.add_subplot(2, 2, 4)
    positioning = mode == "positioning"
    axe.fill_between(
        steps,
        0,
        1,
        where=positioning,
        transform=axe.get_xaxis_transform(),
        color="0.9",
        label="positioning",
    )
    axe.plot(steps, 10.0 * col("orientation_err"), label="10 x orientation |n.m|")
    axe.plot(steps, col("image_err_px"), label="image [px]")
    axe.plot(steps, col("depth_err_mm"), label="depth [mm]")
    axe.plot(steps, col("err3d_mm"), label="3D [mm]")
    axe.set_yscale("symlog", linthresh=0.1)
    axe.set_xlabel("step")
    axe.set_title("(d) tracking errors (after each step's motion)")
    axe.legend(fontsize=8)
    axe.grid(alpha=0.3)
    fig.tight_layout()
    target = out_dir / "scan.png"
    fig.savefig(target, dpi=110)
    plt.close(fig)
    written.append(target)
    return written
