"""Pictures of a comparison: a PNG per engagement, a summary PNG, and a Rerun file."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bench.compare import AFTER_LOCK_S, Comparison
from recordings.rerun_export import require_rerun


def plot_comparison(c: Comparison, folder: Path) -> list[Path]:
    """Write engagement-<condition>.png for each engagement and summary.png; return them."""
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    ref = "model" if c.reference == "model" else "reference run"
    for test, model, m in zip(c.tests, c.models, c.engagements, strict=True):
        if model is None:
            continue
        lag = m.lag_ms / 1e3
        te = test.engaging_time_s if np.isfinite(test.engaging_time_s) else 1.0
        fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(10, 7), constrained_layout=True)
        tt = test.trace
        a1.plot(tt.t_s, tt.torque_nm, lw=0.8, label="test: torque sensor")
        a1.plot(
            model.t_s + lag, model.torque_nm, lw=1.2, label=f"{ref} (shifted {m.lag_ms:+.1f} ms)"
        )
        a1.set_ylabel("torque (Nm)")
        a1.legend(fontsize=8)
        a1.set_title(
            f"condition {m.condition}: {m.dspeed_at_fire_rpm:+.1f} rpm at firing; peak "
            f"{m.test_peak_nm:.2f} vs {m.model_peak_nm:.2f} Nm ({m.peak_err_pct:+.1f} %), "
            f"NRMSE {m.nrmse:.3f}"
        )
        a2.plot(tt.speed_t_s, tt.output_rpm, lw=0.8, label="test: brake shaft (encoder)")
        a2.plot(tt.speed_t_s, tt.motor_rpm, lw=0.8, label="test: motor")
        a2.plot(
            model.speed_t_s + lag, model.output_rpm, lw=1.0, ls="--", label=f"{ref}: brake shaft"
        )
        a2.plot(model.speed_t_s + lag, model.motor_rpm, lw=1.0, ls="--", label=f"{ref}: motor")
        a2.set_ylabel("speed (rpm)")
        a2.set_xlabel("time from the fire command (s)")
        a2.legend(fontsize=8, ncol=2)
        for a in (a1, a2):
            a.axvspan(0.0, te + AFTER_LOCK_S, color="0.92", zorder=-1)
        a1.set_xlim(-0.05, te + AFTER_LOCK_S + 0.05)
        path = folder / f"engagement-{m.condition:03d}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        files.append(path)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    dn = np.array([m.dspeed_at_fire_rpm for m in c.engagements])
    a1.plot(dn, [m.test_peak_nm for m in c.engagements], "o", label="test")
    a1.plot(dn, [m.model_peak_nm for m in c.engagements], "x", label=ref)
    a1.set_xlabel("speed difference at firing (rpm)")
    a1.set_ylabel("torque peak (Nm)")
    a1.legend()
    a2.plot(dn, [1e3 * m.test_time_s for m in c.engagements], "o", label="test")
    a2.plot(dn, [1e3 * m.model_time_s for m in c.engagements], "x", label=ref)
    a2.set_xlabel("speed difference at firing (rpm)")
    a2.set_ylabel("engaging time, fire to the speed collapse (ms)")
    a2.legend()
    path = folder / "summary.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    files.append(path)
    return files


def rerun_comparison(c: Comparison, out: Path) -> None:
    """Write test and reference torque and speeds on one timeline (.rrd), per engagement."""
    rr = require_rerun()
    rec = rr.RecordingStream("harpoon-bench-compare", recording_id=f"compare-{out.stem}")
    try:
        rec.save(str(out))
        for test, model, m in zip(c.tests, c.models, c.engagements, strict=True):
            if model is None:
                continue
            base = f"engagement/{m.condition:03d}"
            for name, t, v in (
                ("torque/test", test.trace.t_s, test.trace.torque_nm),
                ("torque/reference", model.t_s + m.lag_ms / 1e3, model.torque_nm),
                ("speed/test_brake_shaft", test.trace.speed_t_s, test.trace.output_rpm),
                ("speed/reference_brake_shaft", model.speed_t_s + m.lag_ms / 1e3, model.output_rpm),
            ):
                ok = np.isfinite(v)
                rec.send_columns(
                    f"{base}/{name}",
                    indexes=[rr.TimeColumn("from_fire", duration=np.asarray(t[ok], np.float64))],
                    columns=rr.Scalars.columns(scalars=np.asarray(v[ok], np.float64)),
                )
        rec.flush()
    finally:
        rec.disconnect()
