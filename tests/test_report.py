"""mhe-qp report: one self-contained HTML page from small fixture outputs; opened in Chromium."""

import json
import re
import shutil
import subprocess

import pytest
from _helpers import run_cli

from mhe_qp.report import ReportError, build_report, load_inputs, render_report
from mhe_qp.studies.sweep import _write_rows


def _combo(form, solver, n, median, correct=True, rate=1.0, dev=1e-12, note=""):
    return {
        "formulation": form,
        "solver": solver,
        "horizon": n,
        "windows": 20,
        "success_rate": rate,
        "time_us": {"median": median, "p95": median * 1.5, "max": median * 3},
        "build_time_us": {"median": 5.0},
        "max_deviation": dev,
        "max_primal_residual": 1e-13,
        "tolerance": 1e-9,
        "correct": correct,
        "fastest": False,
        "fastest_in_formulation": False,
        "note": note,
    }


COMPARE = {
    "meta": {
        "versions": {"python": "3.11", "numpy": "2.0"},
        "cpu": "Test CPU (2 cores)",
        "settings": {"windows": 20, "rpm": 1000.0, "repeats": 1, "seed": 0},
        "elapsed_s": 1.0,
        "skipped": [],
    },
    "results": [
        _combo("condensed", "condensed-chol", 1, 7.0),
        _combo("condensed", "kkt-banded", 1, 14.0),
        _combo("condensed", "osqp", 1, 90.0, correct=False, dev=1e-4),
        _combo("condensed", "condensed-chol", 5, 7.5),
        _combo("condensed", "kkt-banded", 5, 12.0),
        _combo("condensed", "osqp", 5, 95.0, correct=False, rate=0.5, note="budget: 10 windows"),
    ],
}
STUDY = {
    "formulation": "condensed",
    "solver": "condensed-chol",
    "rows": [
        {
            "rpm": 500.0,
            "horizon": n,
            "estimator": f"mhe_N{n}",
            "theta_err_deg": {"mean": 0.0, "rms": rms, "max": 2 * rms},
            "speed_err_rpm": {"rms": 1.0},
            "lost_control": False,
        }
        for n, rms in ((1, 0.06), (2, 0.05))
    ]
    + [
        {
            "rpm": 500.0,
            "horizon": None,
            "estimator": "ekf",
            "theta_err_deg": {"mean": 0.0, "rms": 0.04, "max": 0.1},
            "speed_err_rpm": {"rms": 2.0},
            "lost_control": False,
        }
    ],
}
BATTERY = {
    "quick": True,
    "seed": 1,
    "ekf_q_diag": [0.03, 0.03, 500.0, 1e-6],
    "estimators": ["EKF", "MHE"],
    "cases": [
        {
            "name": "70 rpm <script>",
            "estimators": {
                "EKF": {"theta_rms": 1.5, "theta_max": 5.0, "speed_rms": 2.0},
                "MHE": {"theta_rms": 0.25, "theta_max": 1.0, "speed_rms": 3.0},
            },
        }
    ],
}
BENCH = {
    "rows": [
        {
            "formulation": "condensed",
            "horizon": 2,
            "real": "double",
            "median_ns": 105.0,
            "p99_ns": 258.0,
            "cycles": 273.0,
            "instructions": None,
            "bad_steps": 0,
            "osqp": {"median_ns": 12623.0},
        }
    ],
    "cpu_mhz": 2600.0,
    "compiler": "cc",
    "config": {"cflags": ["-O3"]},
    "os": "Linux",
}


@pytest.fixture
def results(tmp_path):
    (tmp_path / "compare.json").write_text(json.dumps(COMPARE))
    (tmp_path / "hs").mkdir()
    (tmp_path / "hs" / "horizon_study.json").write_text(json.dumps(STUDY))
    (tmp_path / "battery.json").write_text(json.dumps(BATTERY))
    (tmp_path / "bench.json").write_text(json.dumps(BENCH))
    sw = tmp_path / "sw"
    (sw / "runs").mkdir(parents=True)
    (sw / "spec.json").write_text("{}")
    for run, (rpm, est, rms) in enumerate(
        [(300.0, "EKF", 1.0), (300.0, "MHE", 0.2), (900.0, "EKF", 120.0), (900.0, "MHE", 0.3)]
    ):
        _write_rows(
            sw / "runs" / f"run-{run:05d}-x.parquet",
            [
                {
                    "run": run // 2,
                    "key": "x",
                    "speed_rpm": rpm,
                    "load_nm": 0.0,
                    "noise_std": 0.02,
                    "dead_time_s": 0.0,
                    "r_error": 1.0,
                    "l_error": 1.0,
                    "psi_error": 1.0,
                    "seed": 1,
                    "estimator": est,
                    "theta_rms_deg": rms,
                    "theta_max_deg": 2 * rms,
                    "speed_rms_rpm": 1.0,
                    "lost_angle": rms > 90,
                    "samples": 100,
                    "error": "",
                }
            ],
        )
    return tmp_path


def test_report_has_every_section_and_nothing_external(results, tmp_path, capsys):
    out = tmp_path / "report.html"
    paths = ["compare.json", "hs", "battery.json", "bench.json", "sw"]
    code, stdout, err = run_cli(
        ["report", *[str(results / p) for p in paths], "-o", str(out)], capsys
    )
    assert code == 0, err
    assert "wrote" in stdout
    html = out.read_text()
    for sid in ("ran", "machine", "compare", "study", "battery", "sweep", "bench-c"):
        assert f'id="{sid}"' in html
    assert "Test CPU (2 cores)" in html and "condensed-chol" in html
    assert "2.00×" in html  # kkt-banded / condensed-chol at N = 1
    assert "osqp" in html and "deviates beyond the tolerance" in html  # never correct, why
    assert "&lt;script&gt;" in html and "<script>" not in html  # escaped
    assert html.count('src="data:image/png;base64,') == 3  # compare, study, sweep (speed_rpm)
    assert not re.search(r'(src|href)="(https?:)?//', html)


def test_report_opens_in_headless_chromium(results, tmp_path):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("no chromium installed")
    out = tmp_path / "report.html"
    found = load_inputs([results / "compare.json", results / "battery.json", results / "sw"])
    out.write_text(render_report(build_report(found)))
    proc = subprocess.run(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom", out.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    dom = proc.stdout
    assert proc.returncode == 0, proc.stderr[-500:]
    for cls in ("compare-summary", "never-correct", "battery", "sweep-summary"):
        assert f'<table class="{cls}">' in dom
    assert dom.count("<img") == 2 and "naturalWidth" not in dom


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("x.json", "{}", "not a result file"),
        ("y.json", "not json", "not a JSON file"),
        ("missing.json", None, "no such file"),
    ],
)
def test_bad_inputs_are_one_line(tmp_path, capsys, name, content, message):
    p = tmp_path / name
    if content is not None:
        p.write_text(content)
    out = tmp_path / "r.html"
    code, _, err = run_cli(["report", str(p), "-o", str(out)], capsys)
    assert code == 2 and message in err and err.count("\n") == 1
    assert not out.exists()


def test_empty_folder_is_an_error(tmp_path):
    with pytest.raises(ReportError, match="holds no result file"):
        load_inputs([tmp_path])


def test_compare_prints_the_summary_and_all_on_request(tmp_path, capsys):
    args = ["compare", "--horizons", "1,2", "--solvers", "kkt,condensed-chol,kkt-ldl"]
    args += ["--formulations", "condensed", "--windows", "5", "--repeats", "1"]
    js = tmp_path / "c.json"
    code, out, err = run_cli([*args, "--json", str(js)], capsys)
    assert code == 0, err
    assert "fastest correct" in out and "margin" in out and "max dev" not in out
    doc = json.loads(js.read_text())
    code, out_all, err = run_cli([*args, "--all"], capsys)
    assert code == 0, err
    assert "max dev" in out_all and "fastest correct solver per" not in out_all
    assert {r["solver"] for r in doc["results"]} == {"kkt", "condensed-chol", "kkt-ldl"}
