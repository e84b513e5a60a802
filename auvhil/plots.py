"""Figures of a run, in the layout of the paper's Figs. 14-21 and 24-27 (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def obstacle_mesh(center, axes, exponents, n: int = 24):
    """Wireframe of the superquadric of eq. (13): the sphere's parametrisation raised to signed
    powers 1/p, 1/q, 1/r, so spheres, cylinders, cones and cuboids all draw as themselves."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2))

    def signed_power(x, p):
        return np.sign(x) * np.abs(x) ** (1.0 / p)

    return (center[0] + axes[0] * signed_power(np.cos(u) * np.sin(v), exponents[0]),
            center[1] + axes[1] * signed_power(np.sin(u) * np.sin(v), exponents[1]),
            center[2] + axes[2] * signed_power(np.cos(v), exponents[2]))


def plot_run(trace: dict, obstacles_at, out_dir: str | Path, title: str, thrust_limit_n: float) -> list[Path]:
    """Four PNGs: 3-D path, position/attitude, velocities, thrusts. Returns their paths.

    `obstacles_at(t)` gives the ObstacleSnapshot at time t (moving obstacles are drawn at
    their start and as their tracks).
    """
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t, x, ref, thrust = trace["time_s"], trace["x"], trace["reference_m"], trace["thrust_n"]
    files = []

    fig = plt.figure(figsize=(8, 6))
    ax = fig.add_subplot(projection="3d")
    snap0 = obstacles_at(0.0)
    for k in range(snap0.count):
        ax.plot_wireframe(*obstacle_mesh(snap0.centers_m[k], snap0.axes_m[k], snap0.exponents[k]),
                          color="grey", alpha=0.35, lw=0.5)
        if np.any(snap0.velocities_mps[k]):
            track = np.array([obstacles_at(float(s)).centers_m[k] for s in t[::10]])
            ax.plot(track[:, 0], track[:, 1], track[:, 2], ":", color="grey")
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "--", color="tab:red", label="reference")
    ax.plot(x[:, 0], x[:, 1], x[:, 2], color="tab:blue", label="vehicle")
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_zlabel("z down (m)")
    span = np.ptp(np.vstack([x[:, 0:3], ref, snap0.centers_m]) if snap0.count else x[:, 0:3], axis=0)
    ax.set_box_aspect(np.maximum(span, 0.2 * np.max(span)))
    ax.invert_zaxis()
    ax.set_title(title)
    ax.legend()
    files.append(_save(fig, out / "path3d.png", plt))

    for name, cols, labels, units in (
        ("position", (0, 1, 2, 3, 4, 5), ("N", "E", "D", "phi", "theta", "psi"), ("m", "rad")),
        ("velocity", (6, 7, 8, 9, 10, 11), ("u", "v", "w", "p", "q", "r"), ("m/s", "rad/s")),
    ):
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for half, ax in enumerate(axes):
            for j in range(3):
                ax.plot(t, x[:, cols[3 * half + j]], label=labels[3 * half + j])
            ax.set_xlabel("time (s)")
            ax.set_ylabel(units[half])
            ax.grid(alpha=0.3)
            ax.legend()
        fig.suptitle(f"{title}: {name}")
        files.append(_save(fig, out / f"{name}.png", plt))

    fig, ax = plt.subplots(figsize=(11, 4))
    for i in range(thrust.shape[1]):
        ax.plot(t, thrust[:, i], lw=0.8, label=f"T{i + 1}")
    for sign in (1, -1):
        ax.axhline(sign * thrust_limit_n, color="k", ls="--", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("thrust (N)")
    ax.set_title(f"{title}: thruster forces")
    ax.legend(ncol=8, fontsize=7)
    ax.grid(alpha=0.3)
    files.append(_save(fig, out / "thrust.png", plt))
    return files


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
