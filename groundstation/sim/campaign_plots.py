"""PNG figures of one campaign run: trajectory vs reference, per-axis error with the tube bounds,
inputs with their limits (matplotlib, Agg backend chosen when called, never at import)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.edges.mcap_log import read_log


def plot_run(log_path: Path, png_path: Path, u_max_mps2: float = 3.5) -> Path:
    """Three panels for one run; returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = read_log(log_path)
    refs = log.topic("/reference")
    t = np.array([r["mission_t_s"] for r in refs])
    sel = t >= 0.0
    p_ref = np.array([r["p_world_m"] for r in refs])[sel]
    t_ref = np.array([r["t_s"] for r in refs])[sel]
    t = t[sel]
    pose_topic = next(k for k in log.messages if k.startswith("/mocap/"))
    poses = log.topic(pose_topic)
    tp = np.array([m["t_s"] for m in poses])
    pp = np.array([[m["pose"]["position"][k] for k in "xyz"] for m in poses])
    p = np.column_stack([np.interp(t_ref, tp, pp[:, i]) for i in range(3)])
    err = p - p_ref
    sp = log.topic("/control/setpoint")
    ts = np.array([m["t_s"] for m in sp])
    u = np.array([m["a_world_mps2"] for m in sp])
    tube = log.topic("/control/tube")
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].plot(p_ref[:, 0], p_ref[:, 1], "k--", lw=1, label="reference")
    ax[0].plot(p[:, 0], p[:, 1], lw=1.2, label="measured")
    ax[0].set_xlabel("x [m]")
    ax[0].set_ylabel("y [m]")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].legend(loc="best", fontsize=8)
    ax[0].set_title("trajectory (top view)")
    for i, name in enumerate("xyz"):
        ax[1].plot(t, err[:, i], lw=1, label=f"e_{name}")
    if tube:
        hw = np.array([m["halfwidth_m"] for m in tube])
        tt = np.array([m["t_s"] for m in tube]) - (t_ref[0] - t[0])
        ax[1].plot(tt, hw[:, 0], "r:", lw=1, label="+/- tube S (x)")
        ax[1].plot(tt, -hw[:, 0], "r:", lw=1)
    ax[1].set_xlabel("mission time [s]")
    ax[1].set_ylabel("position error [m]")
    ax[1].legend(loc="best", fontsize=8)
    ax[1].set_title("per-axis error")
    ts_m = ts - (t_ref[0] - t[0])
    for i, name in enumerate("xyz"):
        ax[2].plot(ts_m, u[:, i], lw=1, label=f"u_{name}")
    ax[2].axhline(u_max_mps2, color="k", ls="--", lw=0.8, label="|u| limit")
    ax[2].axhline(-u_max_mps2, color="k", ls="--", lw=0.8)
    ax[2].set_xlim(left=0.0)
    ax[2].set_xlabel("mission time [s]")
    ax[2].set_ylabel("input u [m/s^2]")
    ax[2].legend(loc="best", fontsize=8)
    ax[2].set_title("inputs")
    meta = (
        log.metadata.get("mission", {}).get("name", ""),
        log.metadata.get("controller", {}).get("name", ""),
    )
    fig.suptitle(f"{meta[0]} with {meta[1]}")
    fig.tight_layout()
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=90)
    plt.close(fig)
    return png_path
