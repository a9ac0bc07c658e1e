"""Before/after: the same commands on two commits of mhe-qp, their figures compared.

Each commit is checked out in a git worktree and installed (editable, without its
dependencies) in a virtual environment of its own that reads the dependencies of the running
interpreter: both sides run on the same numpy, casadi and solvers, so any difference comes from
the code. Then every item's commands run in a fresh folder per side and the outputs are
compared (:mod:`mhe_qp.scenarios.benchmarks.before_after_compare`)::

    python -m mhe_qp.scenarios.benchmarks.before_after --base 8a8f3ce           # ~30 min
    python -m mhe_qp.scenarios.benchmarks.before_after --base 8a8f3ce --quick   # ~3 min

The items: the estimator battery (``study estimators --quick --seeds 1``), the quality targets
of ``quality_estimate``, ``estimate`` on the sample log (five estimator × backend runs), ``compare``
at N = 2 on 50 windows and ``bench-c``'s instruction counts. ``--quick`` runs three of the
estimate runs and one bench-c build. Accuracy figures and instruction counts are deterministic;
``compare``'s time budget is wall-clock, so its success rates can differ under load.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mhe_qp.scenarios.benchmarks import before_after_compare as cmp

__all__ = ["ITEMS", "Item", "Side", "main", "prepare", "run_item"]

#: The checkout this module belongs to.
REPO = Path(__file__).resolve().parents[2]
#: The commit of the flat layout before the reorganisation (issue 24).
DEFAULT_BASE = "8a8f3ce"


@dataclass(frozen=True)
class Side:
    """One commit, checked out and installed: ``tree`` (worktree), ``bin`` (its venv's bin)."""

    label: str
    commit: str
    subject: str
    tree: Path
    bin: Path
    work: Path


@dataclass(frozen=True)
class Item:
    """One comparison: its commands (run on both sides) and the function that compares them."""

    name: str
    commands: tuple[str, ...]
    compare: Callable[[Path, Path], list[str]]


def _estimate_commands(runs: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(
        f"mhe-qp estimate -i sample.csv -o est_{r}.csv {cmp.ESTIMATES[r]} --no-progress "
        f"--json est_{r}.json"
        for r in runs
    )


_QUICK_RUNS = ("default_c", "ekf_python", "condensed_c")
_BENCH = "mhe-qp bench-c --horizons 2 --osqp-calls 0 --float-steps 0 --json benchc.json"

ITEMS: dict[bool, tuple[Item, ...]] = {
    False: (
        Item(
            "estimator battery",
            ("mhe-qp study estimators --quick --seeds 1 --out battery",),
            cmp.battery,
        ),
        Item(
            "quality targets",
            ("python -m mhe_qp.scenarios.benchmarks.quality_estimate > quality.txt",),
            cmp.quality,
        ),
        Item(
            "estimate on the sample log",
            _estimate_commands(tuple(cmp.ESTIMATES)),
            lambda b, a: cmp.estimate(b, a, tuple(cmp.ESTIMATES)),
        ),
        Item(
            "compare",
            ("mhe-qp compare --horizons 2 --windows 50 --all --json compare.json",),
            cmp.compare,
        ),
        Item(
            "bench-c",
            (f"{_BENCH} --formulations condensed,nonlinear --calls 10000",),
            cmp.bench_c,
        ),
    ),
    True: (
        Item(
            "estimate on the sample log",
            _estimate_commands(_QUICK_RUNS),
            lambda b, a: cmp.estimate(b, a, _QUICK_RUNS),
        ),
        Item(
            "bench-c",
            (
                f"{_BENCH} --formulations condensed --reals double --calls 1000 "
                "--callgrind-steps 2000",
            ),
            cmp.bench_c,
        ),
    ),
}


def _git(*args: str) -> str:
    out = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"git {' '.join(args)}: {out.stderr.strip()}")
    return out.stdout.strip()


def prepare(label: str, rev: str, root: Path) -> Side:
    """Check ``rev`` out in ``root/label`` and install it in ``root/label.venv``.

    The venv has no packages of its own but mhe-qp: a ``.pth`` file puts the running
    interpreter's site-packages on its path, so both sides run on the same dependencies.
    """
    commit = _git("rev-parse", "--short", f"{rev}^{{commit}}")
    subject = _git("log", "-1", "--format=%s", commit)
    tree, venv = root / label, root / f"{label}.venv"
    _git("worktree", "add", "--detach", str(tree), commit)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = Path(sysconfig.get_paths(vars={"base": str(venv), "platbase": str(venv)})["purelib"])
    site.mkdir(parents=True, exist_ok=True)
    (site / "mhe_qp_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    pip = [sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install"]
    done = subprocess.run(
        [*pip, "-q", "--no-deps", "-e", str(tree)], cwd=root, capture_output=True, text=True
    )
    if done.returncode:  # its warnings are not the page's; its error is
        raise RuntimeError(f"pip install -e {tree}: {done.stderr.strip()[-2000:]}")
    work = root / f"{label}.work"
    work.mkdir()
    return Side(label, commit, subject, tree, venv / "bin", work)


def _shell(side: Side, command: str) -> tuple[int, str]:
    env = {**os.environ, "PATH": f"{side.bin}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.update(VIRTUAL_ENV=str(side.bin.parent), COLUMNS="130", NO_COLOR="1", TERM="dumb")
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(
        ["bash", "-o", "pipefail", "-c", command],
        cwd=side.work,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    return proc.returncode, (proc.stdout + proc.stderr).strip()


def run_item(item: Item, sides: tuple[Side, Side]) -> list[str]:
    """Run ``item``'s commands on both sides; its comparison, each command's exit codes first.

    A command refused on one side only (exit code 2) or failing elsewhere is reported; the
    comparison still runs on what both sides wrote.
    """
    lines = []
    for command in item.commands:
        codes = [_shell(side, command) for side in sides]
        lines.append(f"$ {command}")
        if any(rc for rc, _ in codes):
            for side, (rc, out) in zip(sides, codes, strict=True):
                last = out.splitlines()[-1] if out else ""
                lines.append(f"  {side.label}: exit code {rc}" + (f": {last}" if rc else ""))
    try:
        lines += item.compare(sides[0].work, sides[1].work)
    except (OSError, KeyError, ValueError) as exc:
        lines.append(f"not compared: {type(exc).__name__}: {exc}")
    return lines


def _versions() -> str:
    from importlib.metadata import version

    return ", ".join(f"{p} {version(p)}" for p in ("numpy", "scipy", "casadi", "osqp"))


def main(argv: list[str] | None = None) -> int:
    """Command line: prepare both commits, run the items, print the comparison."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=DEFAULT_BASE, help="the commit before")
    ap.add_argument("--head", default="HEAD", help="the commit after")
    ap.add_argument("--quick", action="store_true", help="the small form (two items)")
    ap.add_argument("--keep", type=Path, help="build both sides here and keep them")
    args = ap.parse_args(argv)
    if shutil.which("git") is None:
        print("before_after: git is not on PATH", file=sys.stderr)
        return 2
    root = args.keep or Path(tempfile.mkdtemp(prefix="mhe-qp-before-after-"))
    root.mkdir(parents=True, exist_ok=True)
    sides: list[Side] = []
    try:
        for label, rev in (("before", args.base), ("after", args.head)):
            sides.append(prepare(label, rev, root))
        for s in sides:
            print(f"{s.label}: commit {s.commit} ({s.subject[:90]})")
        print(f"dependencies of both sides: {_versions()}")
        for s in sides:
            _shell(s, "mhe-qp log sample --out sample.csv")
        same = all(
            (s.work / "sample.csv").read_bytes() == (sides[0].work / "sample.csv").read_bytes()
            for s in sides
        )
        print(
            "set-up on both sides: mhe-qp log sample --out sample.csv "
            f"({'the same file' if same else 'different files'})"
        )
        for item in ITEMS[args.quick]:
            print(f"\n## {item.name}")
            print("\n".join(run_item(item, (sides[0], sides[1]))))
    finally:
        if args.keep is None:
            for label in ("before", "after"):
                if (root / label).exists():
                    _git("worktree", "remove", "--force", str(root / label))
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
