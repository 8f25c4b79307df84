"""harpoon-bench compare: no bias of its own, parameter recovery, test against test, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bench import rig as rigs
from bench.cli import app
from bench.compare import CompareError, compare_model, compare_recordings, fit, load
from bench.run import run_sequence
from sim import Params, load_params

runner = CliRunner()

SEQ = """
[sequence]
name = "compare"
[steps]
stable_settle_s = 0.1
hold_s = 0.3
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [20.0, 35.0, 50.0]
"""
# The simulated rig's truth (defaults 1000 Nm/rad and 0.5 Nm s/rad). The contact dampings
# c_sr, c_sg are not used here: they change the sensor torque by far less than its noise
# (docs/compare.md), so no fit could find them.
HIDDEN = {"k_rg": 1240.0, "c_coupling_in": 0.7}


def _record(folder: Path, name: str, params_toml: str | None = None, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    seq = folder / "seq.toml"
    seq.write_text(SEQ, encoding="utf-8")
    text, _ = rigs.resolve("sim")
    text = text.replace("seed = 0", f"seed = {seed}")
    if params_toml is not None:
        (folder / "hidden.toml").write_text(params_toml, encoding="utf-8")
        text = text.replace("[plant]\n", '[plant]\nparams = "hidden.toml"\n')
    rig = folder / f"{name}-rig.toml"
    rig.write_text(text, encoding="utf-8")
    out = folder / f"{name}.mcap"
    res = run_sequence(seq, rig, out=out)
    assert res.outcome.exit_code == 0, res.outcome.status
    return out


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("plain"), "plain")


@pytest.fixture(scope="module")
def hidden(tmp_path_factory: pytest.TempPathFactory) -> Path:
    toml = "[rig]\n" + "".join(f"{k} = {v}\n" for k, v in HIDDEN.items())
    return _record(tmp_path_factory.mktemp("hidden"), "hidden", toml)


def test_a_run_against_its_own_model_has_near_zero_errors(plain: Path) -> None:
    c = compare_model(load(plain), Params())
    assert len(c.engagements) == 3
    for m in c.engagements:
        assert abs(m.peak_err_pct) < 1.0, m
        assert abs(m.time_err_ms) <= 3.0, m
        assert m.nrmse < 0.01, m
        assert abs(m.lag_ms) <= 0.5, m
        assert m.passed


def test_compare_models_with_its_own_parameters_not_the_rigs(hidden: Path) -> None:
    rec = load(hidden)
    assert "1240" in rec.metadata.model_parameters  # the truth is in there...
    c = compare_model(rec, Params())  # ...and compare does not use it
    own = compare_model(rec, Params().replace(rig=HIDDEN))
    assert c.overall()["mean_abs_peak_err_pct"] > 3 * own.overall()["mean_abs_peak_err_pct"]
    assert own.overall()["mean_nrmse"] < 0.01


def test_fit_recovers_the_hidden_parameters_within_5_percent(hidden: Path, tmp_path: Path) -> None:
    res = fit(load(hidden), ["rig.k_rg", "rig.c_coupling_in"], Params())
    for name, est in zip(res.names, res.estimate, strict=True):
        truth = HIDDEN[name.split(".")[1]]
        assert est == pytest.approx(truth, rel=0.05), (name, est, truth)
    assert res.cost_end < res.cost_start
    before, after = res.before.overall(), res.after.overall()
    assert after["mean_abs_peak_err_pct"] < before["mean_abs_peak_err_pct"]
    assert after["mean_nrmse"] <= before["mean_nrmse"]
    assert all(np.isfinite(res.ci95))
    out = tmp_path / "fitted.toml"
    out.write_text(res.toml(), encoding="utf-8")
    again = load_params(out)
    assert again.rig.k_rg == pytest.approx(res.estimate[0])
    assert again.rig.c_coupling_in == pytest.approx(res.estimate[1])


def test_test_against_test_pairs_by_condition(plain: Path, tmp_path: Path) -> None:
    other = _record(tmp_path, "other", seed=7)  # the same rig, other sensor noise
    c = compare_recordings(load(plain), load(other))
    assert [m.condition for m in c.engagements] == [0, 1, 2]
    assert all(abs(m.peak_err_pct) < 2.0 and m.nrmse < 0.02 for m in c.engagements)


def test_bad_names_and_files(plain: Path, tmp_path: Path) -> None:
    with pytest.raises(CompareError, match="unknown parameter"):
        fit(load(plain), ["rig.k_nope"], Params())
    with pytest.raises(CompareError, match=r"section\.field"):
        fit(load(plain), ["k_rg"], Params())
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    res = runner.invoke(app, ["compare", str(junk)])
    assert res.exit_code == 2
    assert "junk.mcap" in res.output


def test_cli_json_plots_and_rerun(plain: Path, tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        ["compare", str(plain), "--json", "--plot", str(tmp_path / "plots"),
         "--rerun", str(tmp_path / "c.rrd")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["overall"]["engagements"] == 3
    keys = {"peak_err_nm", "peak_err_pct", "time_err_ms", "nrmse", "fit_pct", "peak_lag_ms"}
    assert keys <= set(data["engagements"][0])
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == [
        "engagement-000.png", "engagement-001.png", "engagement-002.png", "summary.png",
    ]  # fmt: skip
    assert (tmp_path / "c.rrd").stat().st_size > 1000


def test_against_a_saved_simulation(plain: Path, tmp_path: Path) -> None:
    npz = tmp_path / "sim.npz"
    made = runner.invoke(
        app,
        ["simulate", "--topology", "rig", "--synchronizer", "unilateral", "--dspeed-rpm", "35",
         "--out", str(npz)],
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    res = runner.invoke(app, ["compare", str(plain), "--against", str(npz), "--json"])
    assert res.exit_code in (0, 1), res.output
    data = json.loads(res.stdout)
    assert data["reference"] == str(npz)
    # Only the 35 rpm engagement is near the saved one's speed difference.
    assert [m["condition"] for m in data["engagements"]] == [1]
    m = data["engagements"][0]
    assert abs(m["peak_err_pct"]) < 25.0 and m["nrmse"] < 0.25
    res = runner.invoke(app, ["compare", str(plain), "--against", str(tmp_path / "x.npz")])
    assert res.exit_code == 2


def test_the_brake_setting_is_a_stated_condition(plain: Path) -> None:
    base = runner.invoke(app, ["compare", str(plain), "--json"])
    heavy = runner.invoke(app, ["compare", str(plain), "--json", "--brake-field-current-a", "0.5"])
    a, b = json.loads(base.stdout), json.loads(heavy.stdout)
    assert a["overall"]["mean_nrmse"] < b["overall"]["mean_nrmse"]  # the wrong brake shows


def test_which_parameters_the_sensor_torque_can_tell_apart(plain: Path) -> None:
    # docs/compare.md: +20 % on the contact dampings leaves the fit's cost where it is;
    # the prototype's spring and the couplings move it by far more than the noise.
    from bench.compare import engagements, residuals, with_values

    tests = engagements(load(plain))

    def cost(name: str | None) -> float:
        p = Params()
        if name is not None:
            sec, fld = name.split(".")
            v = getattr(getattr(p, sec), fld)
            p = with_values(p, [name], [1.2 * (v[0] if isinstance(v, tuple) else v)])
        r = residuals(tests, p, "rig", "unilateral")
        return 0.5 * float(r @ r)

    base = cost(None)
    for blind in ("synchronizer.c_sr", "synchronizer.c_sg", "synchronizer.c_rg"):
        assert cost(blind) < 1.05 * base, blind
    for seen in ("rig.k_rg", "rig.c_coupling_in", "rig.k_sensor"):
        assert cost(seen) > 2.0 * base, seen
