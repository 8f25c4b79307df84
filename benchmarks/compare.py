"""Benchmark `harpoon-bench compare` and `--fit` on a 20-engagement recording.

    python benchmarks/compare.py

Makes the recording itself (the `sim` rig with hidden parameters rig.k_rg = 1240 and
rig.c_coupling_in = 0.7), then times, in one process: the comparison against the default model
(target under 5 s), a 2-parameter fit (target under 60 s), and as the baseline one model
replay of one engagement. It also prints the fit's estimates with their 95 % intervals, and
the largest errors of the comparison against the model with the rig's true parameters (the
comparison's own bias). The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

SEQ = """
[sequence]
name = "compare-bench"
[steps]
stable_settle_s = 0.1
hold_s = 0.3
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0]
repeats = 2
"""
TRUTH = {"k_rg": 1240.0, "c_coupling_in": 0.7}


def main() -> None:
    from bench import rig as rigs
    from bench.compare import compare_model, engagements, fit, load, run_model
    from bench.run import run_sequence
    from sim import Params

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "seq.toml").write_text(SEQ, encoding="utf-8")
        hidden = "".join(f"{k} = {v}\n" for k, v in TRUTH.items())
        (d / "hidden.toml").write_text("[rig]\n" + hidden, "utf-8")
        text, _ = rigs.resolve("sim")
        (d / "rig.toml").write_text(
            text.replace("[plant]\n", '[plant]\nparams = "hidden.toml"\n'), "utf-8"
        )
        run_sequence(d / "seq.toml", d / "rig.toml", out=d / "run.mcap")
        rec = load(d / "run.mcap")
        n = len(rec.results)
        e0 = engagements(rec)[0]
        run_model(e0, Params(), "rig", "unilateral")  # warm-up
        t0 = time.perf_counter()
        run_model(e0, Params(), "rig", "unilateral")
        one = time.perf_counter() - t0
        t0 = time.perf_counter()
        c = compare_model(rec, Params())
        t_compare = time.perf_counter() - t0
        t0 = time.perf_counter()
        f = fit(rec, ["rig.k_rg", "rig.c_coupling_in"], Params())
        t_fit = time.perf_counter() - t0
        own = compare_model(rec, Params().replace(rig=TRUTH)).overall()
    py = platform.python_version()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {py}")
    print(f"baseline, one engagement replayed by the model: {one * 1e3:.0f} ms")
    print(
        f"compare, {n} engagements: {t_compare:.2f} s (target < 5 s; "
        f"{t_compare / one:.1f}x one replay); mean |peak error| "
        f"{c.overall()['mean_abs_peak_err_pct']:.1f} % against the default model"
    )
    est = ", ".join(
        f"{a} = {b:.5g} ± {ci:.2g}" for a, b, ci in zip(f.names, f.estimate, f.ci95, strict=True)
    )
    print(
        f"fit of rig.k_rg, rig.c_coupling_in: {t_fit:.1f} s, {f.evaluations} model evaluations "
        f"(target < 60 s): {est} (95 %; truth 1240, 0.7)"
    )
    print(
        f"against the true parameters: max |peak error| {own['max_abs_peak_err_pct']:.2f} %, "
        f"max |time error| {own['max_abs_time_err_ms']:.2f} ms, mean NRMSE "
        f"{own['mean_nrmse']:.4f}"
    )
    print(
        json.dumps(
            {
                "engagements": n,
                "one_replay_s": one,
                "compare_s": t_compare,
                "compare_over_one_replay": t_compare / one,
                "fit_s": t_fit,
                "fit_evaluations": f.evaluations,
                "fit_estimates": dict(zip(f.names, f.estimate, strict=True)),
                "fit_ci95": dict(zip(f.names, f.ci95, strict=True)),
                "true_params_max_abs_peak_err_pct": own["max_abs_peak_err_pct"],
                "true_params_max_abs_time_err_ms": own["max_abs_time_err_ms"],
                "target_compare_s": 5.0,
                "target_fit_s": 60.0,
            }
        )
    )


if __name__ == "__main__":
    main()
