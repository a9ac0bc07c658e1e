"""`mhe-qp compare --motor/--ts/--config`: any motor and sample time, T_s printed."""

from __future__ import annotations

import json

import pytest

from mhe_qp.cli import main

TINY = ["--horizons", "2", "--windows", "5", "--repeats", "1",
        "--formulations", "condensed", "--solvers", "condensed-chol"]  # fmt: skip


def run(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["compare", *TINY, *argv])
    cap = capsys.readouterr()
    return int(exc.value.code or 0), cap.out, cap.err


def test_default_says_which_ts(capsys):
    code, out, _ = run([], capsys)
    assert code == 0 and "T_s = 0.0001 s (default)" in out and "1000 rpm" in out


def test_motor_and_ts(tmp_path, capsys):
    m = tmp_path / "m.toml"
    m.write_text("R = 0.5\nL = 1e-3\npsi_f = 0.02\npole_pairs = 7\nrated_rpm = 3000\n")
    js = tmp_path / "c.json"
    code, out, _ = run(["--motor", str(m), "--ts", "5e-5", "--json", str(js)], capsys)
    assert code == 0 and "T_s = 5e-05 s (given)" in out and "1500 rpm" in out and "p = 7" in out
    settings = json.loads(js.read_text())["meta"]["settings"]
    assert settings["ts"] == 5e-5 and settings["motor"]["pole_pairs"] == 7
    assert json.loads(js.read_text())["results"][0]["success_rate"] == 1.0


def test_config_gives_motor_ts_and_weights(tmp_path, capsys):
    est = tmp_path / "est.toml"
    est.write_text(
        'ts = 2e-4\n[mhe]\nformulation = "condensed"\nweights = { eta_phi = 1e-3 }\n'
        "[motor]\nR = 1.0\nL = 2e-3\npsi_f = 0.05\npole_pairs = 2\n"
    )
    js = tmp_path / "c.json"
    code, out, _ = run(["--config", str(est), "--json", str(js)], capsys)
    assert code == 0 and "T_s = 0.0002 s (estimator file)" in out
    settings = json.loads(js.read_text())["meta"]["settings"]
    assert settings["weights"] == {"condensed": {"eta_phi": 1e-3}}
    assert settings["motor"]["R"] == 1.0


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('[mhe]\nformulation = "condensed"\nweights = { eta = 1.0 }\n', "no weight"),
        ("ts = 1.0\n", "ts"),
        ("[motor]\nR = -1\n", "R"),
    ],
)
def test_bad_config_is_one_line(text, fragment, tmp_path, capsys):
    est = tmp_path / "est.toml"
    est.write_text(text)
    code, _, err = run(["--config", str(est)], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and fragment in lines[0]
