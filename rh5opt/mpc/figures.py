"""The figure of ``rh5opt mpc``: plan vs MPC vs PD tracking.

``mpc_vs_pd``: the base position (x, y, z) of the plan, the MPC run and the PD run; the
base position error of both runs; the solve time of each update (and the 1/rate budget).
Pushes are shaded, falls marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rh5opt.plots.figure_io import new_figure, save_figure


def mpc_figure(result):
    s, log = result.summary, result.log
    pd_log = result.pd.log if result.pd is not None else None
    figure = new_figure(11, 8.5)
    axes = figure.subplots(3, 3, sharex=True)
    for j, axis in enumerate("xyz"):
        ax = axes[0, j]
        ax.plot(log.t, log.q_ref[:, j], "k--", lw=1, label="plan")
        ax.plot(log.t, log.q[:, j], "C0", lw=1.2, label="MPC")
        if pd_log is not None:
            ax.plot(pd_log.t, pd_log.q[:, j], "C3", lw=1, label="PD")
        ax.set_ylabel(f"base {axis} (m)")
        ax = axes[1, j]
        ax.plot(log.t, 1e3 * (log.q[:, j] - log.q_ref[:, j]), "C0", lw=1.2, label="MPC")
        if pd_log is not None:
            ax.plot(pd_log.t, 1e3 * (pd_log.q[:, j] - pd_log.q_ref[:, j]), "C3", lw=1, label="PD")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"base {axis} error (mm)")
    axes[0, 0].legend(fontsize=8)
    updates = s["update_log"][1:]
    ax = axes[2, 0]
    ax.plot([u["t"] for u in updates], [u["solve_time_ms"] for u in updates], "C0.", ms=3)
    ax.axhline(1e3 / s["settings"]["rate_hz"], color="k", lw=0.8, ls=":", label="1/rate")
    ax.set_ylabel("solve time (ms)")
    ax.legend(fontsize=8)
    ax = axes[2, 1]
    ax.plot([u["t"] for u in updates], [u["iterations"] for u in updates], "C0.", ms=3)
    ax.set_ylabel("iterations")
    ax = axes[2, 2]
    ax.plot(log.t[:-1], np.abs(log.tau).max(axis=1), "C0", lw=0.8, label="MPC")
    if pd_log is not None:
        ax.plot(pd_log.t[:-1], np.abs(pd_log.tau).max(axis=1), "C3", lw=0.8, label="PD")
    ax.set_ylabel("max |τ| (N·m)")
    for ax in axes.ravel():
        for p in s["pushes"]:
            ax.axvspan(p["t"], p["t"] + p["duration_s"], color="C1", alpha=0.2)
        if s["fell"]:
            ax.axvline(s["fall_time_s"], color="C0", ls="--", lw=0.8)
        if pd_log is not None and s["pd"]["fell"]:
            ax.axvline(s["pd"]["fall_time_s"], color="C3", ls="--", lw=0.8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    state = f"fell at {s['fall_time_s']:.2f} s" if s["fell"] else "stayed up"
    pd_state = "" if pd_log is None else (
        f"; PD {'fell at %.2f s' % s['pd']['fall_time_s'] if s['pd']['fell'] else 'stayed up'}")
    figure.suptitle(f"{s['case']} in {s['engine']}: MPC {state}{pd_state} (horizon "
                    f"{s['settings']['horizon_s']:g} s, {s['settings']['rate_hz']:.4g} Hz, "
                    f"≤ {s['settings']['max_iter']} it.)")
    return figure


def write_mpc_figures(result, out_dir: Path) -> list[Path]:
    return save_figure(mpc_figure(result), out_dir, "mpc_vs_pd")
