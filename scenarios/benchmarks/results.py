"""Write the result pages: every measured table of the project, from the command that makes it.

Each page of ``mhe_qp/docs/results/`` is the verbatim output of a list of commands, run in a
fresh folder, headed by the machine (CPU model, cores, OS), the date, the versions and the exact
command lines, so every figure can be traced to a command anyone can run::

    python -m mhe_qp.scenarios.benchmarks.results                  # every page (tens of minutes)
    python -m mhe_qp.scenarios.benchmarks.results --page compare   # one page
    python -m mhe_qp.scenarios.benchmarks.results --quick --out /tmp/results   # small forms

``--quick`` runs each page's small form (seconds; the test suite runs one): its figures are
written to the page as such and say so in the header. Timings depend on the machine and on its
load; instruction counts and accuracy figures do not. A page whose tools or sources are missing
(``Page.needs``: the Cortex-M4F cross compiler and unicorn; the HPIPM and BLASFEO sources, named
by ``MHE_QP_HPIPM_SRC`` and ``MHE_QP_BLASFEO_SRC``) says so and runs nothing.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.util
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["PAGES", "Page", "machine", "main", "missing", "write_index", "write_page"]

#: Where the pages live in a checkout.
RESULTS_DIR = Path(__file__).resolve().parents[2] / "mhe_qp" / "docs" / "results"

#: Files every page may use, made first in its folder (shown on the page).
SETUP = ("mhe-qp motor --sample --out motor.toml", "mhe-qp log sample --out log.csv")


@dataclass(frozen=True)
class Page:
    """One result page: what it shows and the commands whose output it is.

    Parameters
    ----------
    name : str
        File name without ``.md``.
    title : str
        The page's heading.
    about : str
        One paragraph: what the figures are and how to read them.
    commands : tuple of str
        Shell commands, run in order in one folder; each one's output is a block of the page.
    quick : tuple of str
        The small forms of ``commands`` (``--quick``).
    needs : tuple of str
        What the commands need beyond mhe-qp, each ``exe:NAME`` (a program on PATH),
        ``module:NAME`` (an importable Python module) or ``env:NAME`` (an environment variable
        naming an existing folder). Where one is missing the page says so and runs nothing.
    """

    name: str
    title: str
    about: str
    commands: tuple[str, ...]
    quick: tuple[str, ...]
    needs: tuple[str, ...] = ()


#: The speed-state MHE's model reduced to the EKF's four states and its battery-tuned Q.
_EKF_MODEL = (
    "--set nonlinear.flux_state=false --set nonlinear.load_state=false "
    "--set 'nonlinear.q_diag=[3e-4,3e-4,1e-8,5.0]'"
)
#: bench-c's host timing of one formulation without OSQP's C and the float stream.
_BENCH_1 = "mhe-qp bench-c --formulations nonlinear --reals double --osqp-calls 0 --float-steps 0"
#: The Cortex-M4F count of the speed-state MHE over bench-c's stream.
_M4F_NL = "mhe-qp bench-c --target cortex-m4f --formulations nonlinear"
#: The HPIPM peer on the sources the environment names.
_HPIPM = (
    'python -m mhe_qp.scenarios.benchmarks.hpipm_peer --hpipm-src "$MHE_QP_HPIPM_SRC" '
    '--blasfeo-src "$MHE_QP_BLASFEO_SRC"'
)
#: The battery's grid over one option of the default MHE.
_GRID = "python -m mhe_qp.scenarios.benchmarks.battery_grid"
#: The φ-form MHE with the Kalman arrival cost, and with its fixed weights, on one log.
_ARRIVAL = (
    "mhe-qp estimate --motor motor.toml -i {log} -o kf.csv --formulation condensed-kf "
    "--set arrival.mode=kalman --no-progress",
    "mhe-qp estimate --motor motor.toml -i {log} -o fixed.csv --formulation condensed "
    "--no-progress",
)

PAGES: tuple[Page, ...] = (
    Page(
        "compare",
        "Solvers per formulation and horizon (`mhe-qp compare`)",
        "Every (formulation, solver, horizon) on the same 200 windows: success rate, median / "
        "p95 / max solve time (µs), QP build time, largest deviation from the reference "
        "solution and primal residual; ★ the fastest correct solver per horizon, ☆ per "
        "formulation. The first command prints the full table at N = 1, 2, 10; the second, "
        "the command's default (N = 1, 2, 5, 10, 20), the summary and its wall time. Times in "
        "µs of this machine: compare them with each other.",
        (
            "mhe-qp compare --horizons 1,2,10 --all --json compare.json",
            "mhe-qp compare",
        ),
        (
            "mhe-qp compare --horizons 2 --windows 20 --repeats 1 "
            "--formulations condensed,fullspace",
        ),
    ),
    Page(
        "estimators",
        "The φ-form MHE's angle output and the Kalman arrival cost",
        "Part 1: the streaming φ-form MHE (condensed, N = 2, defaults) on open-loop streams, θ "
        "rms in electrical degrees after convergence (worst of 2 seeds; the range over 5 seeds "
        "for the reversal), for both `angle_output` settings. Part 2: the two-vector FCS-MPC "
        "drive closed on the true angle, θ rms over 0.4–0.8 s (mean of seeds 0, 2, 3): the "
        "tuned EKF, the DESIGN §4 starting tuning, the fixed-weight MHE and the Kalman-arrival "
        "MHE. Last, the Python step cost of the Kalman arrival cost: the samples/s of "
        "`estimate` with it and with the fixed weights on one 2 s log.",
        (
            "python -m mhe_qp.scenarios.estimator_study --part 1",
            "python -m mhe_qp.scenarios.estimator_study --part 2",
            "mhe-qp log simulate --motor motor.toml --out long.csv --duration 2 --seed 3",
            *(c.format(log="long.csv") for c in _ARRIVAL),
        ),
        tuple(c.format(log="log.csv") for c in _ARRIVAL),
    ),
    Page(
        "battery",
        "Which estimator? The estimator battery (`mhe-qp study estimators`)",
        "Every estimator on the same sensored-bench logs (16 cases × 8 noise seeds), started at "
        "θ0 = 0, ω0 = 0; θ rms and max in electrical degrees over the whole log after 0.1 s, and "
        "over the 0.1 s after each event; the Cramér–Rao bound of each log; the targets of the "
        "default MHE against the tuned EKF; speed rms, convergence and step times. Then the "
        "same battery on the held-out seeds 9–16 (the EKF tuned on seed 9), and when the "
        "default MHE's mirror start picks its start after a reset on each case (ms).",
        (
            "mhe-qp study estimators --out battery",
            "cat battery/battery.md",
            "mhe-qp study estimators --seeds 9-16 --out battery-9-16",
            "cat battery-9-16/battery.md",
            "python -m mhe_qp.scenarios.benchmarks.mirror_pick",
            "python -m mhe_qp.scenarios.benchmarks.mirror_pick --seeds 9-16",
        ),
        ("mhe-qp study estimators --quick --seeds 1 --out battery", "cat battery/battery.md"),
    ),
    Page(
        "battery-grid",
        "One option of the default MHE against the battery's EKF (`battery_grid`)",
        "Each value of one option of the default MHE on the battery's 16 cases × seeds, the EKF "
        "fixed at the battery's pick: the geometric mean of θ rms, the worst ratio to the EKF "
        "and its case, the ratio per case, and the pick (the smallest worst ratio). The ψ_f "
        "state's process noise, and the ψ_f hold after a reset on seeds 1–8 and 9–16.",
        (
            f"{_GRID} nonlinear.q_psi 1e-12 2e-12 3e-12 5e-12 1e-11 3e-11",
            f"{_GRID} nonlinear.psi_hold_s 0 0.02 0.05",
            f"{_GRID} nonlinear.psi_hold_s 0 0.02 0.05 --seeds 9-16",
        ),
        (f"{_GRID} nonlinear.q_psi 3e-12 --quick --seeds 1 --cases '170 rpm' --workers 1",),
    ),
    Page(
        "c-code",
        "Generated C: time and instructions per step (`mhe-qp bench-c`)",
        "Per-step nanoseconds (median and p99 of this machine, one run: timings vary between "
        "runs) and instruction counts (callgrind's, the same on every run) of the generated C, "
        "double and float, against OSQP's generated C on the same windows, with the float "
        "build's largest deviation from the double one and the growth per added stage. Then "
        "every formulation in double; the default speed-state MHE at N = 2, 10 with and "
        "without its innovation gate; at N = 0, the gated EKF with the mirror start (the "
        "speed-state MHE on the EKF's model) and the EKF itself (the same without the gate).",
        (
            "mhe-qp bench-c --horizons 1,2,10,20 --formulations condensed,fullspace,nonlinear "
            "--json bench.json",
            "mhe-qp bench-c --horizons 1,2,5,10,20 --calls 200000 --callgrind-steps 2000 "
            "--osqp-calls 0 --float-steps 0 --reals double",
            f"{_BENCH_1} --horizons 2,10",
            f"{_BENCH_1} --horizons 2,10 --set nonlinear.gate=0",
            f"{_BENCH_1} --horizons 0 {_EKF_MODEL}",
            f"{_BENCH_1} --horizons 0 {_EKF_MODEL} --set nonlinear.gate=0",
        ),
        ("mhe-qp bench-c --horizons 2 --formulations condensed --reals double",),
    ),
    Page(
        "cortex-m4f",
        "Generated C on a Cortex-M4F (`mhe-qp bench-c --target cortex-m4f`)",
        "The float build cross-compiled with arm-none-eabi-gcc and run in unicorn's Cortex-M4 "
        "emulator: instructions per `mhe_step` (libm included; the mean over the steps with a "
        "full window after the start-up phases, and the largest), .text and state bytes, and θ "
        "against the host double build. The φ-form formulations; the default speed-state MHE, "
        "without its gate, and with the mirror start's pick at its latest "
        "(`mirror_margin=0`: both starts run the whole 50 ms); the gated EKF with the mirror "
        "start and the EKF at N = 0. One instruction is about one cycle: the share of a "
        "100 µs period at 168 MHz is instructions / 16,800.",
        (
            "mhe-qp bench-c --target cortex-m4f --formulations condensed,fullspace,paper,"
            "condensed-kf,noise --horizons 1,2,5,10,20 --steps 400",
            f"{_M4F_NL} --horizons 1,2,5,10,20 --steps 2000",
            f"{_M4F_NL} --horizons 1,2,5,10,20 --steps 2000 --set nonlinear.gate=0",
            f"{_M4F_NL} --horizons 1,2,5,10,20 --steps 2000 --set nonlinear.mirror_margin=0",
            f"{_M4F_NL} --horizons 0 --steps 2000 {_EKF_MODEL}",
            f"{_M4F_NL} --horizons 0 --steps 2000 {_EKF_MODEL} --set nonlinear.gate=0",
        ),
        ("mhe-qp bench-c --target cortex-m4f --formulations condensed --horizons 2 --steps 200",),
        needs=("exe:arm-none-eabi-gcc", "module:unicorn"),
    ),
    Page(
        "hpipm",
        "The generated full-space C against HPIPM (`hpipm_peer`)",
        "HPIPM (built from the BLASFEO and HPIPM sources that MHE_QP_BLASFEO_SRC and "
        "MHE_QP_HPIPM_SRC name; not a dependency) and the generated `fullspace` C on the same "
        "2,000 windows per N: HPIPM's solve, its load + solve, our QP solve and our whole "
        "`mhe_step` (medians, ns), their ratio, and each one's largest deviation from Python's "
        "kkt-ldl solution.",
        (f"{_HPIPM} --horizons 2,10 --json hpipm.json",),
        (f"{_HPIPM} --horizons 2 --calls 2000 --rounds 2",),
        needs=("env:MHE_QP_HPIPM_SRC", "env:MHE_QP_BLASFEO_SRC"),
    ),
    Page(
        "estimate",
        "Offline estimation: accuracy and throughput (`mhe-qp estimate`)",
        "The quality targets of the φ-form MHE (`--formulation condensed`, no tuning flags) and "
        "of the default speed-state MHE on simulated logs (worst of 3 seeds, θ rms in "
        "electrical degrees), and the samples per second of the whole command per backend and "
        "formulation (with and without truth columns to score).",
        (
            "python -m mhe_qp.scenarios.benchmarks.quality_estimate",
            "python -m mhe_qp.scenarios.benchmarks.quality_estimate --formulation nonlinear",
            "python -m mhe_qp.scenarios.benchmarks.bench_estimate --samples 2000000 "
            "--formulation condensed",
            "python -m mhe_qp.scenarios.benchmarks.bench_estimate --samples 500000 --truth "
            "--formulation condensed",
            "python -m mhe_qp.scenarios.benchmarks.bench_estimate --samples 200000 "
            "--formulation nonlinear",
        ),
        ("mhe-qp estimate --motor motor.toml -i log.csv -o est.csv --backend c",),
    ),
    Page(
        "drive",
        "The paper's experiments in the closed loop (`mhe-qp run`)",
        "The paper's figures 3–9 as scenarios: the MHE and the EKF on the same drive, θ rms in "
        "electrical degrees; fig9 with uncompensated dead time and the low-speed study (which "
        "imperfection makes each estimator lose control, and the lowest speed it holds); and "
        "the real-time factor of the simulation per estimator backend.",
        (
            *(f"mhe-qp run fig{n}" for n in range(3, 10)),
            "mhe-qp run fig9_realistic",
            "python -m mhe_qp.scenarios.lowspeed_study",
            "python -m mhe_qp.scenarios.bench --seconds 1.0",
        ),
        ("mhe-qp run fig7",),
    ),
    Page(
        "tune-sweep",
        "Tuning, identification and robustness sweeps",
        "`tune` of the EKF on the sample log, validated on a log it did not see; the worked "
        "example's tuning of the φ-form MHE on a reversal, validated on the sample log, and the "
        "other way round; `tune --identify` on the sample log; the built-in robustness sweep "
        "(216 runs) on 2 workers and on 1 (the same rows; the runs per minute).",
        (
            "mhe-qp log simulate --motor motor.toml --out val.csv --speed 0:300,0.1:300,0.1001:800 "
            "--duration 0.3 --seed 7",
            "mhe-qp tune -i log.csv -o ekf.toml --estimator ekf --trials 25 --validate val.csv",
            "mhe-qp log simulate --motor motor.toml --speed 0:300,0.05:300,0.15:-300 "
            "--duration 0.2 --load 0.5 --noise 0.02 --seed 1 --out reversal.csv",
            "mhe-qp config show --formulation condensed --motor motor.toml --ts 1e-4 > est.toml",
            "mhe-qp tune -i reversal.csv --config est.toml -o tuned.toml --trials 30 "
            "--validate log.csv",
            # tuned on the speed step, the result is worse on the reversal: tune refuses it
            # (exit code 2), which is the figure this line shows
            "mhe-qp tune -i log.csv --config est.toml -o tuned_step.toml --trials 20 "
            '--validate reversal.csv || echo "(exit code $?: not written)"',
            "mhe-qp tune --identify -i log.csv -o identified.toml",
            "mhe-qp sweep --out sweep --workers 2",
            "mhe-qp sweep --out sweep1 --workers 1",
        ),
        ("mhe-qp tune --identify -i log.csv -o identified.toml",),
    ),
    Page(
        "before-after",
        "Before and after the reorganisation: the same commands on two commits",
        "The flat layout (commit 8a8f3ce) and the checkout's HEAD when the page starts (both "
        "named in the output), each checked out in a git worktree and installed in a virtual "
        "environment of its own that reads the same installed dependencies, so a difference "
        "comes from the code. On both: the estimator battery "
        "(`study estimators --quick --seeds 1`: every case × estimator × metric), the quality "
        "targets of `quality_estimate`, `estimate` on the sample log (θ rms and max, speed rms "
        "against its truth, θ̂ and ω̂ row by row, the rows with status 0, which now means "
        "'tracking'), `compare` at N = 2 on 50 windows (its time budget is wall-clock: success "
        "rates can move under load) and `bench-c`'s instructions per step (callgrind). Each "
        "changed figure is listed before → after; accuracy figures and instruction counts are "
        "deterministic. The quick form runs three of the estimate runs and one bench-c build.",
        ("python -m mhe_qp.scenarios.benchmarks.before_after --base 8a8f3ce",),
        ("python -m mhe_qp.scenarios.benchmarks.before_after --base 8a8f3ce --quick",),
        needs=("exe:git", "exe:valgrind"),
    ),
)


def machine() -> dict[str, str]:
    """The machine a page was measured on: CPU model, cores, OS, Python, mhe-qp and its commit."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from mhe_qp import __version__

    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"],
        cwd=Path(__file__).parent,
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    dirty = subprocess.run(  # edits to tracked files: the commit alone does not name the code
        # the pages themselves are written by this run: they do not make the code dirty
        [
            "git",
            "status",
            "--porcelain",
            "--untracked-files=no",
            "--",
            ":/",
            ":(top,exclude)mhe_qp/docs/results",
        ],
        cwd=Path(__file__).parent,
        capture_output=True,
        text=True,
        check=False,
    ).stdout.strip()
    if commit and dirty:
        commit += " with uncommitted changes"
    try:  # the machine's load when the page starts: timings are this load's
        load = "load average {:.1f} / {:.1f} / {:.1f} (1 / 5 / 15 min)".format(*os.getloadavg())
    except OSError:
        load = "unknown"
    return {
        "cpu": f"{cpu}, {os.cpu_count()} logical cores",
        "load": load,
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "mhe-qp": __version__ + (f" (commit {commit})" if commit else ""),
    }


def _run(command: str, cwd: Path) -> tuple[str, float, int]:
    """Run one shell command in ``cwd``: its output (stdout then stderr), wall seconds, rc."""
    env = {**os.environ, "COLUMNS": "130", "NO_COLOR": "1", "TERM": "dumb"}
    t0 = time.perf_counter()
    proc = subprocess.run(
        ["bash", "-o", "pipefail", "-c", command],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    return (proc.stdout + proc.stderr).rstrip(), time.perf_counter() - t0, proc.returncode


def missing(page: Page) -> list[str]:
    """What ``page`` needs (its ``needs``) and this machine lacks, one phrase each."""
    gone = []
    for need in page.needs:
        kind, _, name = need.partition(":")
        if kind == "exe" and shutil.which(name) is None:
            gone.append(f"the program {name} on PATH")
        elif kind == "module" and importlib.util.find_spec(name) is None:
            gone.append(f"the Python module {name}")
        elif kind == "env" and not (os.environ.get(name) and Path(os.environ[name]).is_dir()):
            gone.append(f"{name} naming a source folder")
        elif kind not in ("exe", "module", "env"):
            raise ValueError(f"{page.name}: need {need!r} is not exe:, module: or env:")
    return gone


def _measure(page: Page, commands: tuple[str, ...]) -> list[str]:
    """Run the set-up and ``commands`` in a fresh folder: one output block per command."""
    blocks = []
    with tempfile.TemporaryDirectory(prefix=f"mhe-qp-results-{page.name}-") as tmp:
        work = Path(tmp)
        for cmd in SETUP:
            out, _, rc = _run(cmd, work)
            if rc:
                raise RuntimeError(f"{page.name}: set-up command failed: {cmd}\n{out}")
        for cmd in commands:
            out, wall, rc = _run(cmd, work)
            if rc:
                raise RuntimeError(f"{page.name}: command failed (rc {rc}): {cmd}\n{out}")
            blocks.append(f"```\n$ {cmd}        # {wall:.1f} s\n{out}\n```")
    return blocks


def write_page(page: Page, out_dir: Path, *, quick: bool = False) -> Path:
    """Run ``page``'s commands in a fresh folder and write ``out_dir/<name>.md``.

    Where the machine lacks what the page needs (:func:`missing`), nothing is run and the
    page says what is missing and lists the commands it would run.

    Parameters
    ----------
    page : Page
        The page to measure.
    out_dir : Path
        Folder of the pages (created).
    quick : bool
        Run the small forms of the commands.

    Returns
    -------
    Path
        The page written (atomically: a complete page or the one before).

    Raises
    ------
    RuntimeError
        When a command fails (rc ≠ 0): a page never shows a failed run as a result.
    """
    from mhe_qp.logio.atomic import write_text

    commands = page.quick if quick else page.commands
    when = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    gone = missing(page)
    if gone:
        blocks = [
            "**Not measured on this machine**: it needs " + ", ".join(gone) + ". The commands:",
            "",
            "```",
            *(f"$ {cmd}" for cmd in commands),
            "```",
        ]
    else:
        blocks = _measure(page, commands)
    info = machine()
    head = [
        f"# {page.title}",
        "",
        "Written by `python -m mhe_qp.scenarios.benchmarks.results --page "
        f"{page.name}{' --quick' if quick else ''}`; do not edit by hand.",
        "",
        f"- date: {when}",
        *(f"- {k}: {v}" for k, v in info.items()),
        "- set-up in an empty folder: " + "; ".join(f"`{c}`" for c in SETUP),
    ]
    if quick:
        head.append("- **quick form**: small runs that check the command, not results to quote")
    text = "\n".join([*head, "", page.about, "", *blocks, ""])
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / f"{page.name}.md"
    write_text(dest, text)
    return dest


def write_index(out_dir: Path) -> Path:
    """Write ``out_dir/README.md``: every page of :data:`PAGES`, its date and form.

    The form is read from each page's header: ``full``, ``quick`` (the small runs of
    ``--quick``), ``not measured`` (its needs are missing) or ``not written yet``.

    Returns
    -------
    Path
        The index written (atomically).
    """
    from mhe_qp.logio.atomic import write_text

    rows = ["| page | date | form |", "|---|---|---|"]
    for page in PAGES:
        path = out_dir / f"{page.name}.md"
        if not path.is_file():
            rows.append(f"| {page.title} (`{page.name}.md`) | – | not written yet |")
            continue
        text = path.read_text(encoding="utf-8")
        date = next((ln[8:] for ln in text.splitlines() if ln.startswith("- date: ")), "–")
        if "**Not measured on this machine**" in text:
            form = "not measured"
        else:
            form = "quick" if "- **quick form**" in text else "full"
        rows.append(f"| [{page.title}]({page.name}.md) | {date} | {form} |")
    text = "\n".join(
        [
            "# Result pages",
            "",
            "Every measured table and figure of mhe-qp, each page the output of the commands it "
            "lists, run in a fresh folder and headed by the machine, the date, the versions and "
            "the command lines. Written by `python -m mhe_qp.scenarios.benchmarks.results` "
            "(`--page NAME` for one page, `--quick` for the small forms, which check the "
            "commands and are not results to quote); do not edit by hand.",
            "",
            *rows,
            "",
        ]
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    return write_text(out_dir / "README.md", text)


def main(argv: list[str] | None = None) -> int:
    """Command line: write the chosen pages (all by default)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    names = [p.name for p in PAGES]
    ap.add_argument("--page", action="append", choices=names, help="a page (repeatable)")
    ap.add_argument("--quick", action="store_true", help="the small forms of the commands")
    ap.add_argument("--out", type=Path, default=RESULTS_DIR, help="folder of the pages")
    args = ap.parse_args(argv)
    if shutil.which("mhe-qp") is None:
        print("results: the mhe-qp command is not on PATH (pip install -e .)", file=sys.stderr)
        return 2
    failed = []
    for page in PAGES:
        if args.page and page.name not in args.page:
            continue
        try:
            dest = write_page(page, args.out, quick=args.quick)
        except RuntimeError as exc:  # that page keeps its earlier text; the others still run
            print(f"results: {exc}", file=sys.stderr)
            failed.append(page.name)
            continue
        print(f"wrote {dest}")
    print(f"wrote {write_index(args.out)}")
    if failed:
        print(f"results: not written (a command failed): {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
