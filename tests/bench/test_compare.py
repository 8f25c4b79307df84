"""harpoon-bench compare: no bias of its own, parameter recovery, test against test, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bench import rig as rigs
from bench.cli import app
from bench.compare import (
    CompareError,
    Engagement,
    Tolerances,
    Trace,
    best_lag,
    compare_model,
    compare_recordings,
    engagements,
    estimate_phase,
    fit,
    lag_bound_s,
    load,
    measure,
    model_engagement,
)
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
        assert abs(m.time_err_ms) <= 1.0, m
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
    # The model with the rig's own parameters: no bias of the comparison's own, in the
    # engaging time too (the driveline's ringing after lock-up decides nothing).
    for m in own.engagements:
        assert abs(m.time_err_ms) <= 1.0, m
        assert abs(m.peak_err_pct) < 1.0, m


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
    for name, est, ci in zip(res.names, res.estimate, res.ci95, strict=True):
        truth = HIDDEN[name.split(".")[1]]
        assert abs(est - truth) <= ci, (name, est, ci, truth)  # the interval holds the truth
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


def test_fit_bounds_hold_the_estimates(hidden: Path) -> None:
    # The truth 1240 lies above the upper bound: the estimate stops at the bound.
    res = fit(load(hidden), ["rig.k_rg"], Params(), bounds={"rig.k_rg": (800.0, 1200.0)})
    assert res.bounds == [(800.0, 1200.0)]
    assert 800.0 <= res.estimate[0] <= 1200.0
    assert res.estimate[0] == pytest.approx(1200.0, rel=0.01)
    with pytest.raises(CompareError, match=r"rig\.k_rg=1100:1200: the start value 1000"):
        fit(load(hidden), ["rig.k_rg"], Params(), bounds={"rig.k_rg": (1100.0, 1200.0)})
    with pytest.raises(CompareError, match="lower bound must be below"):
        fit(load(hidden), ["rig.k_rg"], Params(), bounds={"rig.k_rg": (1200.0, 800.0)})
    with pytest.raises(CompareError, match="not one of the parameters of --fit"):
        fit(load(hidden), ["rig.k_rg"], Params(), bounds={"rig.c_rg": (1.0, 2.0)})


def test_a_start_of_zero_needs_bounds_and_is_then_fitted_linearly(hidden: Path) -> None:
    zero = Params().replace(rig={"k_rg": HIDDEN["k_rg"], "c_coupling_in": 0.0})
    with pytest.raises(CompareError, match=r"rig\.c_coupling_in: starts at 0.*--bounds"):
        fit(load(hidden), ["rig.c_coupling_in"], zero)
    res = fit(load(hidden), ["rig.c_coupling_in"], zero, bounds={"rig.c_coupling_in": (0.0, 2.0)})
    assert res.estimate[0] == pytest.approx(HIDDEN["c_coupling_in"], rel=0.05)
    assert res.cost_end < 0.1 * res.cost_start


def _pulse(t: np.ndarray, t0: float) -> np.ndarray:
    """A torque pulse with a ringing tail, peak near t0."""
    x = np.clip(t - t0 + 0.01, 0.0, None)
    return 20.0 * np.sin(2 * np.pi * x / 0.04) * np.exp(-x / 0.03) * (x > 0)


def _engagement(t_s: np.ndarray, torque: np.ndarray, dspeed_rpm: float = 20.0) -> Engagement:
    none = t_s[:0]
    return Engagement(
        condition=0, motor_rpm=500.0, dspeed_rpm=dspeed_rpm, dspeed_at_fire_rpm=dspeed_rpm,
        valve_response_s=0.044, engaged=True, torque_peak_nm=float(np.max(np.abs(torque))),
        engaging_time_s=0.3, trace=Trace(t_s, torque, none, none, none),
    )  # fmt: skip


def test_best_lag_finds_a_known_shift_between_grid_points_and_keeps_to_its_bound() -> None:
    t_test = np.arange(-0.05, 0.5, 1e-4)  # the torque sensor's 10 kHz
    test = _engagement(t_test, _pulse(t_test, 0.2))
    t_ref = np.arange(-0.05, 0.6, 1e-3)  # a model's 1 ms ticks
    for shift in (0.0, 3.137e-3, -7.61e-3):
        ref = Trace(t_ref, _pulse(t_ref, 0.2 + shift), t_ref[:0], t_ref[:0], t_ref[:0])
        assert best_lag(test, ref, 0.05) == pytest.approx(-shift, abs=2e-5), shift
    # 30 ms apart, with a bound of 10 ms: the shift stops at the bound. (A smooth pulse:
    # the ringing one would line up a later swing within the bound instead.)
    bump = _engagement(t_test, 20.0 * np.exp(-(((t_test - 0.2) / 0.01) ** 2)))
    far = Trace(t_ref, 20.0 * np.exp(-(((t_ref - 0.23) / 0.01) ** 2)), *[t_ref[:0]] * 3)
    assert best_lag(bump, far, 0.01) == pytest.approx(-0.01)
    assert best_lag(bump, far, 0.05) == pytest.approx(-0.03, abs=2e-5)
    ringing = Trace(t_ref, _pulse(t_ref, 0.23), *[t_ref[:0]] * 3)
    assert abs(best_lag(test, ringing, 0.01)) <= 0.01
    # The bound: the user's, else one tooth pitch at the speed difference (at most 0.5 s).
    assert lag_bound_s(test, Tolerances(max_lag_ms=12.0)) == pytest.approx(0.012)
    pitch = 2 * math.pi / 8
    assert lag_bound_s(test, Tolerances()) == pytest.approx(pitch / (20.0 * math.pi / 30.0))
    assert lag_bound_s(_engagement(t_test, test.trace.torque_nm, 2.0), Tolerances()) == 0.5
    assert lag_bound_s(_engagement(t_test, test.trace.torque_nm, math.nan), Tolerances()) == 0.5


def test_recordings_without_commands_fall_back_to_the_scripted_procedure(plain: Path) -> None:
    rec = load(plain)
    del rec.signals["motor_speed_cmd_rpm"], rec.signals["valve_cmd"]
    tests = engagements(rec)
    assert all(e.commands is None for e in tests)
    c = compare_model(rec, Params())  # model_engagement, from the recorded conditions
    assert len(c.engagements) == 3
    # The difference at firing is the one the bench recorded, its mean over the last 50 ms
    # (bench/dspeed.py): the fallback scripts it, so the model meets the test closely.
    for m in c.engagements:
        assert m.passed, m
        assert abs(m.peak_err_pct) < 5.0 and m.nrmse < 0.02 and abs(m.time_err_ms) < 10.0, m
    # The teeth's angles at firing are unknown there: estimate_phase finds the prong's
    # starting angle that puts the model's torque peak on the test's.
    e = tests[1]
    p = Params()
    phase = estimate_phase(e, p, "rig", "unilateral", p.synchronizer.pitch_rad)
    assert 0.0 <= phase < p.synchronizer.pitch_rad + 1e-9

    def peak_miss_ms(mr_trace: Trace) -> float:
        def at(tr: Trace) -> float:
            ok = (tr.t_s >= -0.05) & np.isfinite(tr.torque_nm)
            return float(tr.t_s[ok][np.argmax(np.abs(tr.torque_nm[ok]))])

        return 1e3 * abs(at(mr_trace) - at(e.trace))

    found = model_engagement(e, p, "rig", "unilateral", phase_rad=phase)
    # The estimate puts the peak within 1.5 ms; a quarter pitch away it comes tens of ms off.
    pitch = p.synchronizer.pitch_rad
    off = model_engagement(e, p, "rig", "unilateral", phase_rad=(phase + pitch / 4) % pitch)
    assert peak_miss_ms(found.trace) < 1.5
    assert peak_miss_ms(off.trace) > 10.0
    m = measure(e, found.trace, found.torque_peak_nm, found.collapse_s, found.engaged, Tolerances())
    assert abs(m.time_err_ms) < 3.0 and abs(m.peak_err_pct) < 5.0, m


WIDE = {"COLUMNS": "250"}  # the table's every column, unwrapped


def test_cli_fit_writes_parameters_that_params_reloads(hidden: Path, tmp_path: Path) -> None:
    toml = tmp_path / "fit.toml"
    res = runner.invoke(
        app,
        ["compare", str(hidden), "--fit", "rig.k_rg,rig.c_coupling_in", "--write-params",
         str(toml)],
        env=WIDE,
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    for text in ("before the fit", "after the fit", "fitted parameters", "peak err %",
                 "peak lag", "t_eng ref", "rig.k_rg", f"written to {toml}"):  # fmt: skip
        assert text in res.output, text
    assert load_params(toml).rig.k_rg == pytest.approx(HIDDEN["k_rg"], rel=0.05)
    again = runner.invoke(app, ["compare", str(hidden), "--params", str(toml), "--json"])
    assert again.exit_code == 0, again.output
    data = json.loads(again.stdout)
    assert data["overall"]["max_abs_peak_err_pct"] < 1.0
    assert data["overall"]["max_abs_time_err_ms"] < 1.0


def test_cli_text_table_and_exit_code_1_on_a_tolerance_failure(plain: Path) -> None:
    res = runner.invoke(app, ["compare", str(plain)], env=WIDE)
    assert res.exit_code == 0, res.output
    header = next(line for line in res.output.splitlines() if "peak test" in line)
    cols = [c.strip() for c in header.strip("┃ ").split("┃")]
    assert cols == ["#", "dspeed", "peak test", "peak ref", "peak err", "peak err %",
                    "t_eng test", "t_eng ref", "t err", "NRMSE", "fit", "lag", "peak lag",
                    "result"]  # fmt: skip
    rows = [line for line in res.output.splitlines() if line.startswith("│ ")]
    assert len(rows) == 3
    cells = [c.strip() for c in rows[0].strip("│ ").split("│")]
    assert cells[4].endswith(" Nm") and cells[5].endswith(" %") and cells[12].endswith(" ms")
    assert "3 of 3 engagements within tolerance" in res.output
    # Tolerances no run meets: the sensor's noise alone puts the NRMSE above 1e-5 (a peak
    # error below 0.001 % alone can happen by chance: 34.04 against 34.04 Nm).
    tight = ["--peak-tol-pct", "0.001", "--nrmse-tol", "1e-5"]
    strict = runner.invoke(app, ["compare", str(plain), *tight], env=WIDE)
    assert strict.exit_code == 1, strict.output
    assert "FAIL" in strict.output and "0 of 3 engagements within tolerance" in strict.output
    # In 80 columns (a pipe, a file, a narrow terminal) the lines wrap, but no cell is cut.
    narrow = runner.invoke(app, ["compare", str(plain)], env={"COLUMNS": "80"})
    assert narrow.exit_code == 0, narrow.output
    assert "…" not in narrow.stdout and "peak err %" in narrow.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--write-params", "x.toml"], "--write-params goes with --fit"),
        (["--bounds", "rig.k_rg=1:2"], "--bounds goes with --fit"),
        (["--fit", "rig.k_rg,rig.k_rg"], "--fit rig.k_rg: named twice"),
        (["--fit", "road.incline_deg"], "--fit road.incline_deg: starts at 0"),
        (["--fit", "rig.k_rg", "--bounds", "rig.k_rg=2000:3000"], "the start value 1000"),
        (["--fit", "rig.k_rg", "--bounds", "rig.k_rg=3000:2000"], "lower bound must be below"),
        (["--fit", "rig.k_rg", "--bounds", "rig.c_rg=1:2"], "not one of the parameters"),
        (["--fit", "rig.k_rg", "--bounds", "rig.k_rg=500"], "give name=lo:hi"),
        (["--fit", "rig.k_rg", "--bounds", "rig.k_rg=5:9,rig.k_rg=1:2"], "given twice"),
        # A tolerance that would fail (or pass) every engagement by typo.
        (["--peak-tol-pct", "-5"], "--peak-tol-pct = -5: must be a number > 0"),
        (["--time-tol-ms", "nan"], "--time-tol-ms = nan: must be a number > 0"),
        (["--nrmse-tol", "0"], "--nrmse-tol = 0: must be a number > 0"),
        (["--max-lag-ms", "-3"], "--max-lag-ms = -3: must be a number >= 0"),
        (["--rerun", "/no/such/dir/c.rrd"], "does not exist"),
        (["--rerun", "c.txt"], "the extension must be .rrd"),
        (["--brake-field-current-a", "-1"], "--brake-field-current-a = -1: must be"),
        (["--against", "README.md"], "not an MCAP file"),
    ],
)
def test_cli_input_errors_exit_2(plain: Path, args: list[str], message: str) -> None:
    res = runner.invoke(app, ["compare", str(plain), *args], env=WIDE)
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert "Traceback" not in res.output


def test_no_output_is_replaced_without_force(plain: Path, tmp_path: Path) -> None:
    taken = tmp_path / "c.rrd"
    taken.write_bytes(b"an earlier comparison")
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "notes.txt").write_text("mine")
    for args in (["--rerun", str(taken)], ["--plot", str(plots)]):
        res = runner.invoke(app, ["compare", str(plain), *args], env=WIDE)
        assert res.exit_code == 2, res.output
        assert "exists already" in res.output or "not empty" in res.output, res.output
    assert taken.read_bytes() == b"an earlier comparison"
    res = runner.invoke(app, ["compare", str(plain), "--rerun", str(taken), "--force"], env=WIDE)
    assert res.exit_code == 0, res.output
    assert taken.read_bytes() != b"an earlier comparison"


def test_a_file_that_is_not_an_npz_says_what_to_give(plain: Path, tmp_path: Path) -> None:
    fake = tmp_path / "sim.npz"
    fake.write_text("not numpy")
    res = runner.invoke(app, ["compare", str(plain), "--against", str(fake)], env=WIDE)
    assert res.exit_code == 2 and "not a saved simulation (.npz)" in res.output, res.output
    assert "pickled" not in res.output


def test_a_missing_file_is_named_once() -> None:
    res = runner.invoke(app, ["compare", "/nope/run.mcap"], env=WIDE)
    assert res.exit_code == 2
    assert res.output.count("/nope/run.mcap") == 1, res.output
