"""Make the sample recordings shipped in recordings/samples/ (run from the repository root).

    python -m tests.data.make_samples

Three short runs on the simulated rig, the brake at the shipped rig's 0.05 A (stated by the
sequence, so every row records it), so that `info`, `view`, `replay`, `export` and
`compare` can be tried on a fresh install:
- engagements-500rpm.mcap: three engagements at 500 rpm, 20/35/50 rpm, default model;
- hidden-parameters.mcap: the same on a rig whose prototype spring and first coupling
  differ from the model's defaults (rig.k_rg 1240, rig.c_coupling_in 0.7), for
  `compare --fit rig.k_rg,rig.c_coupling_in`;
- tripped.mcap: a run that trips on a low shaft-torque limit and ends in the safe state.

The runs are made in a scratch folder, with the files named relative to it, so the
recordings' metadata names the shipped rig (``<shipped rig sim>``) and the sequence by its
file name (``engagements-500rpm.toml``), not a temporary path; the files themselves are
attached to each recording.
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

from bench import rig as rigs
from bench.run import run_sequence

OUT = Path(__file__).resolve().parents[2] / "recordings" / "samples"
SEQ = """
[sequence]
name = "{name}"
description = "sample recording (tests/data/make_samples.py)"
[steps]
stable_settle_s = 0.1
hold_s = 0.3
cool_down_s = 0.05
[conditions]
brake_field_current_a = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [20.0, 35.0, 50.0]
{extra}
"""


def make(name: str, extra: str = "", params: str | None = None) -> dict[Path, bytes]:
    """Record one sample in a scratch folder; return its files (recording and CSV) by name.

    Nothing is written into the checkout until every sample is made (main), so that each
    recording's git revision is the checkout's own, not "-dirty" from an earlier sample.
    """
    out = OUT / f"{name}.mcap"
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        seq = Path(f"{name}.toml")
        seq.write_text(SEQ.format(name=name, extra=extra), encoding="utf-8")
        rig: str | Path = "sim"
        if params is not None:
            Path(f"{name}.params.toml").write_text(params, encoding="utf-8")
            text, _ = rigs.resolve("sim")
            text = text.replace("[plant]\n", f'[plant]\nparams = "{name}.params.toml"\n')
            rig = Path(f"sim-{name}.toml")
            rig.write_text(text, encoding="utf-8")
        made = Path(tmp) / out.name
        res = run_sequence(seq, rig, out=made)
        files = {
            out: made.read_bytes(),
            out.with_suffix(".csv"): made.with_suffix(".csv").read_bytes(),
        }
    print(f"{out}: {res.outcome.status.state.value}, {len(res.outcome.rows)} rows")
    return files


def main() -> None:
    files = {
        **make("engagements-500rpm"),
        **make("hidden-parameters", params="[rig]\nk_rg = 1240.0\nc_coupling_in = 0.7\n"),
        **make(
            "tripped", extra="[limits.shaft_torque_nm]\nwarning = 26.0\nalarm = 28.0\ntrip = 30.0\n"
        ),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    for path, data in files.items():
        path.write_bytes(data)


if __name__ == "__main__":
    main()
