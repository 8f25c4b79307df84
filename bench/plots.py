"""PNG plots of simulation results (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sim import Result

RPM = 30.0 / np.pi


def plot_result(
    result: Result, path: Path, title: str = "", unilateral: bool | None = None
) -> None:
    """Draw speeds, torques, sleeve travel and stage/phase against time into a PNG.

    unilateral: the stage channel holds the unilateral phases 1-7 (ch. 4.3), not the
    bilateral stages 0-6 with sub-states (Table 9.1). None: taken as unilateral if it ever
    reached phase 7, which a failed unilateral engagement does not (pass it then).
    """
    if unilateral is None:
        unilateral = bool(np.any(result.channels["stage"] == 7))
    c = result.channels
    t = c["t"]
    fig, panels = plt.subplots(
        5,
        1,
        sharex=True,
        figsize=(11, 13),
        constrained_layout=True,
        gridspec_kw={"height_ratios": [3, 2, 3, 3, 2]},
    )
    ax = list(panels)
    rig = "t_sensor" in c  # the rig topology: one gear, a torque sensor, a brake
    gears = (1,) if rig else (1, 2, 3)
    ax[0].plot(t, c["w_motor"] * RPM, label="motor", lw=1.0)
    ax[0].plot(t, c["w_sleeve"] * RPM, label="sleeve / output shaft", lw=1.5)
    if rig:
        ax[0].plot(t, c["w_brake"] * RPM, label="brake shaft (encoder)", lw=0.8)
    for g in gears:
        ax[0].plot(t, c[f"w_dog{g}"] * RPM, label=f"dog gear {g}", lw=0.8)
        ax[0].plot(t, c[f"w_ring{g}"] * RPM, lw=0.4, ls=":", label=f"guide ring {g}")
    ax[0].set_ylabel("speed (rpm)")
    ax[0].legend(ncol=4, fontsize=8)
    # The few rpm that matter in phase IV are invisible on the speed scale: zoom on them.
    lim = 1.0
    colours = {1: "tab:green", 2: "tab:purple", 3: "tab:pink"}
    labelled: set[int] = set()
    for s in result.shifts:
        if not np.isfinite(s.engage_start_s):
            continue
        # From the end of synchronisation to shortly after lock-up, when it matters.
        end = s.lock_s + 0.1 if np.isfinite(s.lock_s) else t[-1]
        m = (t >= s.engage_start_s - 0.02) & (t <= end)
        dw = (c[f"w_dog{s.to_gear}"][m] - c["w_sleeve"][m]) * RPM
        label = None if s.to_gear in labelled else f"dog gear {s.to_gear} - sleeve"
        labelled.add(s.to_gear)
        ax[1].plot(t[m], dw, lw=1.0, color=colours[s.to_gear], label=label)
        if dw.size:
            lim = max(lim, 1.5 * float(np.max(np.abs(dw[t[m] >= s.engage_start_s]))))
    ax[1].set_ylim(-lim, lim)
    ax[1].axhline(0.0, color="0.5", lw=0.5)
    ax[1].set_ylabel("speed difference (rpm)")
    if labelled:
        ax[1].legend(fontsize=8)
    else:  # no engagement started: nothing to zoom on
        ax[1].text(0.5, 0.5, "no engagement started", transform=ax[1].transAxes, ha="center")
    ax = [ax[0], *ax[2:]]
    if rig:
        ax[1].plot(t, c["t_sensor"], label="torque-sensor shaft (what the rig measures)")
    else:
        ax[1].plot(t, c["t_halfshaft"], label="half shaft")
        ax[1].plot(t, c["t_outshaft"], label="output shaft", lw=0.8)
    ax[1].plot(t, c["t_motor"], label="motor")
    ax[1].set_ylabel("torque (Nm)")
    ax[1].legend(fontsize=8)
    ax[2].plot(t, c["x_sleeve"] * 1e3)
    ax[2].set_ylabel("sleeve travel (mm)")
    if not rig:  # no vehicle on the rig, so no jerk
        ax2 = ax[2].twinx()
        ax2.plot(t, c["jerk"], color="tab:red", lw=0.6)
        ax2.set_ylabel("jerk (m/s3)", color="tab:red")
    ax[3].step(
        t,
        c["stage"] + 0.25 * (c["substate"] - 2) * (c["substate"] > 0),
        label="engaging phase 1-7 (ch. 4.3)" if unilateral else "stage (a/b/c offset)",
    )
    if not rig:
        ax[3].step(t, c["phase"], label="SHIFT phase")
    ax[3].set_ylabel("stage / phase")
    ax[3].set_xlabel("time (s)")
    band = "valve fired to lock-up" if rig else "engagement: phase IV start to lock-up"
    locked = [s for s in result.shifts if np.isfinite(s.lock_s)]
    for i, s in enumerate(locked):
        for a in panels:  # not the jerk twin axis, which would cover the travel curve
            label = band if i == 0 and a is panels[-1] else None  # one legend entry
            a.axvspan(s.engage_start_s, s.lock_s, color="0.9", zorder=-1, label=label)
    ax[3].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
